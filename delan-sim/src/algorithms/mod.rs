//! The algorithms, one per file, all free functions over `(&Model, &mut Data)`.
pub mod aba;
pub mod crba;
pub mod energy;
pub mod gravity;
pub mod kinematics;
pub mod rnea;
