//! The numeric interface the learners share ([`Regressor`]: rows of x in, rows of y out),
//! their standardisation, the rows of an inverse-dynamics data set, and the checks of
//! their inputs and settings.
use crate::dataset::Samples;
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// Largest input width the learners accept: one-sample prediction keeps the standardised
/// input in a stack buffer of this size instead of allocating.
pub const MAX_INPUT_DIM: usize = 256;

/// A fitted learner of y = f(x): one row in, one row out.
pub trait Regressor {
    /// Short name of the learner ("gpr", "svr", "lwpr").
    fn name(&self) -> &'static str;

    /// Input width d.
    fn input_dim(&self) -> usize;

    /// Output width n (one model per output).
    fn output_dim(&self) -> usize;

    /// f(x) for one row `x` (d) into `out` (n), without checks and without allocation.
    /// Callers guarantee the lengths (the real-time path checks them once).
    fn predict_unchecked(&self, x: &[f64], out: &mut [f64]);

    /// f(x) for one row `x` (d) into `out` (n), without allocation; refuses wrong lengths
    /// and non-finite inputs.
    fn predict(&self, x: &[f64], out: &mut [f64]) -> Result<()> {
        check_len("x", x.len(), self.input_dim())?;
        check_len("out", out.len(), self.output_dim())?;
        check_finite("x", x)?;
        self.predict_unchecked(x, out);
        Ok(())
    }

    /// f(x) for every row of `x` (N x d), as an N x n row-major vector.
    fn predict_batch(&self, x: &[f64]) -> Result<Vec<f64>> {
        let (d, n) = (self.input_dim(), self.output_dim());
        let rows = check_rows("x", x, d)?;
        let mut out = vec![0.0; rows * n];
        for (xi, oi) in x.chunks_exact(d).zip(out.chunks_exact_mut(n)) {
            self.predict_unchecked(xi, oi);
        }
        Ok(out)
    }
}

/// Per-column affine map z = (x - mean) / scale fitted to data (scale = population standard
/// deviation, 1 for a constant column so it maps to 0 rather than to infinity).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Standardizer {
    /// Column means.
    pub mean: Vec<f64>,
    /// Column scales (> 0).
    pub scale: Vec<f64>,
}

impl Standardizer {
    /// Means and standard deviations of the columns of a row-major (rows, cols) array.
    pub fn fit(data: &[f64], cols: usize) -> Self {
        let rows = (data.len() / cols.max(1)).max(1) as f64;
        let mut mean = vec![0.0; cols];
        for row in data.chunks_exact(cols) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += v;
            }
        }
        mean.iter_mut().for_each(|m| *m /= rows);
        let mut var = vec![0.0; cols];
        for row in data.chunks_exact(cols) {
            for ((s, v), m) in var.iter_mut().zip(row).zip(&mean) {
                *s += (v - m) * (v - m);
            }
        }
        let scale = var
            .iter()
            .map(|s| {
                let sd = (s / rows).sqrt();
                if sd > 1e-12 * (1.0 + sd) && sd.is_finite() {
                    sd
                } else {
                    1.0
                }
            })
            .collect();
        Self { mean, scale }
    }

    /// The identity map for `cols` columns.
    pub fn identity(cols: usize) -> Self {
        Self {
            mean: vec![0.0; cols],
            scale: vec![1.0; cols],
        }
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.mean.len()
    }

    /// z = (x - mean) / scale for one row.
    #[inline]
    pub fn apply(&self, x: &[f64], z: &mut [f64]) {
        for (((z, x), m), s) in z.iter_mut().zip(x).zip(&self.mean).zip(&self.scale) {
            *z = (x - m) / s;
        }
    }

    /// z = (x - mean) / scale for every row of a row-major array.
    pub fn apply_all(&self, x: &[f64]) -> Vec<f64> {
        let c = self.cols();
        let mut z = vec![0.0; x.len()];
        for (xi, zi) in x.chunks_exact(c).zip(z.chunks_exact_mut(c)) {
            self.apply(xi, zi);
        }
        z
    }

    /// Column `j` of a row-major array, standardised: (x_ij - mean_j) / scale_j.
    pub fn column(&self, x: &[f64], j: usize) -> Vec<f64> {
        let c = self.cols();
        x.chunks_exact(c)
            .map(|r| (r[j] - self.mean[j]) / self.scale[j])
            .collect()
    }

    pub(super) fn check(&self, what: &str, cols: usize) -> Result<()> {
        if self.mean.len() != cols || self.scale.len() != cols {
            return Err(Error::Config(format!(
                "{what}: standardiser has {} means and {} scales for {cols} columns",
                self.mean.len(),
                self.scale.len()
            )));
        }
        if let Some(i) = self.scale.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(Error::Config(format!(
                "{what}: scale[{i}] = {} must be finite and > 0",
                self.scale[i]
            )));
        }
        if let Some(i) = self.mean.iter().position(|m| !m.is_finite()) {
            return Err(Error::Config(format!(
                "{what}: mean[{i}] = {} must be finite",
                self.mean[i]
            )));
        }
        Ok(())
    }
}

/// Rows `[q, qd, qdd]` (N x 3 n_dof) and targets tau (N x n_dof) of a set of samples: the
/// inputs and outputs of the baselines' inverse-dynamics models.
pub fn inverse_dynamics_rows(s: &Samples) -> (Vec<f64>, Vec<f64>) {
    let n = s.n_dof;
    let mut x = Vec::with_capacity(s.len() * 3 * n);
    for i in 0..s.len() {
        x.extend_from_slice(&s.q[i * n..(i + 1) * n]);
        x.extend_from_slice(&s.qd[i * n..(i + 1) * n]);
        x.extend_from_slice(&s.qdd[i * n..(i + 1) * n]);
    }
    (x, s.tau.clone())
}

/// Mean squared error over all entries: 1/len sum_i (a_i - b_i)^2.
pub fn mse(a: &[f64], b: &[f64]) -> f64 {
    let len = a.len().min(b.len()).max(1) as f64;
    a.iter().zip(b).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() / len
}

/// Torque MSE as [`crate::train::metrics::Metrics::torque_mse`] defines it: the squared error
/// summed over the n joints, averaged over samples: 1/N sum_s sum_j (a_sj - b_sj)^2.
pub fn torque_mse(a: &[f64], b: &[f64], n: usize) -> f64 {
    mse(a, b) * n as f64
}

pub(crate) fn check_len(name: &'static str, got: usize, expected: usize) -> Result<()> {
    if got != expected {
        return Err(Error::Length {
            name,
            expected,
            got,
        });
    }
    Ok(())
}

pub(crate) fn check_finite(name: &'static str, v: &[f64]) -> Result<()> {
    match v.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(Error::NonFinite { name, index }),
        None => Ok(()),
    }
}

/// Number of rows of a row-major array with `cols` columns; refuses ragged or empty input.
pub(crate) fn check_rows(name: &'static str, v: &[f64], cols: usize) -> Result<usize> {
    if cols == 0 {
        return Err(Error::Shape {
            what: name.into(),
            reason: "zero columns".into(),
        });
    }
    let rows = v.len() / cols;
    if rows * cols != v.len() {
        return Err(Error::Length {
            name,
            expected: (rows + 1) * cols,
            got: v.len(),
        });
    }
    Ok(rows)
}

/// Checks a training set: x (N x d), y (N x n), N >= 1, all finite; returns N.
pub(crate) fn check_training(x: &[f64], d: usize, y: &[f64], n: usize) -> Result<usize> {
    if d == 0 || d > MAX_INPUT_DIM {
        return Err(Error::Config(format!(
            "input width d = {d} must be in 1..={MAX_INPUT_DIM}"
        )));
    }
    if n == 0 {
        return Err(Error::Config("output width n must be >= 1".into()));
    }
    let rows = check_rows("x", x, d)?;
    if rows == 0 {
        return Err(Error::Shape {
            what: "x".into(),
            reason: "no training samples".into(),
        });
    }
    check_len("y", y.len(), rows * n)?;
    check_finite("x", x)?;
    check_finite("y", y)?;
    Ok(rows)
}

/// Refuses a field that is not finite and > 0, naming it.
pub(crate) fn positive(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        crate::error::invalid(field, v, "must be finite and > 0")
    }
}

/// Refuses a field outside the closed interval [lo, hi], naming it.
pub(crate) fn within(field: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        crate::error::invalid(field, v, format!("must be in [{lo}, {hi}]"))
    }
}

/// Refuses a count below `min`, naming it.
/// The most rows a setting may give a kernel matrix: an exact GP's training set
/// (`gpr.max_exact`), its hyperparameter subset, FITC's inducing points, the online windows
/// of the GP and the SVR, the SVR's training set (`svr.max_train`). A kernel matrix over N
/// rows holds 8 N^2 bytes and its factor as much: 6.4 GB at this bound, and one
/// factorisation takes minutes on a core; beyond it the sparse GP is the way. Checked before
/// anything is allocated (issue 32: a window of 2^64 - 1 overflowed a capacity).
pub const MAX_KERNEL_ROWS: usize = 20_000;

/// The most L-BFGS history pairs (`gpr.lbfgs_memory`): each is two vectors of the
/// hyperparameters, and past a few tens nothing improves; the solver allocates the history
/// up front, so 2^64 - 1 overflowed a capacity.
pub const MAX_LBFGS_MEMORY: usize = 1_000;

/// Why [`MAX_KERNEL_ROWS`] is the bound, for messages.
pub(crate) const KERNEL_ROWS_WHY: &str =
    "a kernel matrix over N rows and its factor take 16 N^2 bytes, 6.4 GB at the bound";

pub(crate) fn at_least(field: &str, v: usize, min: usize) -> Result<()> {
    if v >= min {
        Ok(())
    } else {
        crate::error::invalid(field, v, format!("must be >= {min}"))
    }
}

/// The last `capacity` samples (x: d, y: n) of a stream, in a ring: the bounded active set
/// of the online GP and SVR. `push` is O(d + n) and allocates only while filling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleWindow {
    d: usize,
    n: usize,
    capacity: usize,
    x: Vec<f64>,
    y: Vec<f64>,
    /// Slot the next sample overwrites once full (the oldest sample).
    head: usize,
}

impl SampleWindow {
    /// An empty window of `capacity` (>= 2) samples of d inputs and n outputs.
    pub fn new(d: usize, n: usize, capacity: usize, field: &str) -> Result<Self> {
        at_least(field, capacity, 2)?;
        if d == 0 || d > MAX_INPUT_DIM || n == 0 {
            return Err(Error::Config(format!(
                "input width d = {d} must be in 1..={MAX_INPUT_DIM} and output width n = {n} >= 1"
            )));
        }
        Ok(Self {
            d,
            n,
            capacity,
            x: Vec::with_capacity(capacity * d),
            y: Vec::with_capacity(capacity * n),
            head: 0,
        })
    }

    /// Adds one sample, dropping the oldest once full.
    pub fn push(&mut self, x: &[f64], y: &[f64]) -> Result<()> {
        check_len("x", x.len(), self.d)?;
        check_len("y", y.len(), self.n)?;
        check_finite("x", x)?;
        check_finite("y", y)?;
        let (d, n) = (self.d, self.n);
        if self.len() < self.capacity {
            self.x.extend_from_slice(x);
            self.y.extend_from_slice(y);
        } else {
            let h = self.head;
            self.x[h * d..(h + 1) * d].copy_from_slice(x);
            self.y[h * n..(h + 1) * n].copy_from_slice(y);
            self.head = (h + 1) % self.capacity;
        }
        Ok(())
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.x.len() / self.d
    }

    /// True before the first sample.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Capacity W.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Inputs (len x d) and targets (len x n), in slot order (not chronological once the
    /// ring has wrapped; the batch learners do not depend on the order).
    pub fn data(&self) -> (&[f64], &[f64]) {
        (&self.x, &self.y)
    }

    /// Input width d and output width n.
    pub fn dims(&self) -> (usize, usize) {
        (self.d, self.n)
    }
}
