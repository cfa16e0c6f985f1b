//! The ARD squared-exponential kernel of one joint's GP and its hyperparameters, and the
//! (packed) Cholesky helpers the fits and the predictions share.

use crate::error::{Error, Result};
use crate::learners::regressor::{check_finite, check_len, positive};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

pub(super) const LEARNER: &str = "gpr";

/// Kernel hyperparameters of one joint's GP, in standardised units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Hyper {
    /// ARD length scales l_k (> 0), one per input.
    pub lengthscales: Vec<f64>,
    /// Signal standard deviation sf (> 0).
    pub signal_std: f64,
    /// Noise standard deviation sn (> 0).
    pub noise_std: f64,
}

impl Hyper {
    /// The same length scale `l` for all `d` inputs, signal std `sf`, noise std `sn`.
    pub fn isotropic(d: usize, l: f64, sf: f64, sn: f64) -> Self {
        Self {
            lengthscales: vec![l; d],
            signal_std: sf,
            noise_std: sn,
        }
    }

    /// theta = [ln l_1, .., ln l_d, ln sf, ln sn]: the coordinates the optimiser moves in.
    pub fn to_log(&self) -> Vec<f64> {
        let mut t: Vec<f64> = self.lengthscales.iter().map(|l| l.ln()).collect();
        t.push(self.signal_std.ln());
        t.push(self.noise_std.ln());
        t
    }

    /// The inverse of [`Hyper::to_log`]; `theta` must hold d + 2 >= 3 entries.
    pub fn from_log(theta: &[f64]) -> Result<Self> {
        if theta.len() < 3 {
            return Err(Error::Length {
                name: "theta",
                expected: 3,
                got: theta.len(),
            });
        }
        let d = theta.len() - 2;
        Ok(Self {
            lengthscales: theta[..d].iter().map(|t| t.exp()).collect(),
            signal_std: theta[d].exp(),
            noise_std: theta[d + 1].exp(),
        })
    }

    /// k(a, b) = sf^2 exp(-1/2 sum_k (a_k - b_k)^2 / l_k^2).
    pub fn kernel(&self, a: &[f64], b: &[f64]) -> f64 {
        let r2: f64 = a
            .iter()
            .zip(b)
            .zip(&self.lengthscales)
            .map(|((a, b), l)| ((a - b) / l).powi(2))
            .sum();
        self.signal_std.powi(2) * (-0.5 * r2).exp()
    }

    pub(super) fn check(&self, what: &str, d: usize) -> Result<()> {
        if self.lengthscales.len() != d {
            return Err(Error::Config(format!(
                "{what}: {} length scales for {d} inputs",
                self.lengthscales.len()
            )));
        }
        for (k, l) in self.lengthscales.iter().enumerate() {
            positive(&format!("{what}.lengthscales[{k}]"), *l)?;
        }
        positive(&format!("{what}.signal_std"), self.signal_std)?;
        positive(&format!("{what}.noise_std"), self.noise_std)
    }
}

/// sum_k ((z_k - b_k) / l_k)^2 with `il` = 1 / l.
#[inline]
pub(super) fn scaled_dist2(z: &[f64], b: &[f64], il: &[f64]) -> f64 {
    let mut r2 = 0.0;
    for ((z, b), il) in z.iter().zip(b).zip(il) {
        let t = (z - b) * il;
        r2 += t * t;
    }
    r2
}

pub(super) fn not_pd(what: &str, j: usize, h: &Hyper) -> Error {
    Error::Fit {
        learner: LEARNER,
        reason: format!(
            "joint {j}: {what} is not positive definite (signal std {}, noise std {}); \
             duplicate inputs with a tiny noise? raise gpr.jitter",
            h.signal_std, h.noise_std
        ),
    }
}

/// K_ij = k(x_i, x_j) over the rows of a standardised (rows, d) array.
pub(super) fn kernel_matrix(xs: &[f64], d: usize, h: &Hyper) -> DMatrix<f64> {
    let rows = xs.len() / d;
    let il: Vec<f64> = h.lengthscales.iter().map(|l| 1.0 / l).collect();
    let sf2 = h.signal_std.powi(2);
    let mut k = DMatrix::<f64>::zeros(rows, rows);
    for j in 0..rows {
        let xj = &xs[j * d..(j + 1) * d];
        k[(j, j)] = sf2;
        for i in j + 1..rows {
            let v = sf2 * (-0.5 * scaled_dist2(&xs[i * d..(i + 1) * d], xj, &il)).exp();
            k[(i, j)] = v;
            k[(j, i)] = v;
        }
    }
    k
}

/// x = (L L^T)^-1 b for a lower factor L with a positive diagonal.
pub(super) fn cholesky_solve(l: &DMatrix<f64>, mut b: DVector<f64>) -> DVector<f64> {
    l.solve_lower_triangular_mut(&mut b);
    l.tr_solve_lower_triangular_mut(&mut b);
    b
}

/// Lower triangle of a square matrix, packed by rows: row i holds l_i0 .. l_ii.
pub(super) fn pack_lower(l: &DMatrix<f64>) -> Vec<f64> {
    let m = l.nrows();
    let mut out = Vec::with_capacity(m * (m + 1) / 2);
    for i in 0..m {
        for j in 0..=i {
            out.push(l[(i, j)]);
        }
    }
    out
}

/// Solves L v = b in place for a packed lower factor L (row i: l_i0 .. l_ii).
pub(super) fn forward_solve_packed(l: &[f64], v: &mut [f64]) {
    let mut off = 0;
    for i in 0..v.len() {
        let row = &l[off..off + i + 1];
        let mut s = v[i];
        for (lij, vj) in row[..i].iter().zip(&v[..i]) {
            s -= lij * vj;
        }
        v[i] = s / row[i];
        off += i + 1;
    }
}

pub(super) fn check_packed(name: &'static str, l: &[f64], m: usize) -> Result<()> {
    check_len(name, l.len(), m * (m + 1) / 2)?;
    check_finite(name, l)?;
    let mut off = 0;
    for i in 0..m {
        off += i + 1;
        if l[off - 1] <= 0.0 {
            return Err(Error::Config(format!(
                "{name}: diagonal entry {i} is {} (must be > 0)",
                l[off - 1]
            )));
        }
    }
    Ok(())
}
