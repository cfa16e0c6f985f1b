//! The mutable workspace of the algorithms, preallocated for one [`Model`].
//!
//! Every per-body quantity is a fixed-size spatial type in a `Vec` sized at construction; the
//! results (`tau`, `nle`, `g`, `coriolis`, `ddq`, `mass_matrix`) are preallocated nalgebra
//! vectors and matrices. After [`Data::new`] no algorithm allocates.
use nalgebra::{DMatrix, DVector};

use crate::model::Model;
use crate::spatial::{ArticulatedInertia, Force, Inertia, Motion, Se3};

/// Workspace and results of the dynamics algorithms for one model.
#[derive(Clone, Debug)]
pub struct Data {
    /// `parentMi` for every body (index 0 unused), from the last algorithm run.
    pub(crate) li_m_i: Vec<Se3>,
    /// `oMi`: body placements in the base frame (written by forward kinematics).
    pub(crate) o_m_i: Vec<Se3>,
    /// `oMf`: frame placements in the base frame (written by [`crate::update_frame_placements`]).
    pub(crate) o_m_f: Vec<Se3>,
    /// Body spatial velocities in body frames.
    pub(crate) v: Vec<Motion>,
    /// Body spatial accelerations in body frames (gravity folded in as a base acceleration
    /// where the algorithm says so).
    pub(crate) a: Vec<Motion>,
    /// Body forces (RNEA) or articulated bias forces (ABA) in body frames.
    pub(crate) f: Vec<Force>,
    /// Velocity-product accelerations `v × S qd` (ABA).
    pub(crate) c: Vec<Motion>,
    /// Composite rigid-body inertias (CRBA).
    pub(crate) ycrb: Vec<Inertia>,
    /// Articulated-body inertias (ABA).
    pub(crate) ia: Vec<ArticulatedInertia>,
    /// `U = I^A S` per joint (ABA).
    pub(crate) u: Vec<Force>,
    /// `1 / (S^T I^A S)` per joint (ABA).
    pub(crate) d_inv: Vec<f64>,
    /// `tau - S^T p^A` per joint (ABA).
    pub(crate) u_tau: Vec<f64>,
    /// Joint torques from [`crate::rnea`].
    pub tau: DVector<f64>,
    /// Nonlinear effects `c(q, qd) + g(q)` from [`crate::nonlinear_effects`].
    pub nle: DVector<f64>,
    /// Gravity torques from [`crate::gravity`].
    pub g: DVector<f64>,
    /// Coriolis/centrifugal torques from [`crate::coriolis`].
    pub coriolis: DVector<f64>,
    /// Joint accelerations from [`crate::aba`].
    pub ddq: DVector<f64>,
    /// Joint-space mass matrix (full, symmetric) from [`crate::crba`].
    pub mass_matrix: DMatrix<f64>,
}

impl Data {
    /// A workspace sized for `model`; use it only with that model (the algorithms index it
    /// by the model's bodies).
    pub fn new(model: &Model) -> Self {
        let nb = model.nv() + 1;
        let n = model.nv();
        Self {
            li_m_i: vec![Se3::identity(); nb],
            o_m_i: vec![Se3::identity(); nb],
            o_m_f: vec![Se3::identity(); model.frames().len()],
            v: vec![Motion::zero(); nb],
            a: vec![Motion::zero(); nb],
            f: vec![Force::zero(); nb],
            c: vec![Motion::zero(); nb],
            ycrb: vec![Inertia::zero(); nb],
            ia: vec![ArticulatedInertia::default(); nb],
            u: vec![Force::zero(); nb],
            d_inv: vec![0.0; nb],
            u_tau: vec![0.0; nb],
            tau: DVector::zeros(n),
            nle: DVector::zeros(n),
            g: DVector::zeros(n),
            coriolis: DVector::zeros(n),
            ddq: DVector::zeros(n),
            mass_matrix: DMatrix::zeros(n, n),
        }
    }

    /// Placement `oMi` of body `i` (0 is the base, `k + 1` the body of joint `k`) from the last
    /// [`crate::forward_kinematics`].
    pub fn body_placement(&self, i: usize) -> &Se3 {
        &self.o_m_i[i]
    }

    /// All body placements from the last [`crate::forward_kinematics`].
    pub fn body_placements(&self) -> &[Se3] {
        &self.o_m_i
    }

    /// Placement `oMf` of frame `f` from the last [`crate::update_frame_placements`].
    pub fn frame_placement(&self, f: usize) -> &Se3 {
        &self.o_m_f[f]
    }

    /// Spatial velocity of body `i` in its own frame from the last velocity pass
    /// ([`crate::forward_kinematics_velocity`], [`crate::rnea`], [`crate::aba`]).
    pub fn body_velocity(&self, i: usize) -> &Motion {
        &self.v[i]
    }
}
