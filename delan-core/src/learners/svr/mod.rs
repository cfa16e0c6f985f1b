//! Epsilon-SVR with an RBF kernel, one machine per output joint, on standardised inputs
//! and outputs:
//!
//! ```text
//! f(z) = sum_i c_i exp(-gamma ||z - s_i||^2) - rho
//! min_w 1/2 ||w||^2 + C sum_i max(0, |y_i - f(z_i)| - epsilon)
//! ```
//!
//! The dual is solved by linfa-svm's SMO (a dense N x N kernel matrix: O(N^2) memory, so
//! training sets above [`SvrConfig::max_train`] are subsampled at random). The support
//! vectors s_i and coefficients c_i are copied out of the solution, so prediction is this
//! module's loop: O(S d) per sample for S support vectors, no allocation.
//!
//! Hyperparameters (C, epsilon, gamma) come from a grid search on a validation split the
//! caller gives ([`Svr::fit_search`]; never the test set). [`OnlineSvr`] refits on a
//! sliding window.
mod entry;
use super::regressor::{
    check_finite, check_len, check_rows, check_training, positive, Regressor, SampleWindow,
    Standardizer, KERNEL_ROWS_WHY, MAX_INPUT_DIM, MAX_KERNEL_ROWS,
};
use crate::bounds::check_count;
use crate::error::{Error, Result};
use crate::learners::control::FitControl;
pub use entry::{SvrSettings, SVR};
#[cfg(feature = "svr")]
use linfa::traits::Fit;
#[cfg(feature = "svr")]
use linfa_svm::Svm;
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

const LEARNER: &str = "svr";

/// One machine's hyperparameters, in standardised units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SvrParams {
    /// Box constraint C (> 0): the weight of errors beyond the tube.
    pub c: f64,
    /// Half-width epsilon (>= 0) of the insensitive tube, in output standard deviations.
    pub epsilon: f64,
    /// RBF width gamma (> 0): k(z, z') = exp(-gamma ||z - z'||^2).
    pub gamma: f64,
}

impl SvrParams {
    /// Refuses out-of-range fields, naming them under `what`.
    pub fn validate(&self, what: &str) -> Result<()> {
        positive(&format!("{what}.c"), self.c)?;
        if !(self.epsilon.is_finite() && self.epsilon >= 0.0) {
            return Err(Error::Config(format!(
                "{what}.epsilon must be finite and >= 0, got {}",
                self.epsilon
            )));
        }
        positive(&format!("{what}.gamma"), self.gamma)
    }
}

/// Settings of the SVR fit and its validation search.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SvrConfig {
    /// Values of C searched (each > 0).
    pub c_grid: Vec<f64>,
    /// Values of epsilon searched (each >= 0; output standard deviations).
    pub epsilon_grid: Vec<f64>,
    /// Values of gamma searched (each > 0; standardised inputs).
    pub gamma_grid: Vec<f64>,
    /// Largest training set given to SMO (>= 2); larger ones are subsampled at random.
    pub max_train: usize,
    /// SMO stopping tolerance on the KKT violation (> 0).
    pub tolerance: f64,
    /// After the search, refit the chosen machine on training and validation samples
    /// together (else keep the one fitted on the training samples).
    pub refit_on_validation: bool,
    /// Seed of the subsampling.
    pub seed: u64,
}

impl Default for SvrConfig {
    fn default() -> Self {
        Self {
            c_grid: vec![1.0, 10.0, 100.0],
            epsilon_grid: vec![0.01, 0.05],
            gamma_grid: vec![0.05, 0.2, 0.8],
            max_train: 3000,
            tolerance: 1e-3,
            refit_on_validation: true,
            seed: 0,
        }
    }
}

impl SvrConfig {
    /// Refuses out-of-range fields, naming them.
    pub fn validate(&self) -> Result<()> {
        for (name, grid) in [
            ("svr.c_grid", &self.c_grid),
            ("svr.epsilon_grid", &self.epsilon_grid),
            ("svr.gamma_grid", &self.gamma_grid),
        ] {
            if grid.is_empty() {
                return Err(Error::Config(format!("{name} is empty")));
            }
            for (i, v) in grid.iter().enumerate() {
                let ok = if name == "svr.epsilon_grid" {
                    v.is_finite() && *v >= 0.0
                } else {
                    v.is_finite() && *v > 0.0
                };
                if !ok {
                    return Err(Error::Config(format!(
                        "{name}[{i}] = {v} out of range (C, gamma > 0; epsilon >= 0)"
                    )));
                }
            }
        }
        check_count(
            "svr.max_train",
            self.max_train,
            2,
            MAX_KERNEL_ROWS,
            KERNEL_ROWS_WHY,
        )?;
        positive("svr.tolerance", self.tolerance)
    }

    fn grid(&self) -> Vec<SvrParams> {
        let mut out = Vec::new();
        for &gamma in &self.gamma_grid {
            for &c in &self.c_grid {
                for &epsilon in &self.epsilon_grid {
                    out.push(SvrParams { c, epsilon, gamma });
                }
            }
        }
        out
    }
}

/// One joint's machine: f(z) = sum_i coef_i exp(-||z - s_i||^2 / width) - rho, width =
/// 1 / gamma (the form linfa evaluates, so both give the same numbers).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SvrJoint {
    /// Hyperparameters it was fitted with.
    pub params: SvrParams,
    /// Support vectors s_i (S x d, standardised inputs).
    pub support: Vec<f64>,
    /// Dual coefficients c_i = alpha_i - alpha_i* (S).
    pub coef: Vec<f64>,
    /// Offset rho.
    pub rho: f64,
    /// Validation MSE (standardised units) of the chosen hyperparameters, where searched.
    pub validation_mse: Option<f64>,
}

impl SvrJoint {
    #[inline]
    fn eval(&self, z: &[f64]) -> f64 {
        let width = 1.0 / self.params.gamma;
        let d = z.len();
        let mut f = 0.0;
        for (s, c) in self.support.chunks_exact(d).zip(&self.coef) {
            let r2: f64 = s.iter().zip(z).map(|(s, z)| (s - z) * (s - z)).sum();
            f += (-r2 / width).exp() * c;
        }
        f - self.rho
    }
}

/// Fitted epsilon-SVRs, one per output joint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "SvrUnchecked")]
pub struct Svr {
    /// Input width d.
    pub d: usize,
    /// Output width n.
    pub n: usize,
    /// Input standardisation.
    pub x_std: Standardizer,
    /// Output standardisation.
    pub y_std: Standardizer,
    /// Per joint: support vectors and coefficients.
    pub joints: Vec<SvrJoint>,
}

#[derive(Deserialize)]
struct SvrUnchecked {
    d: usize,
    n: usize,
    x_std: Standardizer,
    y_std: Standardizer,
    joints: Vec<SvrJoint>,
}

impl TryFrom<SvrUnchecked> for Svr {
    type Error = Error;
    fn try_from(u: SvrUnchecked) -> Result<Self> {
        let s = Svr {
            d: u.d,
            n: u.n,
            x_std: u.x_std,
            y_std: u.y_std,
            joints: u.joints,
        };
        s.check()?;
        Ok(s)
    }
}

/// Without the `svr` feature there is no solver: a fit is an error that names the feature
/// (a fitted model still predicts; the shipped catalog does not list the kind).
#[cfg(not(feature = "svr"))]
fn fit_joint(_: &[f64], _: usize, _: &[f64], _: SvrParams, _: f64) -> Result<SvrJoint> {
    Err(Error::Fit {
        learner: LEARNER,
        reason: "this build has no SVR solver: enable the `svr` feature of delan-core".into(),
    })
}

/// [`fit_joint`] on a thread of its own, watched from this one every 20 ms: linfa's SMO
/// cannot be interrupted (one run takes up to about 10 s at `max_train` = 3,000), so on a
/// cancel this returns `Err(Error::Cancelled)` at once and leaves the run to finish on its
/// thread, which drops its result. The copy of the rows it takes is O(N d).
fn fit_joint_watched(
    xs: &[f64],
    d: usize,
    ys: &[f64],
    p: SvrParams,
    tol: f64,
    control: &FitControl,
) -> Result<SvrJoint> {
    let (xs, ys) = (xs.to_vec(), ys.to_vec());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("delan-svr-smo".into())
        .spawn(move || {
            let _ = tx.send(fit_joint(&xs, d, &ys, p, tol));
        })
        .map_err(|e| Error::Fit {
            learner: LEARNER,
            reason: format!("cannot start the SMO's thread: {e}"),
        })?;
    loop {
        match rx.recv_timeout(std::time::Duration::from_millis(20)) {
            Ok(fitted) => return fitted,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => control.check()?,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                return Err(Error::Fit {
                    learner: LEARNER,
                    reason: format!("the SMO for {p:?} ended without a result (it panicked)"),
                })
            }
        }
    }
}

/// Solves one joint's dual with linfa-svm on standardised rows and copies the support
/// vectors out (those with |alpha_i - alpha_i*| > 100 eps, linfa's own threshold).
#[cfg(feature = "svr")]
fn fit_joint(xs: &[f64], d: usize, ys: &[f64], p: SvrParams, tol: f64) -> Result<SvrJoint> {
    let rows = ys.len();
    let records =
        ndarray::Array2::from_shape_vec((rows, d), xs.to_vec()).map_err(|e| Error::Fit {
            learner: LEARNER,
            reason: e.to_string(),
        })?;
    let ds = linfa::Dataset::new(records, ndarray::Array1::from_vec(ys.to_vec()));
    let model: Svm<f64, f64> = Svm::<f64, f64>::params()
        .c_svr(p.c, Some(p.epsilon))
        .gaussian_kernel(1.0 / p.gamma)
        .eps(tol)
        .fit(&ds)
        .map_err(|e| Error::Fit {
            learner: LEARNER,
            reason: e.to_string(),
        })?;
    let mut support = Vec::new();
    let mut coef = Vec::new();
    for (i, a) in model.alpha.iter().enumerate() {
        if a.abs() > 100.0 * f64::EPSILON {
            support.extend_from_slice(&xs[i * d..(i + 1) * d]);
            coef.push(*a);
        }
    }
    if !model.rho.is_finite() || coef.iter().any(|c| !c.is_finite()) {
        return Err(Error::Fit {
            learner: LEARNER,
            reason: format!("SMO returned a non-finite solution for {p:?}"),
        });
    }
    Ok(SvrJoint {
        params: p,
        support,
        coef,
        rho: model.rho,
        validation_mse: None,
    })
}

fn subsample(
    x: &[f64],
    d: usize,
    y: &[f64],
    n: usize,
    max: usize,
    seed: u64,
) -> (Vec<f64>, Vec<f64>) {
    let rows = x.len() / d;
    if rows <= max {
        return (x.to_vec(), y.to_vec());
    }
    let mut idx = sample(&mut ChaCha8Rng::seed_from_u64(seed), rows, max).into_vec();
    idx.sort_unstable();
    let xs = idx
        .iter()
        .flat_map(|&i| x[i * d..(i + 1) * d].iter().copied())
        .collect();
    let ys = idx
        .iter()
        .flat_map(|&i| y[i * n..(i + 1) * n].iter().copied())
        .collect();
    (xs, ys)
}

impl Svr {
    /// Fits one machine per column of `y` (N x n) with fixed hyperparameters (one entry per
    /// joint, or a single entry for all).
    pub fn fit(
        x: &[f64],
        d: usize,
        y: &[f64],
        n: usize,
        params: &[SvrParams],
        cfg: &SvrConfig,
    ) -> Result<Self> {
        cfg.validate()?;
        check_training(x, d, y, n)?;
        let params = expand_params(params, n)?;
        let (x, y) = subsample(x, d, y, n, cfg.max_train, cfg.seed);
        let x_std = Standardizer::fit(&x, d);
        let y_std = Standardizer::fit(&y, n);
        let control = FitControl::new();
        Self::fit_standardised(&x, d, &y, n, x_std, y_std, &params, cfg.tolerance, &control)
    }

    #[allow(clippy::too_many_arguments)]
    fn fit_standardised(
        x: &[f64],
        d: usize,
        y: &[f64],
        n: usize,
        x_std: Standardizer,
        y_std: Standardizer,
        params: &[SvrParams],
        tol: f64,
        control: &FitControl,
    ) -> Result<Self> {
        let xs = x_std.apply_all(x);
        let joints = (0..n)
            .map(|j| fit_joint_watched(&xs, d, &y_std.column(y, j), params[j], tol, control))
            .collect::<Result<Vec<_>>>()?;
        let s = Svr {
            d,
            n,
            x_std,
            y_std,
            joints,
        };
        s.check()?;
        Ok(s)
    }

    /// Grid search per joint over `cfg`'s (C, epsilon, gamma): each candidate is fitted on
    /// (x, y) and scored by its MSE on the caller's validation split (x_val, y_val); the
    /// best is kept (refitted on both splits if `cfg.refit_on_validation`). Costs one SMO
    /// per grid point and joint.
    #[allow(clippy::too_many_arguments)]
    pub fn fit_search(
        x: &[f64],
        y: &[f64],
        x_val: &[f64],
        y_val: &[f64],
        d: usize,
        n: usize,
        cfg: &SvrConfig,
    ) -> Result<Self> {
        Self::fit_search_with(x, y, x_val, y_val, d, n, cfg, &FitControl::new())
    }

    /// [`Svr::fit_search`] under `control`: one step per (joint, grid point) and one for
    /// the refit; it checks between SMO runs (one SMO is not interrupted: at
    /// `max_train` samples it takes a fraction of a second to a few seconds).
    #[allow(clippy::too_many_arguments)]
    pub fn fit_search_with(
        x: &[f64],
        y: &[f64],
        x_val: &[f64],
        y_val: &[f64],
        d: usize,
        n: usize,
        cfg: &SvrConfig,
        control: &FitControl,
    ) -> Result<Self> {
        cfg.validate()?;
        check_training(x, d, y, n)?;
        let rows_val = check_training(x_val, d, y_val, n).map_err(|e| match e {
            Error::Length {
                name,
                expected,
                got,
            } => Error::Length {
                name: if name == "x" { "x_val" } else { "y_val" },
                expected,
                got,
            },
            Error::NonFinite { name, index } => Error::NonFinite {
                name: if name == "x" { "x_val" } else { "y_val" },
                index,
            },
            Error::Config(m) => Error::Config(format!("validation split: {m}")),
            Error::Shape { what, reason } => Error::Shape {
                what: format!("validation split: {what}"),
                reason,
            },
            other => other,
        })?;
        let (xt, yt) = subsample(x, d, y, n, cfg.max_train, cfg.seed);
        let x_std = Standardizer::fit(&xt, d);
        let y_std = Standardizer::fit(&yt, n);
        let xs = x_std.apply_all(&xt);
        let xv = x_std.apply_all(x_val);
        let mut joints = Vec::with_capacity(n);
        let grid = cfg.grid();
        control.add_total(n * grid.len() + if cfg.refit_on_validation { 1 } else { 0 });
        for j in 0..n {
            let ys = y_std.column(&yt, j);
            let yv = y_std.column(y_val, j);
            let mut best: Option<(f64, SvrJoint)> = None;
            for &p in &grid {
                control.check()?;
                let m = fit_joint_watched(&xs, d, &ys, p, cfg.tolerance, control)?;
                control.step()?;
                let err = xv
                    .chunks_exact(d)
                    .zip(&yv)
                    .map(|(z, y)| (m.eval(z) - y).powi(2))
                    .sum::<f64>()
                    / rows_val as f64;
                if best.as_ref().is_none_or(|(e, _)| err < *e) {
                    best = Some((err, m));
                }
            }
            let (err, mut m) = best.expect("grid is not empty");
            m.validation_mse = Some(err);
            joints.push(m);
        }
        if cfg.refit_on_validation {
            let mut xa = xt.clone();
            xa.extend_from_slice(x_val);
            let mut ya = yt.clone();
            ya.extend_from_slice(y_val);
            let (xa, ya) = subsample(&xa, d, &ya, n, cfg.max_train, cfg.seed);
            let params: Vec<SvrParams> = joints.iter().map(|j| j.params).collect();
            let mut s = Self::fit_standardised(
                &xa,
                d,
                &ya,
                n,
                x_std,
                y_std,
                &params,
                cfg.tolerance,
                control,
            )?;
            control.step()?;
            for (new, old) in s.joints.iter_mut().zip(&joints) {
                new.validation_mse = old.validation_mse;
            }
            return Ok(s);
        }
        let s = Svr {
            d,
            n,
            x_std,
            y_std,
            joints,
        };
        s.check()?;
        Ok(s)
    }

    /// Support vectors per joint.
    pub fn support_counts(&self) -> Vec<usize> {
        self.joints.iter().map(|j| j.coef.len()).collect()
    }

    /// Refuses an inconsistent model (wrong lengths, bad values), e.g. from a corrupted file.
    pub fn check(&self) -> Result<()> {
        let (d, n) = (self.d, self.n);
        if d == 0 || d > MAX_INPUT_DIM || n == 0 {
            return Err(Error::Config(format!(
                "svr: d = {d} must be in 1..={MAX_INPUT_DIM} and n = {n} >= 1"
            )));
        }
        self.x_std.check("svr.x_std", d)?;
        self.y_std.check("svr.y_std", n)?;
        check_len("svr.joints", self.joints.len(), n)?;
        for (j, m) in self.joints.iter().enumerate() {
            m.params.validate(&format!("svr.joints[{j}].params"))?;
            let s = check_rows("svr.joints[].support", &m.support, d)?;
            check_len("svr.joints[].coef", m.coef.len(), s)?;
            check_finite("svr.joints[].support", &m.support)?;
            check_finite("svr.joints[].coef", &m.coef)?;
            if !m.rho.is_finite() {
                return Err(Error::Config(format!("svr.joints[{j}].rho is not finite")));
            }
        }
        Ok(())
    }
}

fn expand_params(params: &[SvrParams], n: usize) -> Result<Vec<SvrParams>> {
    let v = match params.len() {
        1 => vec![params[0]; n],
        l if l == n => params.to_vec(),
        l => {
            return Err(Error::Config(format!(
                "svr: {l} hyperparameter sets for {n} joints (give 1 or {n})"
            )))
        }
    };
    for (j, p) in v.iter().enumerate() {
        p.validate(&format!("svr.params[{j}]"))?;
    }
    Ok(v)
}

impl Regressor for Svr {
    fn name(&self) -> &'static str {
        LEARNER
    }
    fn input_dim(&self) -> usize {
        self.d
    }
    fn output_dim(&self) -> usize {
        self.n
    }
    /// O(S d) per joint, no allocation.
    fn predict_unchecked(&self, x: &[f64], out: &mut [f64]) {
        let mut zbuf = [0.0; MAX_INPUT_DIM];
        let z = &mut zbuf[..self.d];
        self.x_std.apply(x, z);
        for (j, m) in self.joints.iter().enumerate() {
            out[j] = self.y_std.mean[j] + self.y_std.scale[j] * m.eval(z);
        }
    }
}

/// SVR learning online by refitting on a sliding window of the last W samples with fixed
/// hyperparameters: `push` O(d + n), `refit` one SMO per joint on W samples (O(W^2)
/// memory and kernel evaluations). The first refit also fixes the standardisation.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct OnlineSvr {
    params: Vec<SvrParams>,
    tolerance: f64,
    window: SampleWindow,
    model: Option<Svr>,
}

impl OnlineSvr {
    /// An empty learner of d inputs and n outputs with a window of `window` (>= 2)
    /// samples and hyperparameters per joint (or one set for all).
    pub fn new(
        d: usize,
        n: usize,
        window: usize,
        params: &[SvrParams],
        tolerance: f64,
    ) -> Result<Self> {
        positive("svr.tolerance", tolerance)?;
        Ok(Self {
            params: expand_params(params, n)?,
            tolerance,
            window: SampleWindow::new(d, n, window, "svr.window")?,
            model: None,
        })
    }

    /// Adds one sample, dropping the oldest once the window is full.
    pub fn push(&mut self, x: &[f64], y: &[f64]) -> Result<()> {
        self.window.push(x, y)
    }

    /// The samples the next refit uses.
    pub fn window(&self) -> &SampleWindow {
        &self.window
    }

    /// Refits every joint's machine on the window.
    pub fn refit(&mut self) -> Result<&Svr> {
        let (d, n) = self.window.dims();
        if self.window.len() < 2 {
            return Err(Error::Fit {
                learner: LEARNER,
                reason: format!("online SVR needs 2 samples, has {}", self.window.len()),
            });
        }
        let (x, y) = self.window.data();
        let (x_std, y_std) = match &self.model {
            None => (Standardizer::fit(x, d), Standardizer::fit(y, n)),
            Some(m) => (m.x_std.clone(), m.y_std.clone()),
        };
        let control = FitControl::new();
        let m = Svr::fit_standardised(
            x,
            d,
            y,
            n,
            x_std,
            y_std,
            &self.params,
            self.tolerance,
            &control,
        )?;
        Ok(self.model.insert(m))
    }

    /// The last fitted model, if any.
    pub fn model(&self) -> Option<&Svr> {
        self.model.as_ref()
    }
}

#[cfg(all(test, feature = "svr"))]
mod tests {
    use super::*;
    use linfa::traits::Predict;

    /// The copied-out support vectors predict exactly what linfa's own model predicts.
    #[test]
    fn copied_support_vectors_reproduce_linfa() {
        let d = 2;
        let rows = 60;
        let xs: Vec<f64> = (0..rows * d)
            .map(|i| ((i * 37) % 101) as f64 / 50.0 - 1.0)
            .collect();
        let ys: Vec<f64> = xs
            .chunks_exact(d)
            .map(|r| (2.0 * r[0]).sin() + r[1] * r[1])
            .collect();
        let p = SvrParams {
            c: 10.0,
            epsilon: 0.05,
            gamma: 0.7,
        };
        let ours = fit_joint(&xs, d, &ys, p, 1e-4).unwrap();
        let records = ndarray::Array2::from_shape_vec((rows, d), xs.clone()).unwrap();
        let ds = linfa::Dataset::new(records, ndarray::Array1::from_vec(ys.clone()));
        let theirs: Svm<f64, f64> = Svm::<f64, f64>::params()
            .c_svr(p.c, Some(p.epsilon))
            .gaussian_kernel(1.0 / p.gamma)
            .eps(1e-4)
            .fit(&ds)
            .unwrap();
        assert!(ours.coef.len() < rows, "some samples lie inside the tube");
        for z in xs.chunks_exact(d) {
            let a = ours.eval(z);
            let b = theirs.predict(ndarray::ArrayView1::from(z));
            assert_eq!(a, b);
        }
    }
}
