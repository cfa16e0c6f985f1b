//! Rollouts on the canonical state (q, p) of a model of H(q, p), the public HNN's own
//! state (`jax_HNN_model.py`), with Hamilton's equations as the system:
//!
//! ```text
//! q' = dH/dp (q, p),   p' = tau - dH/dq (q, p)
//! ```
//!
//! and the same three integrators as the (q, qd) rollouts (the [`super`] module's
//! equations). On this state each evaluation is one first-order pass of the networks, where
//! the (q, qd) form of a black-box Hamiltonian solves for p by Newton's method at every
//! evaluation.
//! Symplectic Euler here is the public code's explicit form, p first, then q at the new p:
//! exactly symplectic for a separable H (a constant mass matrix), semi-implicit otherwise.
//!
//! ```no_run
//! use delan_core::predictor::Predictor;
//! use delan_core::rollout::{rollout_canonical, Integrator};
//! # fn demo(model: &delan_core::model::Model) -> delan_core::Result<()> {
//! let mut p = Predictor::<f64>::new(model)?; // a hamiltonian or blackbox-hamiltonian DeLaN
//! let (q0, qd0) = ([0.3, -0.2], [0.1, 0.0]);
//! let mut p0 = [0.0; 2];
//! p.momentum(&q0, &qd0, &mut p0)?; // start from a measured (q, qd)
//! let r = rollout_canonical(&mut p, Integrator::Rk4, 0.01, &q0, &p0, &[0.0; 200])?;
//! let mut qd = [0.0; 2];
//! p.velocity(r.q_at(100), r.p_at(100), &mut qd)?; // back to a velocity
//! # Ok(()) }
//! ```
use super::{advance, integrate, Integrator, StepScratch};
use crate::error::Result;
use crate::predictor::{Predictor, Real};

/// A model of H(q, p) on host values: Hamilton's equations for `q.len() / n_dof` states at
/// once, all slices (batch, n_dof) row-major.
pub trait CanonicalStep {
    /// Degrees of freedom.
    fn n_dof(&self) -> usize;

    /// qdot = dH/dp and pdot = tau - dH/dq at every state of the batch.
    fn hamilton(
        &mut self,
        q: &[f64],
        p: &[f64],
        tau: &[f64],
        qdot: &mut [f64],
        pdot: &mut [f64],
    ) -> Result<()>;
}

/// The real-time predictor of a Hamiltonian prior ([`Predictor::is_canonical`]):
/// allocation-free, one state after another.
impl<T: Real> CanonicalStep for Predictor<T> {
    fn n_dof(&self) -> usize {
        Predictor::n_dof(self)
    }

    fn hamilton(
        &mut self,
        q: &[f64],
        p: &[f64],
        tau: &[f64],
        qdot: &mut [f64],
        pdot: &mut [f64],
    ) -> Result<()> {
        let n = Predictor::n_dof(self);
        for s in 0..q.len() / n {
            let r = s * n..(s + 1) * n;
            Predictor::hamilton(
                self,
                &q[r.clone()],
                &p[r.clone()],
                &tau[r.clone()],
                &mut qdot[r.clone()],
                &mut pdot[r],
            )?;
        }
        Ok(())
    }
}

/// One step of `integrator` from (q, p) under `tau`, in place; all slices (batch, n_dof)
/// row-major. No allocation once `scratch` has the batch's size.
pub fn canonical_step(
    model: &mut dyn CanonicalStep,
    integrator: Integrator,
    dt: f64,
    q: &mut [f64],
    p: &mut [f64],
    tau: &[f64],
    scratch: &mut StepScratch,
) -> Result<()> {
    let mut rates =
        |x: &[f64], v: &[f64], dx: &mut [f64], dv: &mut [f64]| model.hamilton(x, v, tau, dx, dv);
    advance(integrator, dt, q, p, false, scratch, &mut rates)
}

/// The states of a canonical rollout: `steps + 1` states (the initial one first) of
/// `batch` trajectories, each (steps + 1, batch, n_dof) row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct CanonicalRollout {
    pub steps: usize,
    pub batch: usize,
    pub n_dof: usize,
    pub q: Vec<f64>,
    pub p: Vec<f64>,
}

impl CanonicalRollout {
    /// q of every trajectory after `k` steps, (batch, n_dof).
    pub fn q_at(&self, k: usize) -> &[f64] {
        super::state_at(&self.q, self.batch * self.n_dof, k)
    }

    /// p of every trajectory after `k` steps, (batch, n_dof).
    pub fn p_at(&self, k: usize) -> &[f64] {
        super::state_at(&self.p, self.batch * self.n_dof, k)
    }
}

/// Integrates Hamilton's equations of `model` from (q0, p0), (batch, n_dof), under the
/// torques `tau`, (steps, batch, n_dof) row-major: `tau[k]` acts over step k. A state that
/// stops being finite is an error naming the step, as for [`super::rollout`].
pub fn rollout_canonical(
    model: &mut dyn CanonicalStep,
    integrator: Integrator,
    dt: f64,
    q0: &[f64],
    p0: &[f64],
    tau: &[f64],
) -> Result<CanonicalRollout> {
    let n = model.n_dof();
    let (steps, q, p) = integrate(n, integrator, dt, (q0, p0, "p0"), tau, &mut |x, v, u, s| {
        canonical_step(model, integrator, dt, x, v, u, s)
    })?;
    Ok(CanonicalRollout {
        steps,
        batch: q0.len() / n,
        n_dof: n,
        q,
        p,
    })
}
