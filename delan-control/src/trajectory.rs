//! Desired joint-space trajectories on a fixed time grid: the thesis' cosine trajectories
//! (section 4.1) and the character trajectories of the dataset, cropped, time-rescaled and
//! resampled to the control grid. Velocities and accelerations come from numerical
//! differentiation of the positions, as in the thesis.
use crate::error::{Error, Result};
use delan_core::Trajectory;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A desired trajectory: `len` samples of q, qd, qdd ((len, n_dof) row-major) spaced `dt`
/// apart starting at t = 0.
#[derive(Clone, Debug, PartialEq)]
pub struct Reference {
    pub label: String,
    pub n_dof: usize,
    /// Sample spacing, s.
    pub dt: f64,
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    pub qdd: Vec<f64>,
}

impl Reference {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.q.len() / self.n_dof.max(1)
    }

    /// True without samples.
    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }

    /// (len - 1) dt, s.
    pub fn duration(&self) -> f64 {
        self.len().saturating_sub(1) as f64 * self.dt
    }

    /// Desired (q, qd, qdd) of sample `i`.
    pub fn state(&self, i: usize) -> (&[f64], &[f64], &[f64]) {
        let n = self.n_dof;
        let r = i * n..(i + 1) * n;
        (&self.q[r.clone()], &self.qd[r.clone()], &self.qdd[r])
    }

    /// A reference from positions alone: qd and qdd by [`gradient`].
    pub fn from_positions(label: impl Into<String>, n_dof: usize, dt: f64, q: Vec<f64>) -> Self {
        let qd = gradient(&q, n_dof, dt);
        let qdd = gradient(&qd, n_dof, dt);
        Self {
            label: label.into(),
            n_dof,
            dt,
            q,
            qd,
            qdd,
        }
    }
}

/// Numerical derivative of the columns of `x` ((len, n) row-major, spacing `dt`) the way
/// numpy's `gradient` does it: central differences (x_{i+1} - x_{i-1}) / 2 dt inside,
/// one-sided first differences at both ends.
pub fn gradient(x: &[f64], n: usize, dt: f64) -> Vec<f64> {
    let len = x.len() / n.max(1);
    let mut out = vec![0.0; x.len()];
    if len < 2 {
        return out;
    }
    for j in 0..n {
        let at = |i: usize| x[i * n + j];
        out[j] = (at(1) - at(0)) / dt;
        out[(len - 1) * n + j] = (at(len - 1) - at(len - 2)) / dt;
        for i in 1..len - 1 {
            out[i * n + j] = (at(i + 1) - at(i - 1)) / (2.0 * dt);
        }
    }
    out
}

/// One cosine trajectory (thesis 4.1):
/// q_i(t) = q0_i + A_i cos(2 pi w_i beta t + sin(0.5 pi t)) on the joints with a frequency;
/// the other joints stay at q0.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CosineSpec {
    pub label: String,
    pub q0: Vec<f64>,
    pub amplitude: Vec<f64>,
    /// Frequencies w_i; joints beyond `omega.len()` are still.
    pub omega: Vec<f64>,
    /// Velocity scale beta.
    pub beta: f64,
}

/// The cosines' frequency tables, centres and amplitudes are the robots'
/// ([`crate::robots::CosineFamily`]).
impl CosineSpec {
    /// Analytic (q, qd, qdd) at time t (for checks): with phi = 2 pi w beta t + sin(pi t / 2),
    /// qd = -A sin(phi) phi', qdd = -A (cos(phi) phi'^2 + sin(phi) phi'').
    pub fn analytic(&self, t: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let n = self.q0.len();
        let (mut q, mut qd, mut qdd) = (self.q0.clone(), vec![0.0; n], vec![0.0; n]);
        for (i, w) in self.omega.iter().enumerate().take(n) {
            let phi = 2.0 * PI * w * self.beta * t + (0.5 * PI * t).sin();
            let dphi = 2.0 * PI * w * self.beta + 0.5 * PI * (0.5 * PI * t).cos();
            let ddphi = -0.25 * PI * PI * (0.5 * PI * t).sin();
            let a = self.amplitude[i];
            q[i] += a * phi.cos();
            qd[i] = -a * phi.sin() * dphi;
            qdd[i] = -a * (phi.cos() * dphi * dphi + phi.sin() * ddphi);
        }
        (q, qd, qdd)
    }

    /// The trajectory sampled every `dt` over `duration` seconds; qd, qdd numerical.
    pub fn reference(&self, duration: f64, dt: f64) -> Result<Reference> {
        check_grid(&self.label, duration, dt)?;
        let len = (duration / dt).round() as usize + 1;
        let n = self.q0.len();
        let mut q = Vec::with_capacity(len * n);
        for i in 0..len {
            q.extend(self.analytic(i as f64 * dt).0);
        }
        Ok(Reference::from_positions(self.label.clone(), n, dt, q))
    }
}

impl CosineSpec {
    /// The trajectory sampled every `dt` over `duration` seconds with the exact qd and qdd
    /// of [`CosineSpec::analytic`] (a model-predictive controller's reference: no
    /// differentiation error at the ends).
    pub fn exact_reference(&self, duration: f64, dt: f64) -> Result<Reference> {
        check_grid(&self.label, duration, dt)?;
        let len = (duration / dt).round() as usize + 1;
        let n = self.q0.len();
        let (mut q, mut qd, mut qdd) = (
            Vec::with_capacity(len * n),
            Vec::with_capacity(len * n),
            Vec::with_capacity(len * n),
        );
        for i in 0..len {
            let (a, b, c) = self.analytic(i as f64 * dt);
            q.extend(a);
            qd.extend(b);
            qdd.extend(c);
        }
        Ok(Reference {
            label: self.label.clone(),
            n_dof: n,
            dt,
            q,
            qd,
            qdd,
        })
    }
}

impl CosineSpec {
    /// Training data from a plant along this cosine: the exact (q, qd, qdd) every `dt` over
    /// `duration` seconds, time stamps, and the plant's torque `M qdd + c + g + tau_f(qd)`
    /// (its rigid body `model` by RNEA, its `friction` if any), with the rigid body's
    /// components (M qdd, c, g) as ground truth; labelled `label`.
    pub fn plant_trajectory(
        &self,
        model: &delan_sim::Model,
        friction: Option<&delan_sim::Friction>,
        duration: f64,
        dt: f64,
        label: String,
    ) -> Result<Trajectory> {
        use delan_sim::{gravity, nonlinear_effects, rnea, Data};
        check_grid(&self.label, duration, dt)?;
        let n = model.nv();
        let len = (duration / dt).round() as usize + 1;
        let mut data = Data::new(model);
        let mut tr = Trajectory {
            label,
            n_dof: n,
            t: Some(Vec::with_capacity(len)),
            q: Vec::with_capacity(len * n),
            qd: Vec::with_capacity(len * n),
            qdd: Vec::with_capacity(len * n),
            tau: Vec::with_capacity(len * n),
            truth: None,
        };
        let (mut m, mut c, mut g) = (Vec::new(), Vec::new(), Vec::new());
        let mut tau_f = vec![0.0; n];
        for i in 0..len {
            let t = i as f64 * dt;
            let (q, qd, qdd) = self.analytic(t);
            let g_i = gravity(model, &mut data, &q).clone();
            let nle = nonlinear_effects(model, &mut data, &q, &qd).clone();
            let tau_rb = rnea(model, &mut data, &q, &qd, &qdd).clone();
            if let Some(f) = friction {
                f.torque_into(&qd, &mut tau_f);
            }
            for j in 0..n {
                m.push(tau_rb[j] - nle[j]);
                c.push(nle[j] - g_i[j]);
                g.push(g_i[j]);
                tr.tau.push(tau_rb[j] + tau_f[j]);
            }
            tr.t.as_mut().expect("time stamps").push(t);
            tr.q.extend(q);
            tr.qd.extend(qd);
            tr.qdd.extend(qdd);
        }
        tr.truth = Some(delan_core::dataset::GroundTruth { m, c, g, h: None });
        Ok(tr)
    }
}

fn check_grid(label: &str, duration: f64, dt: f64) -> Result<()> {
    if !(dt.is_finite() && dt > 0.0 && duration.is_finite() && duration >= 2.0 * dt) {
        return Err(Error::Trajectory {
            label: label.to_string(),
            reason: format!("duration {duration} s and step {dt} s give no trajectory"),
        });
    }
    Ok(())
}

/// How a character becomes a desired trajectory.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CharacterSpec {
    /// Total time after rescaling, s.
    pub duration: f64,
    /// Samples at the start and end whose joint speed |qd| is below this fraction of the
    /// trajectory's peak speed count as still and are cropped (the recordings never reach
    /// exactly zero velocity).
    pub still_fraction: f64,
}

impl Default for CharacterSpec {
    fn default() -> Self {
        Self {
            duration: 3.0,
            still_fraction: 0.05,
        }
    }
}

/// A character from the dataset as a desired trajectory: the still start and end are
/// cropped, the time is rescaled to `spec.duration`, q is resampled on a `dt` grid by a
/// natural cubic spline per joint (C2, so numerical qdd has no kinks), and qd, qdd follow by
/// [`gradient`].
pub fn character(traj: &Trajectory, spec: &CharacterSpec, dt: f64) -> Result<Reference> {
    check_grid(&traj.label, spec.duration, dt)?;
    let n = traj.n_dof;
    let len = traj.len();
    let bad = |reason: String| Error::Trajectory {
        label: traj.label.clone(),
        reason,
    };
    if len < 4 {
        return Err(bad(format!("{len} samples are too few")));
    }
    // Time stamps of the recording; without them, the speed threshold works on indices.
    let t_src: Vec<f64> = match &traj.t {
        Some(t) => t.clone(),
        None => (0..len).map(|i| i as f64).collect(),
    };
    let src_dt = (t_src[len - 1] - t_src[0]) / (len - 1) as f64;
    let qd_src = gradient(&traj.q, n, src_dt);
    let speed: Vec<f64> = (0..len)
        .map(|i| {
            qd_src[i * n..(i + 1) * n]
                .iter()
                .map(|v| v * v)
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    let peak = speed.iter().cloned().fold(0.0, f64::max);
    if peak.is_nan() || peak <= 0.0 {
        return Err(bad("the trajectory never moves".into()));
    }
    let thresh = spec.still_fraction * peak;
    let first = speed.iter().position(|s| *s > thresh).unwrap_or(0);
    let last = speed.iter().rposition(|s| *s > thresh).unwrap_or(len - 1);
    if last < first + 3 {
        return Err(bad(
            "almost nothing left after cropping the still ends".into()
        ));
    }
    let t0 = t_src[first];
    let scale = spec.duration / (t_src[last] - t0);
    let knots: Vec<f64> = t_src[first..=last]
        .iter()
        .map(|t| (t - t0) * scale)
        .collect();
    let out_len = (spec.duration / dt).round() as usize + 1;
    let mut q = vec![0.0; out_len * n];
    for j in 0..n {
        let y: Vec<f64> = (first..=last).map(|i| traj.q[i * n + j]).collect();
        let spline = NaturalSpline::new(&knots, &y);
        for i in 0..out_len {
            q[i * n + j] = spline.eval((i as f64 * dt).min(spec.duration));
        }
    }
    Ok(Reference::from_positions(traj.label.clone(), n, dt, q))
}

/// Natural cubic spline through (x_i, y_i) (second derivative zero at both ends).
struct NaturalSpline {
    x: Vec<f64>,
    y: Vec<f64>,
    /// Second derivatives at the knots.
    m: Vec<f64>,
}

impl NaturalSpline {
    fn new(x: &[f64], y: &[f64]) -> Self {
        let k = x.len();
        let mut m = vec![0.0; k];
        if k > 2 {
            // Tridiagonal system for the interior second derivatives (Thomas algorithm).
            let mut c = vec![0.0; k];
            let mut d = vec![0.0; k];
            for i in 1..k - 1 {
                let h0 = x[i] - x[i - 1];
                let h1 = x[i + 1] - x[i];
                let a = h0 / 6.0;
                let b = (h0 + h1) / 3.0;
                let cc = h1 / 6.0;
                let r = (y[i + 1] - y[i]) / h1 - (y[i] - y[i - 1]) / h0;
                let denom = b - a * c[i - 1];
                c[i] = cc / denom;
                d[i] = (r - a * d[i - 1]) / denom;
            }
            for i in (1..k - 1).rev() {
                m[i] = d[i] - c[i] * m[i + 1];
            }
        }
        Self {
            x: x.to_vec(),
            y: y.to_vec(),
            m,
        }
    }

    fn eval(&self, t: f64) -> f64 {
        let k = self.x.len();
        let i = match self.x.partition_point(|xi| *xi <= t) {
            0 => 0,
            p if p >= k => k - 2,
            p => p - 1,
        };
        let (x0, x1) = (self.x[i], self.x[i + 1]);
        let h = x1 - x0;
        let a = (x1 - t) / h;
        let b = (t - x0) / h;
        a * self.y[i]
            + b * self.y[i + 1]
            + ((a * a * a - a) * self.m[i] + (b * b * b - b) * self.m[i + 1]) * h * h / 6.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_is_exact_on_quadratics_inside() {
        let dt = 0.01;
        let q: Vec<f64> = (0..50).map(|i| (i as f64 * dt).powi(2)).collect();
        let d = gradient(&q, 1, dt);
        for (i, v) in d.iter().enumerate().take(49).skip(1) {
            assert!((v - 2.0 * i as f64 * dt).abs() < 1e-9);
        }
    }

    #[test]
    fn numerical_cosine_matches_analytic() {
        let spec = crate::robots::two_link::cosines()
            .spec("cos_1", 0.1, &[], &[])
            .unwrap();
        let dt = 0.002;
        let r = spec.reference(2.0, dt).unwrap();
        assert_eq!(r.len(), 1001);
        let mut worst = [0.0f64; 3];
        for i in 5..r.len() - 5 {
            let (q, qd, qdd) = spec.analytic(i as f64 * dt);
            let (rq, rqd, rqdd) = r.state(i);
            for j in 0..2 {
                worst[0] = worst[0].max((q[j] - rq[j]).abs());
                worst[1] = worst[1].max((qd[j] - rqd[j]).abs() / (1.0 + qd[j].abs()));
                worst[2] = worst[2].max((qdd[j] - rqdd[j]).abs() / (1.0 + qdd[j].abs()));
            }
        }
        assert!(worst[0] < 1e-12, "{worst:?}");
        assert!(worst[1] < 1e-3, "{worst:?}");
        assert!(worst[2] < 1e-2, "{worst:?}");
    }

    #[test]
    fn spline_interpolates_and_is_smooth() {
        let x: Vec<f64> = (0..20).map(|i| i as f64 * 0.3).collect();
        let y: Vec<f64> = x.iter().map(|v| v.sin()).collect();
        let s = NaturalSpline::new(&x, &y);
        for (xi, yi) in x.iter().zip(&y) {
            assert!((s.eval(*xi) - yi).abs() < 1e-12);
        }
        assert!((s.eval(2.0) - 2.0f64.sin()).abs() < 1e-3);
    }

    #[test]
    fn unknown_cosine_is_an_error() {
        let two = crate::robots::two_link::cosines();
        let e = two.spec("cos_9", 1.0, &[], &[]).unwrap_err().to_string();
        assert!(e.contains("cos_9") && e.contains("cos_3"), "{e}");
        assert!(two.spec("cos_3", 1.0, &[], &[]).is_ok());
        let wam = crate::robots::wam7::cosines();
        let e = wam
            .spec("cos_0", 1.0, &[0.0; 2], &[1.0; 2])
            .unwrap_err()
            .to_string();
        assert!(e.contains("4 joint limits, got 2"), "{e}");
    }
}
