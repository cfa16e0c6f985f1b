//! The closed loop: MPPI plans on its model every control period, the plant applies the
//! first torque for that period (zero-order hold over the plant's own, finer steps), and
//! the tracking error is measured on the plant's true state.
use super::Mppi;
use crate::error::{Error, Result};
use crate::plant::Plant;
use crate::trajectory::Reference;
use delan_core::rollout::ForwardStep;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// A joint further than this from its reference (rad) ends the run as diverged.
pub const DIVERGED_RAD: f64 = 10.0;

/// One tracked reference.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackReport {
    pub label: String,
    /// Control periods run (the reference's samples minus one, or fewer if diverged).
    pub control_steps: usize,
    /// Mean over the control instants of sum_j (q_j - q*_j)^2, rad^2; None if diverged.
    pub q_mse: Option<f64>,
    /// The same for the velocities, (rad/s)^2; None if diverged.
    pub qd_mse: Option<f64>,
    /// Control cost: mean over the control periods of sum_j tau_j^2, (N m)^2.
    pub effort: Option<f64>,
    /// Control periods at which every candidate failed ([`Mppi::failures`]).
    pub plan_failures: usize,
    /// Time at which a joint left the reference by [`DIVERGED_RAD`] or the plant failed.
    pub diverged_at: Option<f64>,
    /// Median wall time of one planning call, ms.
    pub plan_ms: f64,
    /// Every `keep`-th control instant: time, q and q* (row-major, n per instant), for
    /// figures.
    pub t: Vec<f64>,
    pub q: Vec<f64>,
    pub q_ref: Vec<f64>,
}

/// Tracks `reference` (sampled at the planner's period) on `plant` from the reference's
/// first state, planning with `model`; keeps every `keep`-th instant for figures (0: none).
pub fn track(
    plant: &mut dyn Plant,
    model: &mut dyn ForwardStep,
    mppi: &mut Mppi,
    reference: &Reference,
    keep: usize,
) -> Result<TrackReport> {
    let n = plant.n_dof();
    let (h, dt) = (mppi.cfg.horizon, mppi.cfg.dt);
    if reference.n_dof != n || model.n_dof() != n || mppi.n != n {
        return Err(Error::Config(format!(
            "mpc: plant of {n} joints, model of {}, planner of {}, reference '{}' of {}",
            model.n_dof(),
            mppi.n,
            reference.label,
            reference.n_dof
        )));
    }
    if (reference.dt - dt).abs() > 1e-9 * dt || reference.len() < 2 {
        return Err(Error::Config(format!(
            "mpc: reference '{}' is sampled every {} s over {} samples; the planner needs \
             at least 2 samples every {dt} s",
            reference.label,
            reference.dt,
            reference.len()
        )));
    }
    let substeps = (dt / plant.dt()).round() as usize;
    if substeps == 0 || (substeps as f64 * plant.dt() - dt).abs() > 1e-9 * dt {
        return Err(Error::Config(format!(
            "mpc: the control period {dt} s is not a multiple of the plant's step {} s",
            plant.dt()
        )));
    }
    let (q0, qd0, _) = reference.state(0);
    plant.reset(q0, qd0)?;
    let len = reference.len();
    let (mut q_ref, mut qd_ref) = (vec![0.0; h * n], vec![0.0; h * n]);
    let (mut sq, mut sv, mut se) = (0.0, 0.0, 0.0);
    let mut times = Vec::with_capacity(len);
    let mut out = TrackReport {
        label: reference.label.clone(),
        control_steps: 0,
        q_mse: None,
        qd_mse: None,
        effort: None,
        plan_failures: 0,
        diverged_at: None,
        plan_ms: 0.0,
        t: Vec::new(),
        q: Vec::new(),
        q_ref: Vec::new(),
    };
    let mut tau = vec![0.0; n];
    for i in 0..len {
        let (q, qd) = plant.feedback();
        let (rq, rqd, _) = reference.state(i);
        let mut far = false;
        for j in 0..n {
            let (dq, dv) = (q[j] - rq[j], qd[j] - rqd[j]);
            far |= !(dq.abs() < DIVERGED_RAD && dv.is_finite());
            sq += dq * dq;
            sv += dv * dv;
        }
        if keep > 0 && i % keep == 0 {
            out.t.push(i as f64 * dt);
            out.q.extend_from_slice(q);
            out.q_ref.extend_from_slice(rq);
        }
        if far {
            out.diverged_at = Some(i as f64 * dt);
            break;
        }
        if i + 1 == len {
            break;
        }
        for t in 0..h {
            let (a, b, _) = reference.state((i + 1 + t).min(len - 1));
            q_ref[t * n..(t + 1) * n].copy_from_slice(a);
            qd_ref[t * n..(t + 1) * n].copy_from_slice(b);
        }
        let (q, qd) = (q.to_vec(), qd.to_vec());
        let start = Instant::now();
        tau.copy_from_slice(mppi.plan(model, &q, &qd, &q_ref, &qd_ref)?);
        times.push(start.elapsed().as_secs_f64() * 1e3);
        se += tau.iter().map(|t| t * t).sum::<f64>();
        out.control_steps += 1;
        let mut failed = false;
        for _ in 0..substeps {
            if plant.step(&tau).is_err() {
                failed = true;
                break;
            }
        }
        if failed {
            out.diverged_at = Some((i + 1) as f64 * dt);
            break;
        }
    }
    out.plan_failures = mppi.failures();
    times.sort_by(f64::total_cmp);
    out.plan_ms = times.get(times.len() / 2).copied().unwrap_or(0.0);
    if out.diverged_at.is_none() {
        out.q_mse = Some(sq / len as f64);
        out.qd_mse = Some(sv / len as f64);
        out.effort = Some(se / out.control_steps.max(1) as f64);
    }
    Ok(out)
}
