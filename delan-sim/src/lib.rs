//! Rigid-body dynamics from URDF.
