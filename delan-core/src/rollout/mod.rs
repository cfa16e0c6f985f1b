//! Rollouts: a forward model qdd = f(q, qd, tau) integrated in time under a torque
//! sequence, batched over initial states, with the public DeLaN code's three integrators
//! (`jax_integrator.py`) on the state x = (q, qd), the torque held constant over each step:
//!
//! ```text
//! explicit Euler:    q' = q + dt qd,            qd' = qd + dt f(q, qd, tau)
//! symplectic Euler:  qd' = qd + dt f(q, qd, tau),  q' = q + dt qd'
//! RK4:               k1..k4 of x' = (qd, f(q, qd, tau)),  x' = x + dt/6 (k1 + 2 k2 + 2 k3 + k4)
//! ```
//!
//! Anything that gives accelerations answers [`ForwardStep`]: a trained [`Model`] (candle,
//! batched: [`ModelStep`]), the real-time [`Predictor`] (allocation-free, one state at a
//! time), or a rigid-body simulator (delan-control implements it for delan-sim's ABA).
//! A model of H(q, p) (the Hamiltonian priors) also integrates Hamilton's equations on the
//! canonical state (q, p), the public HNN's own ([`canonical`]).
//!
//! ```
//! use delan_core::rollout::{rollout, ForwardStep, Integrator};
//! // A unit mass on a unit spring, qdd = tau - q, from q = 1 at rest, no torque.
//! struct Spring;
//! impl ForwardStep for Spring {
//!     fn n_dof(&self) -> usize { 1 }
//!     fn accelerations(&mut self, q: &[f64], _qd: &[f64], tau: &[f64], qdd: &mut [f64])
//!         -> delan_core::Result<()> {
//!         for i in 0..q.len() { qdd[i] = tau[i] - q[i]; }
//!         Ok(())
//!     }
//! }
//! let steps = 628; // two pi seconds at dt = 0.01
//! let r = rollout(&mut Spring, Integrator::Rk4, 0.01, &[1.0], &[0.0], &vec![0.0; steps]).unwrap();
//! assert!((r.q_at(steps)[0] - (6.28f64).cos()).abs() < 1e-8);
//! ```
pub mod canonical;
pub mod eval;

pub use canonical::{canonical_step, rollout_canonical, CanonicalRollout, CanonicalStep};
pub use eval::{evaluate_rollouts, HorizonError, RolloutMetrics, RolloutOptions};

use crate::error::{invalid, Result};
use crate::model::{InverseDynamics, Model};
use crate::predictor::{Predictor, Real};
use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};
use std::str::FromStr;

/// Time integration scheme of a rollout.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Integrator {
    /// q' = q + dt qd, qd' = qd + dt qdd(q, qd): first order, gains energy.
    Euler,
    /// qd' = qd + dt qdd(q, qd), q' = q + dt qd': first order (the public code's
    /// `symplectic_euler` on the state (q, qd)). Symplectic for a constant mass matrix;
    /// with H(q) it is the semi-implicit Euler, whose energy error stays far below explicit
    /// Euler's on regular motion but drifts too on chaotic motion (see delan-control's
    /// rollout tests for the figures).
    SymplecticEuler,
    /// Classical fourth-order Runge-Kutta, four evaluations per step.
    #[default]
    Rk4,
}

impl Integrator {
    /// Model evaluations per step.
    pub fn evaluations(self) -> usize {
        match self {
            Integrator::Euler | Integrator::SymplecticEuler => 1,
            Integrator::Rk4 => 4,
        }
    }
}

impl std::fmt::Display for Integrator {
    /// The name it is parsed from.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Integrator::Euler => "euler",
            Integrator::SymplecticEuler => "symplectic-euler",
            Integrator::Rk4 => "rk4",
        })
    }
}

impl FromStr for Integrator {
    type Err = crate::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().replace('_', "-").as_str() {
            "euler" | "explicit-euler" => Ok(Integrator::Euler),
            "symplectic-euler" | "semi-implicit-euler" => Ok(Integrator::SymplecticEuler),
            "rk4" | "runge-kutta-4" => Ok(Integrator::Rk4),
            other => Err(crate::Error::UnknownName {
                what: "integrator",
                name: other.to_string(),
                known: "euler, symplectic-euler, rk4".into(),
            }),
        }
    }
}

/// A forward model on host values: accelerations of `q.len() / n_dof` states at once, all
/// slices (batch, n_dof) row-major.
pub trait ForwardStep {
    /// Degrees of freedom.
    fn n_dof(&self) -> usize;

    /// qdd = f(q, qd, tau) for every state of the batch, into `qdd`.
    fn accelerations(&mut self, q: &[f64], qd: &[f64], tau: &[f64], qdd: &mut [f64]) -> Result<()>;
}

/// A trained model's forward dynamics ([`InverseDynamics::forward`]) as a [`ForwardStep`]:
/// one batched candle evaluation per call, in the model's dtype.
pub struct ModelStep<'a> {
    model: &'a Model,
}

impl<'a> ModelStep<'a> {
    /// The model's forward dynamics; an error naming it if it has none.
    pub fn new(model: &'a Model) -> Result<Self> {
        if !model.has_forward() {
            return Err(crate::Error::NoForwardModel {
                model: model.describe(),
            });
        }
        Ok(Self { model })
    }
}

impl ForwardStep for ModelStep<'_> {
    fn n_dof(&self) -> usize {
        self.model.n_dof()
    }

    fn accelerations(&mut self, q: &[f64], qd: &[f64], tau: &[f64], qdd: &mut [f64]) -> Result<()> {
        let n = self.n_dof();
        let b = q.len() / n;
        let p = self.model.params();
        let t = |v: &[f64]| -> Result<Tensor> {
            Ok(Tensor::from_slice(v, (b, n), p.device())?.to_dtype(p.dtype())?)
        };
        let out = self
            .model
            .forward(&t(q)?, &t(qd)?, &t(tau)?)?
            .to_dtype(DType::F64)?
            .flatten_all()?
            .to_vec1::<f64>()?;
        qdd.copy_from_slice(&out);
        Ok(())
    }
}

/// The real-time predictor's forward dynamics: allocation-free, one state after another,
/// the state in f64 whatever the network's precision ([`Predictor::forward_f64`]).
impl<T: Real> ForwardStep for Predictor<T> {
    fn n_dof(&self) -> usize {
        Predictor::n_dof(self)
    }

    fn accelerations(&mut self, q: &[f64], qd: &[f64], tau: &[f64], qdd: &mut [f64]) -> Result<()> {
        let n = Predictor::n_dof(self);
        for s in 0..q.len() / n {
            let r = s * n..(s + 1) * n;
            self.forward_f64(&q[r.clone()], &qd[r.clone()], &tau[r.clone()], &mut qdd[r])?;
        }
        Ok(())
    }
}

/// Reusable buffers of [`step`] for one batch size: RK4's stages.
#[derive(Clone, Debug, Default)]
pub struct StepScratch {
    k: [Vec<f64>; 8],
    q: Vec<f64>,
    qd: Vec<f64>,
}

impl StepScratch {
    /// Buffers for `len` = batch x n_dof values.
    pub fn new(len: usize) -> Self {
        Self {
            k: std::array::from_fn(|_| vec![0.0; len]),
            q: vec![0.0; len],
            qd: vec![0.0; len],
        }
    }
}

/// One step of `integrator` from (q, qd) under `tau`, in place; all slices (batch, n_dof)
/// row-major. No allocation once `scratch` has the batch's size.
pub fn step(
    model: &mut dyn ForwardStep,
    integrator: Integrator,
    dt: f64,
    q: &mut [f64],
    qd: &mut [f64],
    tau: &[f64],
    scratch: &mut StepScratch,
) -> Result<()> {
    // (q, qd)' = (qd, f(q, qd, tau)): the position's rate is the state's own velocity.
    let mut rates = |x: &[f64], v: &[f64], dx: &mut [f64], dv: &mut [f64]| {
        dx.copy_from_slice(v);
        model.accelerations(x, v, tau, dv)
    };
    advance(integrator, dt, q, qd, true, scratch, &mut rates)
}

/// The rates (dx0, dx1) of a first-order system at the state (x0, x1), into the last two
/// slices.
pub(crate) type Rates<'a> = dyn FnMut(&[f64], &[f64], &mut [f64], &mut [f64]) -> Result<()> + 'a;

/// One step of `integrator` on the first-order system (x0, x1)' = rates(x0, x1), in place,
/// as the public code's `jax_integrator.py` writes its three schemes:
///
/// ```text
/// explicit Euler:    x' = x + dt r(x)
/// symplectic Euler:  x1' = x1 + dt r1(x0, x1),  x0' = x0 + dt r0(x0, x1')
/// RK4:               x' = x + dt/6 (k1 + 2 k2 + 2 k3 + k4)
/// ```
///
/// `x0_rate_is_x1` (a second-order system, r0(x0, x1) = x1) spares symplectic Euler its
/// second evaluation.
pub(crate) fn advance(
    integrator: Integrator,
    dt: f64,
    x0: &mut [f64],
    x1: &mut [f64],
    x0_rate_is_x1: bool,
    scratch: &mut StepScratch,
    rates: &mut Rates<'_>,
) -> Result<()> {
    let len = x0.len();
    if scratch.q.len() != len {
        *scratch = StepScratch::new(len);
    }
    let StepScratch { k, q: qs, qd: qds } = scratch;
    match integrator {
        Integrator::Euler => {
            let (k0, rest) = k.split_at_mut(1);
            rates(x0, x1, &mut k0[0], &mut rest[0])?;
            for i in 0..len {
                x0[i] += dt * k0[0][i];
                x1[i] += dt * rest[0][i];
            }
        }
        Integrator::SymplecticEuler => {
            let (k0, rest) = k.split_at_mut(1);
            rates(x0, x1, &mut k0[0], &mut rest[0])?;
            for i in 0..len {
                x1[i] += dt * rest[0][i];
            }
            if x0_rate_is_x1 {
                k0[0].copy_from_slice(x1);
            } else {
                rates(x0, x1, &mut k0[0], &mut rest[0])?;
            }
            for i in 0..len {
                x0[i] += dt * k0[0][i];
            }
        }
        Integrator::Rk4 => {
            // Stage j: the rate of x0 in k[2j], of x1 in k[2j + 1].
            {
                let (a, b) = k.split_at_mut(1);
                rates(x0, x1, &mut a[0], &mut b[0])?;
            }
            for (j, frac) in [(1, 0.5), (2, 0.5), (3, 1.0)] {
                let (prev, cur) = k.split_at_mut(2 * j);
                let (p0, p1) = (&prev[2 * j - 2], &prev[2 * j - 1]);
                for i in 0..len {
                    qs[i] = x0[i] + frac * dt * p0[i];
                    qds[i] = x1[i] + frac * dt * p1[i];
                }
                let (c0, c1) = cur.split_at_mut(1);
                rates(qs, qds, &mut c0[0], &mut c1[0])?;
            }
            for i in 0..len {
                x0[i] += dt / 6.0 * (k[0][i] + 2.0 * k[2][i] + 2.0 * k[4][i] + k[6][i]);
                x1[i] += dt / 6.0 * (k[1][i] + 2.0 * k[3][i] + 2.0 * k[5][i] + k[7][i]);
            }
        }
    }
    Ok(())
}

/// The states of a rollout: `steps + 1` states (the initial one first) of `batch`
/// trajectories, each (steps + 1, batch, n_dof) row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Rollout {
    pub steps: usize,
    pub batch: usize,
    pub n_dof: usize,
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
}

impl Rollout {
    /// q of every trajectory after `k` steps, (batch, n_dof).
    pub fn q_at(&self, k: usize) -> &[f64] {
        state_at(&self.q, self.batch * self.n_dof, k)
    }

    /// qd of every trajectory after `k` steps, (batch, n_dof).
    pub fn qd_at(&self, k: usize) -> &[f64] {
        state_at(&self.qd, self.batch * self.n_dof, k)
    }
}

/// The `k`-th of the consecutive states of `width` values in `states` (a rollout's
/// (steps + 1, batch, n_dof) array, width = batch n_dof).
fn state_at(states: &[f64], width: usize, k: usize) -> &[f64] {
    &states[k * width..(k + 1) * width]
}

/// Integrates `model` from the initial states (q0, qd0), (batch, n_dof), under the torques
/// `tau`, (steps, batch, n_dof) row-major: `tau[k]` acts over step k. A state that stops being
/// finite is an error naming the step (a diverged model), never NaN in a result.
pub fn rollout(
    model: &mut dyn ForwardStep,
    integrator: Integrator,
    dt: f64,
    q0: &[f64],
    qd0: &[f64],
    tau: &[f64],
) -> Result<Rollout> {
    let n = model.n_dof();
    let (steps, q, qd) = integrate(
        n,
        integrator,
        dt,
        (q0, qd0, "qd0"),
        tau,
        &mut |x, v, u, s| step(model, integrator, dt, x, v, u, s),
    )?;
    Ok(Rollout {
        steps,
        batch: q0.len() / n,
        n_dof: n,
        q,
        qd,
    })
}

/// One step of a rollout: the state (x0, x1) in place under one step's torques.
pub(crate) type StepFn<'a> =
    dyn FnMut(&mut [f64], &mut [f64], &[f64], &mut StepScratch) -> Result<()> + 'a;

/// The loop of [`rollout`] and [`canonical::rollout_canonical`]: checks the arguments,
/// steps through `tau` and returns (steps, x0 states, x1 states), the initial one first.
// `%`, not `is_multiple_of`: that is Rust 1.87, the workspace's MSRV is 1.85.
#[allow(clippy::manual_is_multiple_of)]
pub(crate) fn integrate(
    n: usize,
    integrator: Integrator,
    dt: f64,
    (x0, x1, x1_name): (&[f64], &[f64], &str),
    tau: &[f64],
    step_fn: &mut StepFn<'_>,
) -> Result<(usize, Vec<f64>, Vec<f64>)> {
    if !(dt.is_finite() && dt > 0.0) {
        return invalid("dt", dt, "must be positive and finite");
    }
    if n == 0 || x0.len() % n != 0 || x0.is_empty() || x1.len() != x0.len() {
        return invalid(
            "initial state",
            format!("q0 {} values, {x1_name} {}", x0.len(), x1.len()),
            format!("must be the same non-empty multiple of {n} joints"),
        );
    }
    let w = x0.len();
    if tau.len() % w != 0 {
        return invalid(
            "tau",
            format!("{} values", tau.len()),
            format!("must be steps x {w} (batch x joints)"),
        );
    }
    let steps = tau.len() / w;
    let (mut xs0, mut xs1) = (
        Vec::with_capacity((steps + 1) * w),
        Vec::with_capacity((steps + 1) * w),
    );
    let (mut a, mut b) = (x0.to_vec(), x1.to_vec());
    xs0.extend_from_slice(&a);
    xs1.extend_from_slice(&b);
    let mut scratch = StepScratch::new(w);
    for k in 0..steps {
        step_fn(&mut a, &mut b, &tau[k * w..(k + 1) * w], &mut scratch)?;
        if !a.iter().chain(&b).all(|v| v.is_finite()) {
            return Err(crate::Error::Numerical {
                what: format!("rollout ({integrator}, dt {dt})"),
                reason: format!("the state is not finite after step {} of {steps}", k + 1),
            });
        }
        xs0.extend_from_slice(&a);
        xs1.extend_from_slice(&b);
    }
    Ok((steps, xs0, xs1))
}

impl Model {
    /// [`rollout`] of this model's forward dynamics from q0, qd0 (batch, n_dof) under tau
    /// (steps, batch, n_dof): the positions and velocities (steps + 1, batch, n_dof), the
    /// initial state first, in the model's dtype.
    pub fn rollout(
        &self,
        q0: &Tensor,
        qd0: &Tensor,
        tau: &Tensor,
        dt: f64,
        integrator: Integrator,
    ) -> Result<(Tensor, Tensor)> {
        let host = |t: &Tensor| -> Result<Vec<f64>> {
            Ok(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?)
        };
        let (b, n) = q0.dims2()?;
        let steps = tau.dims3()?.0;
        if tau.dims3()? != (steps, b, n) || qd0.dims2()? != (b, n) {
            return invalid(
                "rollout shapes",
                format!(
                    "q0 {:?}, qd0 {:?}, tau {:?}",
                    q0.dims(),
                    qd0.dims(),
                    tau.dims()
                ),
                "need q0, qd0 (batch, n) and tau (steps, batch, n)",
            );
        }
        let r = rollout(
            &mut ModelStep::new(self)?,
            integrator,
            dt,
            &host(q0)?,
            &host(qd0)?,
            &host(tau)?,
        )?;
        let dev = q0.device();
        let dtype = q0.dtype();
        Ok((
            Tensor::from_vec(r.q, (steps + 1, b, n), dev)?.to_dtype(dtype)?,
            Tensor::from_vec(r.qd, (steps + 1, b, n), dev)?.to_dtype(dtype)?,
        ))
    }
}
