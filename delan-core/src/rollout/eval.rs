//! Rollout errors on recorded trajectories: windows of a trajectory replayed through a
//! forward model from their measured initial state under their measured torques, the
//! predicted positions and velocities compared with the measured ones after 1, 10, 100, ...
//! steps (what model-based control sees of a dynamics model, rather than one-step torques).
use super::{rollout, ForwardStep, Integrator};
use crate::dataset::Trajectory;
use crate::error::{invalid, Error, Result};
use serde::{Deserialize, Serialize};

/// Which windows are replayed, and how.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutOptions {
    /// Steps per window (the longest horizon).
    pub steps: usize,
    /// A window starts every this many samples of a trajectory.
    pub stride: usize,
    pub integrator: Integrator,
    /// Step length; `None`: each trajectory's time stamps, which must be uniform.
    pub dt: Option<f64>,
}

/// The errors after `steps` steps, averaged over the windows whose state was still finite
/// then.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HorizonError {
    pub steps: usize,
    /// mean_w sum_j (q_hat - q)_j^2 after `steps` steps.
    pub q_mse: f64,
    /// mean_w sum_j (qd_hat - qd)_j^2 after `steps` steps.
    pub qd_mse: f64,
    /// Windows whose state stopped being finite within `steps` steps (left out of the two
    /// means): a window that diverges at step 90 still counts in the 1- and 10-step errors.
    /// Results written before the count read 0.
    #[serde(default)]
    pub diverged: usize,
}

/// Rollout errors over every window of a set of trajectories.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutMetrics {
    pub integrator: Integrator,
    pub windows: usize,
    /// Windows whose state stopped being finite within the longest horizon (each
    /// horizon's own count is [`HorizonError::diverged`]).
    pub diverged: usize,
    /// At 1, 10, 100, ... steps up to and including `steps`.
    pub horizons: Vec<HorizonError>,
}

/// The horizons reported: powers of ten below `steps`, and `steps`.
pub fn horizons(steps: usize) -> Vec<usize> {
    let mut h: Vec<usize> = std::iter::successors(Some(1usize), |k| k.checked_mul(10))
        .take_while(|&k| k < steps)
        .collect();
    h.push(steps);
    h
}

/// The uniform step of a trajectory's time stamps (to 1e-6 relative), or an error naming
/// it.
fn uniform_dt(t: &Trajectory) -> Result<f64> {
    let refuse = |reason: &str| {
        Err(Error::Trajectory {
            trajectory: t.label.clone(),
            field: "t".into(),
            reason: format!("{reason}: give the step length"),
        })
    };
    let Some(ts) = &t.t else {
        return refuse("the trajectory has no time stamps");
    };
    let dt = (ts[ts.len() - 1] - ts[0]) / (ts.len() - 1) as f64;
    if !(dt.is_finite() && dt > 0.0)
        || ts
            .windows(2)
            .any(|w| ((w[1] - w[0]) - dt).abs() > 1e-6 * dt)
    {
        return refuse("the time stamps are not uniform");
    }
    Ok(dt)
}

/// Replays every window of `trajectories` through `model`; windows of one step length are
/// rolled out as one batch (a window that diverges is then replayed alone to tell it from
/// the others).
pub fn evaluate_rollouts(
    model: &mut dyn ForwardStep,
    trajectories: &[&Trajectory],
    opts: &RolloutOptions,
) -> Result<RolloutMetrics> {
    if opts.steps == 0 || opts.stride == 0 {
        return invalid(
            "rollout",
            format!("steps {}, stride {}", opts.steps, opts.stride),
            "steps and stride must be at least 1",
        );
    }
    let n = model.n_dof();
    let hs = horizons(opts.steps);
    // Per horizon: sums of the two errors and the windows scored (finite by then).
    let mut sums = vec![(0.0, 0.0, 0usize); hs.len()];
    let (mut windows, mut diverged) = (0, 0);
    // Batches of windows by step length, in order of first appearance.
    let mut groups: Vec<(f64, Vec<(&Trajectory, usize)>)> = Vec::new();
    for t in trajectories {
        if t.n_dof != n {
            return invalid(
                "rollout",
                &t.label,
                format!("{} joints, the model {n}", t.n_dof),
            );
        }
        if t.len() <= opts.steps {
            continue;
        }
        let dt = match opts.dt {
            Some(dt) => dt,
            None => uniform_dt(t)?,
        };
        let starts = (0..t.len() - opts.steps).step_by(opts.stride);
        let g = match groups.iter_mut().find(|(d, _)| *d == dt) {
            Some(g) => g,
            None => {
                groups.push((dt, Vec::new()));
                groups.last_mut().expect("just pushed")
            }
        };
        g.1.extend(starts.map(|s| (*t, s)));
    }
    for (dt, ws) in &groups {
        let gather = |ws: &[(&Trajectory, usize)], steps: usize| {
            let (mut q0, mut qd0) = (Vec::new(), Vec::new());
            let mut tau = vec![0.0; steps * ws.len() * n];
            for (b, (t, s)) in ws.iter().enumerate() {
                q0.extend_from_slice(&t.q[s * n..(s + 1) * n]);
                qd0.extend_from_slice(&t.qd[s * n..(s + 1) * n]);
                for k in 0..steps {
                    let at = (k * ws.len() + b) * n;
                    tau[at..at + n].copy_from_slice(&t.tau[(s + k) * n..(s + k + 1) * n]);
                }
            }
            (q0, qd0, tau)
        };
        // Scores the horizons `which` (indices into `hs`) of a rollout of the windows `ws`.
        let mut score = |ws: &[(&Trajectory, usize)], r: &super::Rollout, which: &[usize]| {
            for (b, (t, s)) in ws.iter().enumerate() {
                for &h in which {
                    let k = hs[h];
                    let m = (s + k) * n;
                    let p = b * n;
                    let dq: f64 = (0..n)
                        .map(|j| (r.q_at(k)[p + j] - t.q[m + j]).powi(2))
                        .sum();
                    let dv: f64 = (0..n)
                        .map(|j| (r.qd_at(k)[p + j] - t.qd[m + j]).powi(2))
                        .sum();
                    sums[h].0 += dq;
                    sums[h].1 += dv;
                    sums[h].2 += 1;
                }
            }
        };
        let all: Vec<usize> = (0..hs.len()).collect();
        windows += ws.len();
        let (q0, qd0, tau) = gather(ws, opts.steps);
        match rollout(model, opts.integrator, *dt, &q0, &qd0, &tau) {
            Ok(r) => score(ws, &r, &all),
            Err(crate::Error::Numerical { .. }) => {
                for w in ws.chunks(1) {
                    let (q0, qd0, tau) = gather(w, opts.steps);
                    match rollout(model, opts.integrator, *dt, &q0, &qd0, &tau) {
                        Ok(r) => score(w, &r, &all),
                        Err(crate::Error::Numerical { .. }) => {
                            diverged += 1;
                            // The horizons it reached still count: each replayed up to its
                            // own length (the torques of the first k steps are the same),
                            // the first one that diverges ending the window.
                            for (h, &k) in hs.iter().enumerate() {
                                let (q0, qd0, tau) = gather(w, k);
                                match rollout(model, opts.integrator, *dt, &q0, &qd0, &tau) {
                                    Ok(r) => score(w, &r, &[h]),
                                    Err(crate::Error::Numerical { .. }) => break,
                                    Err(e) => return Err(e),
                                }
                            }
                        }
                        Err(e) => return Err(e),
                    }
                }
            }
            Err(e) => return Err(e),
        }
    }
    if windows == 0 {
        return invalid(
            "rollout",
            opts.steps,
            "no trajectory is longer than the rollout's steps",
        );
    }
    let mean = |sum: f64, kept: usize| {
        if kept == 0 {
            f64::NAN
        } else {
            sum / kept as f64
        }
    };
    Ok(RolloutMetrics {
        integrator: opts.integrator,
        windows,
        diverged,
        horizons: hs
            .iter()
            .zip(&sums)
            .map(|(&steps, &(q, qd, kept))| HorizonError {
                steps,
                q_mse: mean(q, kept),
                qd_mse: mean(qd, kept),
                diverged: windows - kept,
            })
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// qdd = tau: a double integrator, whose rollouts are exact for piecewise-constant
    /// torques under RK4.
    struct Integrator2(usize);
    impl ForwardStep for Integrator2 {
        fn n_dof(&self) -> usize {
            self.0
        }
        fn accelerations(
            &mut self,
            _q: &[f64],
            _qd: &[f64],
            tau: &[f64],
            qdd: &mut [f64],
        ) -> Result<()> {
            qdd.copy_from_slice(tau);
            Ok(())
        }
    }

    /// The double integrator's exact trajectory from rest, tau = 1 on joint 0 and -2 on
    /// joint 1, `len` samples `dt` apart.
    fn exact(len: usize, dt: f64) -> Trajectory {
        let mut t = Trajectory {
            label: "exact".into(),
            n_dof: 2,
            t: Some((0..len).map(|i| i as f64 * dt).collect()),
            q: Vec::new(),
            qd: Vec::new(),
            qdd: Vec::new(),
            tau: Vec::new(),
            truth: None,
        };
        for i in 0..len {
            let s = i as f64 * dt;
            for a in [1.0, -2.0] {
                t.q.push(0.5 * a * s * s);
                t.qd.push(a * s);
                t.qdd.push(a);
                t.tau.push(a);
            }
        }
        t
    }

    /// A model that is exact until joint 0 passes 1 rad, then NaN: the windows of the exact
    /// trajectory starting at q_0 = 0, 0.125, 0.5, 1.125, 2, 3.125 (s = 0, 0.5, ..., 2.5)
    /// pass it within 10 steps of 0.1 s from the second on, within the first step from the
    /// fourth on. Each horizon counts the windows that diverged by then and averages the
    /// others, so the windows that diverge late still count at 1 step.
    #[test]
    fn a_window_that_diverges_late_still_counts_at_the_horizons_it_reached() {
        struct Brittle;
        impl ForwardStep for Brittle {
            fn n_dof(&self) -> usize {
                2
            }
            fn accelerations(
                &mut self,
                q: &[f64],
                _qd: &[f64],
                tau: &[f64],
                qdd: &mut [f64],
            ) -> Result<()> {
                for (i, o) in qdd.iter_mut().enumerate() {
                    *o = if q[i - i % 2] > 1.0 { f64::NAN } else { tau[i] };
                }
                Ok(())
            }
        }
        let t = exact(40, 0.1);
        let opts = RolloutOptions {
            steps: 10,
            stride: 5,
            integrator: Integrator::Rk4,
            dt: None,
        };
        let m = evaluate_rollouts(&mut Brittle, &[&t], &opts).unwrap();
        assert_eq!((m.windows, m.diverged), (6, 5));
        let counts: Vec<(usize, usize)> =
            m.horizons.iter().map(|h| (h.steps, h.diverged)).collect();
        assert_eq!(counts, vec![(1, 3), (10, 5)]);
        for h in &m.horizons {
            assert!(h.q_mse < 1e-24 && h.qd_mse < 1e-24, "{h:?}");
        }
        // Every window diverged within the first step: no error is defined, NaN, not 0.
        let late = Trajectory {
            q: t.q.iter().map(|q| q + 5.0).collect(),
            ..t
        };
        let m = evaluate_rollouts(&mut Brittle, &[&late], &opts).unwrap();
        assert_eq!(m.diverged, 6);
        assert!(m
            .horizons
            .iter()
            .all(|h| h.q_mse.is_nan() && h.diverged == 6));
    }

    /// A trajectory of the double integrator sampled exactly: the rollout errors are zero
    /// at every horizon, a model that is off by a constant acceleration a has the errors
    /// (1/2 a (k dt)^2)^2 and (a k dt)^2 per joint, and a trajectory without uniform time
    /// stamps is refused.
    #[test]
    fn rollout_errors_are_the_integrated_model_error() {
        let (n, dt) = (2, 0.1);
        let mut t = exact(40, dt);
        let opts = RolloutOptions {
            steps: 10,
            stride: 5,
            integrator: Integrator::Rk4,
            dt: None,
        };
        let m = evaluate_rollouts(&mut Integrator2(n), &[&t], &opts).unwrap();
        assert_eq!(m.windows, 6);
        assert_eq!(
            m.horizons.iter().map(|h| h.steps).collect::<Vec<_>>(),
            vec![1, 10]
        );
        for h in &m.horizons {
            assert!(h.q_mse < 1e-24 && h.qd_mse < 1e-24, "{h:?}");
        }
        // A model whose acceleration is off by a = 0.5 on every joint.
        struct Off;
        impl ForwardStep for Off {
            fn n_dof(&self) -> usize {
                2
            }
            fn accelerations(
                &mut self,
                _q: &[f64],
                _qd: &[f64],
                tau: &[f64],
                qdd: &mut [f64],
            ) -> Result<()> {
                for (o, t) in qdd.iter_mut().zip(tau) {
                    *o = t + 0.5;
                }
                Ok(())
            }
        }
        let m = evaluate_rollouts(&mut Off, &[&t], &opts).unwrap();
        for h in &m.horizons {
            let s = h.steps as f64 * dt;
            let (eq, ev) = (2.0 * (0.25 * s * s).powi(2), 2.0 * (0.5 * s).powi(2));
            assert!(
                (h.q_mse - eq).abs() < 1e-12 && (h.qd_mse - ev).abs() < 1e-12,
                "{h:?}"
            );
        }
        t.t.as_mut().unwrap()[3] += 0.01;
        let e = evaluate_rollouts(&mut Integrator2(n), &[&t], &opts)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not uniform"), "{e}");
    }
}
