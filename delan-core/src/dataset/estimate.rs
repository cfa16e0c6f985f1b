//! What a real log lacks, estimated: the sample rate, the velocities and the accelerations.
//!
//! Derivatives come from a Savitzky-Golay filter: at each sample, a polynomial of degree
//! `order` fitted by least squares to the `window` samples around it, differentiated
//! analytically. It was chosen over a zero-phase low-pass + central difference because it is
//! one linear, zero-phase operation whose bias is known (exact for polynomials up to
//! `order`, so it keeps the peaks of accelerations a low-pass flattens), it needs no padding
//! at the ends of a trajectory (the first and last half-windows are the derivatives of the
//! edge polynomials, not of reflected data), and its one knob, the window, is a time span.
//! The acceleration comes by default from the second derivative of the positions, the raw
//! measurement: logged velocities are often themselves filtered differences of q, lagged
//! by the robot's filter, and on simulated logs the second derivative of q was as accurate
//! or more in 14 of 18 rate/noise/robot cases (the README's table). [`QddFrom::Qd`] takes
//! the first derivative of logged velocities instead, better where they come from a clean
//! sensor.
use crate::dataset::{check_field, GroundTruth, Trajectory};
use crate::error::{Error, Result};
use nalgebra::DMatrix;
use serde::Serialize;

/// Time span of the default window: 11-101 samples at 100-1000 Hz. A cubic fit over 0.1 s
/// passes motions up to about 25 Hz at 1 kHz (robot motions are a few Hz) and averages
/// sensor noise over enough samples; chosen on simulated logs of other seeds than the
/// tests' (the README's estimation table gives the errors).
pub const DEFAULT_WINDOW_SECONDS: f64 = 0.1;
/// Default polynomial degree; odd, because for a symmetric window the derivative of the
/// degree-2k fit equals that of the degree-(2k+1) fit, so the odd degree is free.
pub const DEFAULT_ORDER: usize = 3;
/// Below this R^2 of logged qd against the smoothed dq/dt, import warns.
pub const QD_CONSISTENCY_WARNING: f64 = 0.9;
/// Samples spanned by each difference when the rate is inferred: wider spans make noise in
/// qd a smaller fraction of its integral (the least-squares slope is biased by about
/// var(noise) / (span * var(qd))).
const RATE_SPAN: usize = 10;

/// A Savitzky-Golay differentiator: degree-`order` least-squares polynomials over `window`
/// samples (odd), evaluated as fixed weights.
#[derive(Clone, Debug, PartialEq)]
pub struct SavitzkyGolay {
    pub window: usize,
    pub order: usize,
}

impl SavitzkyGolay {
    /// Checks the window (odd, greater than `order + 1`, so the fit smooths) and the order
    /// (1..=8).
    pub fn new(window: usize, order: usize) -> Result<Self> {
        if !(1..=8).contains(&order) {
            return Err(Error::Config(format!(
                "Savitzky-Golay order {order} must be in 1..=8"
            )));
        }
        if window.is_multiple_of(2) || window < order + 2 {
            return Err(Error::Config(format!(
                "Savitzky-Golay window {window} must be odd and at least order + 2 = {}",
                order + 2
            )));
        }
        Ok(Self { window, order })
    }

    /// The default filter at `rate_hz`: [`DEFAULT_ORDER`], the odd window nearest to
    /// [`DEFAULT_WINDOW_SECONDS`] * rate, at least order + 2 (rounded up to odd).
    pub fn for_rate(rate_hz: f64, window: Option<usize>, order: usize) -> Result<Self> {
        let w = match window {
            Some(w) => w,
            None => {
                let min = (order + 2) | 1;
                let raw = (DEFAULT_WINDOW_SECONDS * rate_hz).round();
                let raw = if raw.is_finite() {
                    raw.min(1e6) as usize
                } else {
                    min
                };
                (raw | 1).max(min)
            }
        };
        Self::new(w, order)
    }

    /// Weights w such that sum_i w_i x_i is the `deriv`-th derivative, in units of samples,
    /// at window position `at` of the least-squares polynomial through x_0..x_{window-1}:
    /// w = D(at) (A^T A)^-1 A^T with A_ij = s_i^j, s scaled to [-1, 1] for conditioning.
    pub fn weights(&self, at: usize, deriv: usize) -> Vec<f64> {
        self.weights_from(&self.pseudo_inverse(), at, deriv)
    }

    /// [`Self::weights`] from the pseudo-inverse, computed once by the caller.
    fn weights_from(&self, pinv: &DMatrix<f64>, at: usize, deriv: usize) -> Vec<f64> {
        let d = self.evaluation(at, deriv);
        (0..self.window)
            .map(|i| {
                (deriv..=self.order)
                    .map(|j| d[j] * pinv[(j, i)])
                    .sum::<f64>()
                    / self.half().powi(deriv as i32)
            })
            .collect()
    }

    /// (A^T A)^-1 A^T, the (order + 1, window) matrix that maps a window of samples to the
    /// coefficients of its least-squares polynomial in the scaled position s (one SVD).
    fn pseudo_inverse(&self) -> DMatrix<f64> {
        let (half, order) = (self.half(), self.order);
        let s = |i: usize| (i as f64 - half) / half;
        DMatrix::from_fn(self.window, order + 1, |i, j| s(i).powi(j as i32))
            .pseudo_inverse(1e-12)
            .expect("SVD of a Vandermonde matrix with distinct nodes")
    }

    /// Half the window, the scale from positions in samples to s in [-1, 1].
    fn half(&self) -> f64 {
        (self.window - 1) as f64 / 2.0
    }

    /// Entry j (for j >= `deriv`): the `deriv`-th derivative of s^j with respect to s at
    /// window position `at`; entries below `deriv` are 0. Divided by half^deriv, it is the
    /// derivative in units of samples.
    fn evaluation(&self, at: usize, deriv: usize) -> Vec<f64> {
        let half = self.half();
        let u = (at as f64 - half) / half;
        (0..=self.order)
            .map(|j| {
                if j < deriv {
                    return 0.0;
                }
                let falling: f64 = (j - deriv + 1..=j).map(|k| k as f64).product();
                falling * u.powi((j - deriv) as i32)
            })
            .collect()
    }

    /// The `deriv`-th time derivative of each column of the (len, n) row-major array `x`
    /// sampled every `dt` seconds. Interior samples use the centred window; the first and
    /// last half-windows use the edge window's polynomial at their own positions.
    ///
    /// The edge polynomial is fitted once per edge and column (its coefficients, the
    /// pseudo-inverse times the window) and evaluated at each edge position, instead of
    /// building each position's weights: that was one SVD and one window-long sum per edge
    /// sample, quadratic in the window, so 135 s for 25,001 rows at 200 kHz, whose default
    /// window is 20,001 samples. The two agree to rounding: within 1e-12 of the derivative's
    /// scale at 100 Hz to 1 kHz, and the fits are the closer to the exact least-squares
    /// answer (3.6e-13 against 3.4e-12 on the 200 kHz log). The interior rows are
    /// computed as before, bit for bit.
    pub fn derivative(&self, x: &[f64], n: usize, dt: f64, deriv: usize) -> Result<Vec<f64>> {
        let len = x.len() / n.max(1);
        if deriv > self.order {
            return Err(Error::Config(format!(
                "derivative {deriv} of a degree-{} fit is zero",
                self.order
            )));
        }
        if len < self.window {
            return Err(Error::Config(format!(
                "{len} samples are fewer than the Savitzky-Golay window of {}",
                self.window
            )));
        }
        let w = self.window;
        let half = w / 2;
        let scale = dt.powi(-(deriv as i32));
        let pinv = self.pseudo_inverse();
        let centre = self.weights_from(&pinv, half, deriv);
        let mut out = vec![0.0; x.len()];
        // The interior, column by column over a contiguous copy, BLOCK rows at a time. Each
        // row's sum is still taken in window order from -0.0 (as `Iterator::sum`), so the
        // numbers are those of one sum per row, bit for bit; but one sum alone waits on each
        // addition before the next, and BLOCK independent ones keep the adder busy.
        const BLOCK: usize = 8;
        let mut col = vec![0.0; len];
        for j in 0..n {
            for (i, c) in col.iter_mut().enumerate() {
                *c = x[i * n + j];
            }
            let mut row = half;
            while row < len - half {
                let rows = BLOCK.min(len - half - row);
                let mut acc = [-0.0f64; BLOCK];
                if rows == BLOCK {
                    for (k, wk) in centre.iter().enumerate() {
                        let v: &[f64; BLOCK] = col[row - half + k..][..BLOCK]
                            .try_into()
                            .expect("BLOCK samples");
                        for (a, v) in acc.iter_mut().zip(v) {
                            *a += wk * v;
                        }
                    }
                } else {
                    for (k, wk) in centre.iter().enumerate() {
                        let v = &col[row - half + k..][..rows];
                        for (a, v) in acc.iter_mut().zip(v) {
                            *a += wk * v;
                        }
                    }
                }
                for (r, a) in acc[..rows].iter().enumerate() {
                    out[(row + r) * n + j] = a * scale;
                }
                row += rows;
            }
        }
        // The edge windows, samples 0..w for the first half-window of rows and len-w..len
        // for the last, each row evaluated at its own position in its window. The fit is of
        // the samples less the window's middle one (added back to the constant term): the
        // same polynomial, since a least-squares fit reproduces constants, but its sums no
        // longer carry the signal's offset, whose rounding would swamp a small derivative.
        let per_sample = self.half().powi(deriv as i32);
        for (start, rows) in [(0, 0..half), (len - w, len - half..len)] {
            for j in 0..n {
                let offset = x[(start + half) * n + j];
                let mut coef: Vec<f64> = (0..=self.order)
                    .map(|p| {
                        (0..w)
                            .map(|i| pinv[(p, i)] * (x[(start + i) * n + j] - offset))
                            .sum::<f64>()
                    })
                    .collect();
                coef[0] += offset;
                for row in rows.clone() {
                    let d = self.evaluation(row - start, deriv);
                    let v: f64 = (deriv..=self.order).map(|p| d[p] * coef[p]).sum();
                    out[row * n + j] = v / per_sample * scale;
                }
            }
        }
        Ok(out)
    }
}

/// How the sample rate of a log is found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RateSpec {
    /// From the time stamps if logged, else inferred from q and qd.
    Auto,
    /// Given, in Hz.
    Hz(f64),
}

impl std::str::FromStr for RateSpec {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        if s == "auto" {
            return Ok(RateSpec::Auto);
        }
        match s.parse::<f64>() {
            Ok(hz) if hz.is_finite() && hz > 0.0 => Ok(RateSpec::Hz(hz)),
            _ => Err(Error::Config(format!(
                "rate '{s}' must be 'auto' or a positive number of Hz"
            ))),
        }
    }
}

/// What a missing qdd is differentiated from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum QddFrom {
    /// Second derivative of q.
    #[default]
    Q,
    /// First derivative of the logged qd (of q's estimate when qd is missing too).
    Qd,
}

impl std::str::FromStr for QddFrom {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "q" => Ok(QddFrom::Q),
            "qd" => Ok(QddFrom::Qd),
            other => Err(Error::Config(format!("qdd source '{other}' (q, qd)"))),
        }
    }
}

/// Settings of the estimation: rate, the Savitzky-Golay window (`None`: from the rate) and
/// order, and what qdd is differentiated from.
#[derive(Clone, Debug, PartialEq)]
pub struct EstimateOptions {
    pub rate: RateSpec,
    pub window: Option<usize>,
    pub order: usize,
    pub qdd_from: QddFrom,
}

impl Default for EstimateOptions {
    fn default() -> Self {
        Self {
            rate: RateSpec::Auto,
            window: None,
            order: DEFAULT_ORDER,
            qdd_from: QddFrom::Q,
        }
    }
}

/// A trajectory as logged: velocities, accelerations and time stamps may be missing.
#[derive(Clone, Debug, PartialEq)]
pub struct RawTrajectory {
    pub label: String,
    pub n_dof: usize,
    pub t: Option<Vec<f64>>,
    pub q: Vec<f64>,
    pub qd: Option<Vec<f64>>,
    pub qdd: Option<Vec<f64>>,
    pub tau: Vec<f64>,
    pub truth: Option<GroundTruth>,
}

/// Where a field of an imported trajectory came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// In the log.
    Logged,
    /// Savitzky-Golay first derivative of the logged velocities.
    SavgolOfQd,
    /// Savitzky-Golay derivative (first or second) of the logged positions.
    SavgolOfQ,
    /// The time stamps' mean step.
    TimeColumn,
    /// Given by the user.
    Given,
    /// Least squares of dq against the integral of qd.
    InferredFromQd,
}

/// What import found and estimated for one trajectory.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EstimateReport {
    pub label: String,
    pub samples: usize,
    pub n_dof: usize,
    /// None when nothing needed the rate and it could not be found.
    pub rate_hz: Option<f64>,
    pub rate_source: Option<Source>,
    /// R^2 of the rate fit (inferred rates only).
    pub rate_fit_r2: Option<f64>,
    /// max_i |dt_i - mean dt| / mean dt of logged time stamps.
    pub dt_jitter: Option<f64>,
    pub qd_source: Source,
    pub qdd_source: Source,
    /// R^2 of the logged qd against the smoothed dq/dt, pooled over joints.
    pub qd_consistency: Option<f64>,
    /// The same per joint (None for a joint that does not move).
    pub qd_consistency_per_joint: Option<Vec<Option<f64>>>,
    /// The Savitzky-Golay filter used, where one was.
    pub savgol_window: Option<usize>,
    pub savgol_order: Option<usize>,
    pub warnings: Vec<String>,
}

/// Rate and jitter of time stamps: rate = (len - 1) / (t_last - t_first); the stamps must
/// increase, and no step may differ from the mean by more than half of it (a gap or a
/// repeated stamp breaks the uniform sampling every estimator here assumes).
pub fn rate_from_time(t: &[f64]) -> std::result::Result<(f64, f64), String> {
    if t.len() < 2 {
        return Err("fewer than two time stamps".into());
    }
    let mean = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
    if !(mean > 0.0 && mean.is_finite()) {
        return Err(format!(
            "time does not increase ({} to {})",
            t[0],
            t[t.len() - 1]
        ));
    }
    let mut jitter: f64 = 0.0;
    for (i, w) in t.windows(2).enumerate() {
        let dt = w[1] - w[0];
        let dev = (dt - mean).abs() / mean;
        if dev > 0.5 {
            return Err(format!(
                "the step from sample {i} to {} is {dt} s, the mean step {mean} s: a gap, a repeated or \
                 a decreasing stamp (resample or split the log there)",
                i + 1
            ));
        }
        jitter = jitter.max(dev);
    }
    Ok((1.0 / mean, jitter))
}

/// The rate that makes logged qd consistent with q: with D_i = q_{i+k} - q_i and S_i the
/// trapezoid sum of qd over the same k steps, dt = sum D S / sum S^2 over samples and
/// joints. Returns (rate, R^2 of the fit).
pub fn infer_rate(q: &[f64], qd: &[f64], n: usize) -> std::result::Result<(f64, f64), String> {
    let len = q.len() / n.max(1);
    if len < 3 {
        return Err("fewer than three samples".into());
    }
    let k = RATE_SPAN.min(len - 1);
    let (mut sds, mut sss) = (0.0, 0.0);
    let mut pairs = Vec::with_capacity((len - k) * n);
    for i in 0..len - k {
        for j in 0..n {
            let d = q[(i + k) * n + j] - q[i * n + j];
            let s: f64 = (0..=k)
                .map(|m| {
                    let w = if m == 0 || m == k { 0.5 } else { 1.0 };
                    w * qd[(i + m) * n + j]
                })
                .sum();
            sds += d * s;
            sss += s * s;
            pairs.push((d, s));
        }
    }
    if sss == 0.0 {
        return Err("qd is zero throughout".into());
    }
    let dt = sds / sss;
    let mean_d = pairs.iter().map(|p| p.0).sum::<f64>() / pairs.len() as f64;
    let ss_res: f64 = pairs.iter().map(|(d, s)| (d - dt * s).powi(2)).sum();
    let ss_tot: f64 = pairs.iter().map(|(d, _)| (d - mean_d).powi(2)).sum();
    let r2 = if ss_tot > 0.0 {
        1.0 - ss_res / ss_tot
    } else {
        f64::NAN
    };
    if dt.is_nan() || dt <= 0.0 || r2.is_nan() || r2 < 0.5 {
        return Err(format!(
            "qd does not follow the motion of q (fitted step {dt:.3e} s, R^2 {r2:.3}): a unit, sign or \
             lag problem in qd"
        ));
    }
    Ok((1.0 / dt, r2))
}

/// R^2 of logged `qd` against `qd_hat` (the smoothed dq/dt): 1 - SS_res / SS_tot, with
/// SS_tot about each joint's mean; pooled over joints, and per joint (None where SS_tot = 0).
pub fn qd_consistency(qd: &[f64], qd_hat: &[f64], n: usize) -> (f64, Vec<Option<f64>>) {
    let len = qd.len() / n.max(1);
    let (mut res_all, mut tot_all) = (0.0, 0.0);
    let per = (0..n)
        .map(|j| {
            let col = |v: &[f64], i: usize| v[i * n + j];
            let mean = (0..len).map(|i| col(qd, i)).sum::<f64>() / len as f64;
            let res: f64 = (0..len)
                .map(|i| (col(qd, i) - col(qd_hat, i)).powi(2))
                .sum();
            let tot: f64 = (0..len).map(|i| (col(qd, i) - mean).powi(2)).sum();
            res_all += res;
            tot_all += tot;
            (tot > 0.0).then(|| 1.0 - res / tot)
        })
        .collect();
    let all = if tot_all > 0.0 {
        1.0 - res_all / tot_all
    } else {
        f64::NAN
    };
    (all, per)
}

/// A trajectory with every field, from a log that may lack t, qd and qdd: the rate from the
/// stamps, the options or q and qd (in that order), then qd and qdd by Savitzky-Golay where
/// missing, and qd's consistency with q where both are logged. Logged fields are kept as
/// they are (never smoothed).
pub fn complete(
    raw: RawTrajectory,
    opts: &EstimateOptions,
) -> Result<(Trajectory, EstimateReport)> {
    let n = raw.n_dof;
    let label = raw.label.clone();
    let err = |field: &str, reason: String| Error::Trajectory {
        trajectory: label.clone(),
        field: field.to_string(),
        reason,
    };
    if n == 0 {
        return Err(err("q", "no joints".into()));
    }
    let len = raw.q.len() / n;
    if len == 0 {
        return Err(err("q", "no samples".into()));
    }
    check_field(&label, "q", &raw.q, n, len)?;
    check_field(&label, "tau", &raw.tau, n, len)?;
    for (name, v) in [("qd", &raw.qd), ("qdd", &raw.qdd), ("t", &raw.t)] {
        if let Some(v) = v {
            check_field(&label, name, v, if name == "t" { 1 } else { n }, len)?;
        }
    }
    let mut warnings = Vec::new();
    let mut dt_jitter = None;
    let mut rate_fit_r2 = None;
    let mut rate_problem = None;
    let rate: Option<(f64, Source)> = match (opts.rate, &raw.t) {
        (RateSpec::Hz(hz), t) => {
            if let Some(t) = t {
                match rate_from_time(t) {
                    Ok((from_t, _)) if ((from_t - hz) / hz).abs() > 0.01 => warnings.push(format!(
                        "the time stamps say {from_t:.4} Hz, --rate says {hz} Hz; using {hz} Hz"
                    )),
                    Ok(_) => {}
                    // The rate is the user's, but stamps that go back or jump say the log is
                    // not uniformly sampled, which --rate assumes (issue 32, defect 21).
                    Err(e) => warnings.push(format!(
                        "the time stamps are not uniform ({e}); using --rate {hz} Hz as given, \
                         the t column kept as logged"
                    )),
                }
            }
            Some((hz, Source::Given))
        }
        (RateSpec::Auto, Some(t)) => {
            let (hz, jitter) = rate_from_time(t).map_err(|e| err("t", e))?;
            if jitter > 0.05 {
                warnings.push(format!(
                    "time steps vary by up to {:.0} % of the mean; the estimators assume a uniform rate",
                    jitter * 100.0
                ));
            }
            dt_jitter = Some(jitter);
            Some((hz, Source::TimeColumn))
        }
        (RateSpec::Auto, None) => match &raw.qd {
            Some(qd) => match infer_rate(&raw.q, qd, n) {
                Ok((hz, r2)) => {
                    rate_fit_r2 = Some(r2);
                    Some((hz, Source::InferredFromQd))
                }
                Err(e) => {
                    rate_problem = Some(e);
                    None
                }
            },
            None => {
                rate_problem = Some("no time stamps and no logged qd to infer it from".into());
                None
            }
        },
    };
    let needs_estimate = raw.qd.is_none() || raw.qdd.is_none();
    let (rate_hz, rate_source) = match rate {
        Some((hz, s)) => (Some(hz), Some(s)),
        None if needs_estimate => {
            return Err(err(
                if raw.qdd.is_none() { "qdd" } else { "qd" },
                format!(
                    "missing, and estimating it needs the sample rate: {}; give it with --rate HZ",
                    rate_problem.unwrap_or_default()
                ),
            ))
        }
        None => (None, None),
    };
    let sg = rate_hz
        .map(|hz| SavitzkyGolay::for_rate(hz, opts.window, opts.order))
        .transpose()?;
    let too_short = |e: Error| match e {
        Error::Config(reason) => err("q", reason),
        other => other,
    };
    let mut qd_hat = None;
    let mut consistency = None;
    if let (Some(sg), Some(hz)) = (&sg, rate_hz) {
        if raw.q.len() / n >= sg.window {
            let est = sg.derivative(&raw.q, n, 1.0 / hz, 1)?;
            if let Some(qd) = &raw.qd {
                let (all, per) = qd_consistency(qd, &est, n);
                if all < QD_CONSISTENCY_WARNING {
                    warnings.push(format!(
                        "qd agrees poorly with the smoothed dq/dt (R^2 {all:.3} < {QD_CONSISTENCY_WARNING}): \
                         check qd's units, sign and lag"
                    ));
                }
                consistency = Some((all, per));
            }
            qd_hat = Some(est);
        }
    }
    let (qd, qd_source) = match raw.qd {
        Some(qd) => (qd, Source::Logged),
        None => {
            let sg = sg.as_ref().expect("rate known when estimating");
            let est = match qd_hat {
                Some(v) => v,
                None => sg
                    .derivative(&raw.q, n, 1.0 / rate_hz.unwrap(), 1)
                    .map_err(too_short)?,
            };
            (est, Source::SavgolOfQ)
        }
    };
    let (qdd, qdd_source) = match raw.qdd {
        Some(qdd) => (qdd, Source::Logged),
        None => {
            let sg = sg.as_ref().expect("rate known when estimating");
            let dt = 1.0 / rate_hz.unwrap();
            if opts.qdd_from == QddFrom::Qd && qd_source == Source::Logged {
                (
                    sg.derivative(&qd, n, dt, 1).map_err(too_short)?,
                    Source::SavgolOfQd,
                )
            } else {
                if sg.order < 2 {
                    return Err(Error::Config(
                        "estimating qdd from q needs a Savitzky-Golay order of at least 2".into(),
                    ));
                }
                (
                    sg.derivative(&raw.q, n, dt, 2).map_err(too_short)?,
                    Source::SavgolOfQ,
                )
            }
        }
    };
    let used_sg = qd_source != Source::Logged || qdd_source != Source::Logged;
    let report = EstimateReport {
        label: raw.label.clone(),
        samples: len,
        n_dof: n,
        rate_hz,
        rate_source,
        rate_fit_r2,
        dt_jitter,
        qd_source,
        qdd_source,
        qd_consistency: consistency.as_ref().map(|c| c.0),
        qd_consistency_per_joint: consistency.map(|c| c.1),
        savgol_window: sg.as_ref().filter(|_| used_sg).map(|s| s.window),
        savgol_order: sg.as_ref().filter(|_| used_sg).map(|s| s.order),
        warnings,
    };
    let traj = Trajectory {
        label: raw.label,
        n_dof: n,
        t: raw.t,
        q: raw.q,
        qd,
        qdd,
        tau: raw.tau,
        truth: raw.truth,
    };
    traj.validate()?;
    Ok((traj, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64], tol: f64) {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= tol, "{i}: {x} vs {y}");
        }
    }

    #[test]
    fn weights_equal_the_closed_form_tables() {
        // The classic tables (Savitzky & Golay 1964): 5-point quadratic first derivative
        // (-2 -1 0 1 2)/10, second derivative (2 -1 -2 -1 2)/7, 7-point cubic first
        // derivative (22 -67 -58 0 58 67 -22)/252, 5-point quadratic smoothing
        // (-3 12 17 12 -3)/35.
        let q5 = SavitzkyGolay::new(5, 2).unwrap();
        close(&q5.weights(2, 1), &[-0.2, -0.1, 0.0, 0.1, 0.2], 1e-14);
        let d2: Vec<f64> = [2.0, -1.0, -2.0, -1.0, 2.0]
            .iter()
            .map(|v| v / 7.0)
            .collect();
        close(&q5.weights(2, 2), &d2, 1e-14);
        let s: Vec<f64> = [-3.0, 12.0, 17.0, 12.0, -3.0]
            .iter()
            .map(|v| v / 35.0)
            .collect();
        close(&q5.weights(2, 0), &s, 1e-14);
        let c7 = SavitzkyGolay::new(7, 3).unwrap();
        let d: Vec<f64> = [22.0, -67.0, -58.0, 0.0, 58.0, 67.0, -22.0]
            .iter()
            .map(|v| v / 252.0)
            .collect();
        close(&c7.weights(3, 1), &d, 1e-14);
    }

    #[test]
    fn derivatives_of_a_cubic_are_exact_to_the_edges() {
        // x(t) = 1 + 2t - 3t^2 + 0.5t^3 in column 0, -x in column 1, dt = 0.01.
        let dt = 0.01;
        let len = 40;
        let x: Vec<f64> = (0..len)
            .flat_map(|i| {
                let t = i as f64 * dt;
                let v = 1.0 + 2.0 * t - 3.0 * t * t + 0.5 * t * t * t;
                [v, -v]
            })
            .collect();
        let sg = SavitzkyGolay::new(9, 3).unwrap();
        let d1 = sg.derivative(&x, 2, dt, 1).unwrap();
        let d2 = sg.derivative(&x, 2, dt, 2).unwrap();
        for i in 0..len {
            let t = i as f64 * dt;
            let (v1, v2) = (2.0 - 6.0 * t + 1.5 * t * t, -6.0 + 3.0 * t);
            assert!((d1[2 * i] - v1).abs() < 1e-9 && (d1[2 * i + 1] + v1).abs() < 1e-9);
            assert!((d2[2 * i] - v2).abs() < 1e-7, "{i}: {} vs {v2}", d2[2 * i]);
        }
        assert!(sg.derivative(&x[..16], 2, dt, 1).is_err());
        assert!(SavitzkyGolay::new(8, 3).is_err() && SavitzkyGolay::new(3, 3).is_err());
        assert_eq!(SavitzkyGolay::for_rate(250.0, None, 3).unwrap().window, 25);
        assert_eq!(
            SavitzkyGolay::for_rate(1000.0, None, 3).unwrap().window,
            101
        );
        assert_eq!(SavitzkyGolay::for_rate(100.0, None, 3).unwrap().window, 11);
        assert_eq!(SavitzkyGolay::for_rate(20.0, None, 3).unwrap().window, 5);
    }

    /// The derivative as it was computed before the edge fits: every row, edges included,
    /// as the window's weights at the row's position (one SVD each) times the samples.
    fn per_position_weights(
        sg: &SavitzkyGolay,
        x: &[f64],
        n: usize,
        dt: f64,
        d: usize,
    ) -> Vec<f64> {
        let (len, w) = (x.len() / n, sg.window);
        let half = w / 2;
        (0..len)
            .flat_map(|row| {
                let (start, at) = if row < half {
                    (0, row)
                } else if row >= len - half {
                    (len - w, row - (len - w))
                } else {
                    (row - half, half)
                };
                let weights = sg.weights(at, d);
                (0..n)
                    .map(|j| {
                        let v: f64 = weights
                            .iter()
                            .enumerate()
                            .map(|(k, wk)| wk * x[(start + k) * n + j])
                            .sum();
                        v * dt.powi(-(d as i32))
                    })
                    .collect::<Vec<f64>>()
            })
            .collect()
    }

    /// The edge fits against the old per-position weights, to 1e-12 of each column's
    /// derivative scale, at the rates and windows of real logs (100 Hz to 1 kHz), the
    /// default order and the derivatives import takes (qd, qdd). The interior is the same
    /// arithmetic, bit for bit. (With order 5, or at 200 kHz, the two differ by up to 3e-12:
    /// there the old weights are the less accurate, as the next test and an exact rational
    /// check of the 200 kHz log show, 3.4e-12 against 3.6e-13 from the exact fit.)
    #[test]
    fn the_edge_fits_give_the_per_position_weights_numbers() {
        for (w, order, extra, rate) in [
            (5, 2, 0, 100.0),
            (9, 3, 17, 250.0),
            (25, 3, 40, 250.0),
            (101, 3, 60, 1000.0),
        ] {
            let sg = SavitzkyGolay::new(w, order).unwrap();
            let (len, dt) = (w + extra, 1.0 / rate);
            // A smooth motion of a few Hz plus a deterministic rough part, in two columns.
            let x: Vec<f64> = (0..len)
                .flat_map(|i| {
                    let t = i as f64 * dt;
                    let rough = ((i * 7919) % 1013) as f64 * 1e-6;
                    [
                        (3.0 * t).sin() + 0.4 * t + rough,
                        0.7 * (5.0 * t).cos() - rough,
                    ]
                })
                .collect();
            for d in 0..=2 {
                let new = sg.derivative(&x, 2, dt, d).unwrap();
                let old = per_position_weights(&sg, &x, 2, dt, d);
                for j in 0..2 {
                    let column =
                        |v: &[f64]| -> Vec<f64> { v.iter().skip(j).step_by(2).copied().collect() };
                    let (a, b) = (column(&new), column(&old));
                    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    for (i, (p, q)) in a.iter().zip(&b).enumerate() {
                        let interior = i >= w / 2 && i < len - w / 2;
                        let tol = if interior { 0.0 } else { 1e-12 * scale };
                        assert!(
                            (p - q).abs() <= tol,
                            "window {w} order {order} d{d} col {j} row {i}: {p} vs {q} (scale {scale})"
                        );
                    }
                }
            }
        }
    }

    /// Against an independent reference: a polynomial the fit reproduces, on an offset of 1
    /// as a joint angle has (so every sum cancels as a real log's does), sampled exactly (an
    /// integer polynomial times 2^-47), whose derivatives are exact too. From 100 Hz to
    /// 200 kHz (its default window of 0.1 s, 20,001 samples, over the 25,001
    /// rows), every edge row's derivative is within 1e-12 of the derivative's scale. (The
    /// interior rows are the old arithmetic, bit for bit, and the previous test's; on this
    /// signal their plain window sums carry the offset and lose up to 5e-11 at 100 Hz.)
    #[test]
    fn the_edges_give_the_exact_derivatives_of_an_exactly_sampled_polynomial() {
        let ulp = 2f64.powi(-47);
        for (w, order, len, rate) in [
            (11, 2, 300, 100.0),
            (25, 3, 750, 250.0),
            (101, 3, 3000, 1000.0),
            (101, 5, 200, 1000.0),
            (2001, 3, 2600, 200e3),
            (20_001, 3, 25_001, 200e3),
        ] {
            let sg = SavitzkyGolay::new(w, order).unwrap();
            // p(i) = 5 i + c2 i^2 + c3 i^3 + c5 i^5 (degree at most `order`), each term below 2^45
            // at the last row, so 1 + p 2^-47 is exact in f64 and so are p's derivatives.
            let n = len as f64;
            let c2 = (2f64.powi(45) / (n * n)).floor();
            let c3 = if order >= 3 {
                (2f64.powi(45) / (n * n * n)).floor()
            } else {
                0.0
            };
            let c5 = if order >= 5 {
                (2f64.powi(45) / n.powi(5)).floor()
            } else {
                0.0
            };
            assert!(c2 >= 1.0 && (order < 3 || c3 >= 1.0) && (order < 5 || c5 >= 1.0));
            let p = |i: f64, d: usize| match d {
                0 => 5.0 * i + c2 * i * i + c3 * i.powi(3) + c5 * i.powi(5),
                1 => 5.0 + 2.0 * c2 * i + 3.0 * c3 * i * i + 5.0 * c5 * i.powi(4),
                _ => 2.0 * c2 + 6.0 * c3 * i + 20.0 * c5 * i.powi(3),
            };
            let x: Vec<f64> = (0..len).map(|i| 1.0 + p(i as f64, 0) * ulp).collect();
            for d in 0..=2 {
                let got = sg.derivative(&x, 1, 1.0 / rate, d).unwrap();
                let want: Vec<f64> = (0..len)
                    .map(|i| {
                        let per_sample = p(i as f64, d) * ulp + if d == 0 { 1.0 } else { 0.0 };
                        per_sample * rate.powi(d as i32)
                    })
                    .collect();
                let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let edges = (0..w / 2).chain(len - w / 2..len);
                for i in edges {
                    let (a, b) = (got[i], want[i]);
                    assert!(
                        (a - b).abs() <= 1e-12 * scale,
                        "window {w} order {order} d{d} row {i}: {a} vs {b} (scale {scale:e})"
                    );
                }
            }
        }
    }

    #[test]
    fn rate_from_stamps_and_from_velocities() {
        let t: Vec<f64> = (0..100).map(|i| i as f64 / 250.0).collect();
        let (hz, jitter) = rate_from_time(&t).unwrap();
        assert!((hz - 250.0).abs() < 1e-9 && jitter < 1e-9);
        let mut gap = t.clone();
        gap.remove(50);
        let e = rate_from_time(&gap).unwrap_err();
        assert!(e.contains("sample 49 to 50"), "{e}");
        // q = sin(w t), qd = w cos(w t) at 500 Hz: the rate is found from them alone.
        let (w, dt) = (3.0, 1.0 / 500.0);
        let q: Vec<f64> = (0..400).map(|i| (w * i as f64 * dt).sin()).collect();
        let qd: Vec<f64> = (0..400).map(|i| w * (w * i as f64 * dt).cos()).collect();
        let (hz, r2) = infer_rate(&q, &qd, 1).unwrap();
        assert!((hz - 500.0).abs() < 0.01, "{hz}");
        assert!(r2 > 0.999_999);
        let flipped: Vec<f64> = qd.iter().map(|v| -v).collect();
        assert!(infer_rate(&q, &flipped, 1).unwrap_err().contains("sign"));
    }

    /// Defect 21 of issue 32: with --rate given, time stamps that go back are warned about
    /// (naming the step); uniform stamps at that rate give no warning.
    #[test]
    fn a_given_rate_warns_of_stamps_that_go_back() {
        let len = 40;
        let raw = |t: Vec<f64>| RawTrajectory {
            label: "x".into(),
            n_dof: 1,
            t: Some(t),
            q: (0..len).map(|i| (i as f64 * 0.01).sin()).collect(),
            qd: None,
            qdd: None,
            tau: vec![0.0; len],
            truth: None,
        };
        let opts = EstimateOptions {
            rate: RateSpec::Hz(100.0),
            ..Default::default()
        };
        let uniform: Vec<f64> = (0..len).map(|i| i as f64 / 100.0).collect();
        let (_, report) = complete(raw(uniform.clone()), &opts).unwrap();
        assert!(report.warnings.is_empty(), "{:?}", report.warnings);
        let mut back = uniform;
        back.swap(20, 21);
        let (traj, report) = complete(raw(back.clone()), &opts).unwrap();
        assert!(
            report
                .warnings
                .iter()
                .any(|w| w.contains("not uniform") && w.contains("sample 19 to 20")),
            "{:?}",
            report.warnings
        );
        assert_eq!(traj.t, Some(back), "the t column is kept as logged");
    }
}
