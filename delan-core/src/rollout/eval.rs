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

/// The errors after `steps` steps, averaged over the windows that stayed finite.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HorizonError {
    pub steps: usize,
    /// mean_w sum_j (q_hat - q)_j^2 after `steps` steps.
    pub q_mse: f64,
    /// mean_w sum_j (qd_hat - qd)_j^2 after `steps` steps.
    pub qd_mse: f64,
}

/// Rollout errors over every window of a set of trajectories.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutMetrics {
    pub integrator: Integrator,
    pub windows: usize,
    /// Windows whose state stopped being finite (left out of the errors).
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
    let mut sums = vec![(0.0, 0.0); hs.len()];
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
        let gather = |ws: &[(&Trajectory, usize)]| {
            let (mut q0, mut qd0) = (Vec::new(), Vec::new());
            let mut tau = vec![0.0; opts.steps * ws.len() * n];
            for (b, (t, s)) in ws.iter().enumerate() {
                q0.extend_from_slice(&t.q[s * n..(s + 1) * n]);
                qd0.extend_from_slice(&t.qd[s * n..(s + 1) * n]);
                for k in 0..opts.steps {
                    let at = (k * ws.len() + b) * n;
                    tau[at..at + n].copy_from_slice(&t.tau[(s + k) * n..(s + k + 1) * n]);
                }
            }
            (q0, qd0, tau)
        };
        let mut score = |ws: &[(&Trajectory, usize)], r: &super::Rollout| {
            for (b, (t, s)) in ws.iter().enumerate() {
                for (h, &k) in hs.iter().enumerate() {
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
                }
            }
        };
        windows += ws.len();
        let (q0, qd0, tau) = gather(ws);
        match rollout(model, opts.integrator, *dt, &q0, &qd0, &tau) {
            Ok(r) => score(ws, &r),
            Err(crate::Error::Numerical { .. }) => {
                for w in ws.chunks(1) {
                    let (q0, qd0, tau) = gather(w);
                    match rollout(model, opts.integrator, *dt, &q0, &qd0, &tau) {
                        Ok(r) => score(w, &r),
                        Err(crate::Error::Numerical { .. }) => diverged += 1,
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
    let kept = (windows - diverged).max(1) as f64;
    Ok(RolloutMetrics {
        integrator: opts.integrator,
        windows,
        diverged,
        horizons: hs
            .iter()
            .zip(&sums)
            .map(|(&steps, &(q, qd))| HorizonError {
                steps,
                q_mse: if diverged == windows {
                    f64::NAN
                } else {
                    q / kept
                },
                qd_mse: if diverged == windows {
                    f64::NAN
                } else {
                    qd / kept
                },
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

    /// A trajectory of the double integrator sampled exactly: the rollout errors are zero
    /// at every horizon, a model that is off by a constant acceleration a has the errors
    /// (1/2 a (k dt)^2)^2 and (a k dt)^2 per joint, and a trajectory without uniform time
    /// stamps is refused.
    #[test]
    fn rollout_errors_are_the_integrated_model_error() {
        let (n, len, dt) = (2, 40, 0.1);
        let mut t = Trajectory {
            label: "exact".into(),
            n_dof: n,
            t: Some((0..len).map(|i| i as f64 * dt).collect()),
            q: Vec::new(),
            qd: Vec::new(),
            qdd: Vec::new(),
            tau: Vec::new(),
            truth: None,
        };
        // tau = 1 on joint 0, -2 on joint 1, from rest at the origin.
        for i in 0..len {
            let s = i as f64 * dt;
            for a in [1.0, -2.0] {
                t.q.push(0.5 * a * s * s);
                t.qd.push(a * s);
                t.qdd.push(a);
                t.tau.push(a);
            }
        }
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
