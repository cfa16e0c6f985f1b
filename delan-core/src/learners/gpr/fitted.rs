//! The fitted GP: the exact and FITC fits, one-sample mean and variance without
//! allocation, and its checked deserialisation.
use super::config::{GprConfig, InducingSelection};
use super::hyper::{fit_hyperparameters, kmeans};
use super::kernel::{
    check_packed, cholesky_solve, forward_solve_packed, kernel_matrix, not_pd, pack_lower,
    scaled_dist2, Hyper, LEARNER,
};
use crate::error::{Error, Result};
use crate::learners::control::FitControl;
use crate::learners::dense;
use crate::learners::regressor::{
    check_finite, check_len, check_rows, check_training, within, Regressor, Standardizer,
    MAX_INPUT_DIM,
};
use nalgebra::{DMatrix, DVector};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Columns of K_mn processed at once by the FITC fit (bounds its memory).
pub(super) const FITC_CHUNK: usize = 1024;

/// Which fit produced a [`Gpr`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GprKind {
    /// Exact GP over all training samples.
    Exact,
    /// FITC with inducing points.
    Fitc,
}

/// One joint's fitted GP (standardised units).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GpJoint {
    /// Kernel hyperparameters.
    pub hyper: Hyper,
    /// Weights of the predictive mean: m(z) = sum_i alpha_i k(z, b_i) over the basis b.
    pub alpha: Vec<f64>,
    /// Lower Cholesky factor, packed by rows (M (M+1) / 2): of K + (sn^2 + jitter) I over
    /// the training inputs (exact), of K_mm + jitter I over the inducing points (FITC).
    pub chol: Vec<f64>,
    /// FITC only: lower Cholesky factor, packed, of A = I + V Lambda^-1 V^T with
    /// V = L_mm^-1 K_mn.
    pub chol_a: Option<Vec<f64>>,
    /// Log marginal likelihood on the hyperparameter subset, where optimised.
    pub log_likelihood: Option<f64>,
}

/// A fitted GP per output joint: everything prediction (mean and variance) needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "GprUnchecked")]
pub struct Gpr {
    /// Input width d.
    pub d: usize,
    /// Output width n.
    pub n: usize,
    /// Exact or FITC.
    pub kind: GprKind,
    /// Input standardisation z = (x - mean) / scale.
    pub x_std: Standardizer,
    /// Output standardisation, per joint.
    pub y_std: Standardizer,
    /// Basis points (M x d, standardised): the training inputs (exact) or the inducing
    /// points (FITC): the active set.
    pub basis: Vec<f64>,
    /// Per joint: hyperparameters, weights and factors.
    pub joints: Vec<GpJoint>,
}

#[derive(Deserialize)]
struct GprUnchecked {
    d: usize,
    n: usize,
    kind: GprKind,
    x_std: Standardizer,
    y_std: Standardizer,
    basis: Vec<f64>,
    joints: Vec<GpJoint>,
}

impl TryFrom<GprUnchecked> for Gpr {
    type Error = Error;
    fn try_from(u: GprUnchecked) -> Result<Self> {
        let g = Gpr {
            d: u.d,
            n: u.n,
            kind: u.kind,
            x_std: u.x_std,
            y_std: u.y_std,
            basis: u.basis,
            joints: u.joints,
        };
        g.check()?;
        Ok(g)
    }
}

/// Scratch space of [`Gpr::predict_with_variance`] (one vector of the basis size), made
/// once so that prediction with variance does not allocate.
#[derive(Clone, Debug)]
pub struct GprWorkspace {
    k: Vec<f64>,
}

impl Gpr {
    /// Fits one GP per column of `y` (N x n) on the rows of `x` (N x d): standardises
    /// both, fits the hyperparameters (if `cfg.optimize`), then the exact GP or FITC.
    pub fn fit(x: &[f64], d: usize, y: &[f64], n: usize, cfg: &GprConfig) -> Result<Self> {
        Self::fit_with(x, d, y, n, cfg, &FitControl::new())
    }

    /// [`Gpr::fit`] under `control`. Its steps: one per joint's hyperparameter search (if
    /// `cfg.optimize`), then one per joint's factorisation; it checks before each likelihood
    /// evaluation and each block of a factor, so a cancel ends it within one block (about
    /// 0.2 s for 5,000 rows on one core) with `Err(Error::Cancelled)`.
    pub fn fit_with(
        x: &[f64],
        d: usize,
        y: &[f64],
        n: usize,
        cfg: &GprConfig,
        control: &FitControl,
    ) -> Result<Self> {
        cfg.validate()?;
        let rows = check_training(x, d, y, n)?;
        if cfg.sparse.is_none() && rows > cfg.max_exact {
            return Err(Error::Config(format!(
                "gpr: {rows} samples exceed gpr.max_exact = {} for the exact GP; \
                 use the sparse variant (gpr.sparse) or a larger max_exact",
                cfg.max_exact
            )));
        }
        let x_std = Standardizer::fit(x, d);
        let y_std = Standardizer::fit(y, n);
        let xs = x_std.apply_all(x);
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        control.add_total(if cfg.optimize { 2 * n } else { n });
        let hypers = fit_hyperparameters(&xs, d, y, n, &y_std, cfg, &mut rng, control)?;
        match &cfg.sparse {
            None => Self::assemble_exact(xs, d, y, n, x_std, y_std, hypers, cfg.jitter, control),
            Some(sp) => {
                let m = sp.inducing.min(rows);
                let z = match sp.selection {
                    InducingSelection::Random => {
                        let idx = sample(&mut rng, rows, m).into_vec();
                        idx.iter()
                            .flat_map(|&i| xs[i * d..(i + 1) * d].iter().copied())
                            .collect()
                    }
                    InducingSelection::KMeans => kmeans(&xs, d, m, sp.kmeans_iters, &mut rng),
                };
                Self::assemble_fitc(xs, z, d, y, n, x_std, y_std, hypers, cfg.jitter, control)
            }
        }
    }

    /// The exact GP on given standardisations and hyperparameters (no optimisation):
    /// O(N^3) per joint.
    #[allow(clippy::too_many_arguments)]
    pub fn fit_exact_with(
        x: &[f64],
        d: usize,
        y: &[f64],
        n: usize,
        x_std: Standardizer,
        y_std: Standardizer,
        hypers: Vec<Hyper>,
        jitter: f64,
    ) -> Result<Self> {
        check_training(x, d, y, n)?;
        x_std.check("gpr.x_std", d)?;
        y_std.check("gpr.y_std", n)?;
        check_len("gpr.hypers", hypers.len(), n)?;
        for (j, h) in hypers.iter().enumerate() {
            h.check(&format!("gpr.hypers[{j}]"), d)?;
        }
        within("gpr.jitter", jitter, 0.0, 0.999_999)?;
        let xs = x_std.apply_all(x);
        let hypers = hypers.into_iter().map(|h| (h, None)).collect();
        let control = FitControl::new();
        Self::assemble_exact(xs, d, y, n, x_std, y_std, hypers, jitter, &control)
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble_exact(
        xs: Vec<f64>,
        d: usize,
        y: &[f64],
        n: usize,
        x_std: Standardizer,
        y_std: Standardizer,
        hypers: Vec<(Hyper, Option<f64>)>,
        jitter: f64,
        control: &FitControl,
    ) -> Result<Self> {
        let rows = xs.len() / d;
        let mut joints = Vec::with_capacity(n);
        for (j, (hyper, ll)) in hypers.into_iter().enumerate() {
            let yj = DVector::from_vec(y_std.column(y, j));
            let mut k = kernel_matrix(&xs, d, &hyper);
            let diag = hyper.noise_std.powi(2) + jitter;
            for i in 0..rows {
                k[(i, i)] += diag;
            }
            let l = dense::cholesky_with(k, control)?.ok_or_else(|| not_pd("K", j, &hyper))?;
            let alpha = cholesky_solve(&l, yj);
            joints.push(GpJoint {
                hyper,
                alpha: alpha.as_slice().to_vec(),
                chol: pack_lower(&l),
                chol_a: None,
                log_likelihood: ll,
            });
            control.step()?;
        }
        let g = Gpr {
            d,
            n,
            kind: GprKind::Exact,
            x_std,
            y_std,
            basis: xs,
            joints,
        };
        g.check()?;
        Ok(g)
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble_fitc(
        xs: Vec<f64>,
        z: Vec<f64>,
        d: usize,
        y: &[f64],
        n: usize,
        x_std: Standardizer,
        y_std: Standardizer,
        hypers: Vec<(Hyper, Option<f64>)>,
        jitter: f64,
        control: &FitControl,
    ) -> Result<Self> {
        let rows = xs.len() / d;
        let m = z.len() / d;
        let mut joints = Vec::with_capacity(n);
        for (j, (hyper, ll)) in hypers.into_iter().enumerate() {
            let yj = y_std.column(y, j);
            let sf2 = hyper.signal_std.powi(2);
            let sn2 = hyper.noise_std.powi(2);
            let mut kmm = kernel_matrix(&z, d, &hyper);
            for a in 0..m {
                kmm[(a, a)] += jitter;
            }
            let lm = dense::cholesky(kmm).ok_or_else(|| not_pd("K_mm", j, &hyper))?;
            let mut amat = DMatrix::<f64>::identity(m, m);
            let mut b = DVector::<f64>::zeros(m);
            for start in (0..rows).step_by(FITC_CHUNK) {
                control.check()?;
                let end = (start + FITC_CHUNK).min(rows);
                let c = end - start;
                let mut v = DMatrix::<f64>::from_fn(m, c, |a, i| {
                    hyper.kernel(
                        &z[a * d..(a + 1) * d],
                        &xs[(start + i) * d..(start + i + 1) * d],
                    )
                });
                if !lm.solve_lower_triangular_mut(&mut v) {
                    return Err(not_pd("K_mm", j, &hyper));
                }
                for i in 0..c {
                    let mut col = v.column_mut(i);
                    let q = col.norm_squared();
                    // diag(K_nn - Q_nn) >= 0 in exact arithmetic; rounding may dip below.
                    let lam = (sf2 + jitter - q).max(0.0) + sn2;
                    b.axpy(yj[start + i] / lam, &col, 1.0);
                    col /= lam.sqrt();
                }
                amat.gemm(1.0, &v, &v.transpose(), 1.0);
            }
            let la = dense::cholesky(amat).ok_or_else(|| Error::Fit {
                learner: LEARNER,
                reason: format!(
                    "joint {j}: FITC matrix I + V Lambda^-1 V^T is not positive definite"
                ),
            })?;
            // alpha = L_m^-T A^-1 b.
            let mut alpha = cholesky_solve(&la, b);
            lm.tr_solve_lower_triangular_mut(&mut alpha);
            joints.push(GpJoint {
                hyper,
                alpha: alpha.as_slice().to_vec(),
                chol: pack_lower(&lm),
                chol_a: Some(pack_lower(&la)),
                log_likelihood: ll,
            });
            control.step()?;
        }
        let g = Gpr {
            d,
            n,
            kind: GprKind::Fitc,
            x_std,
            y_std,
            basis: z,
            joints,
        };
        g.check()?;
        Ok(g)
    }

    /// Number of basis points M (training samples for the exact GP, inducing points for
    /// FITC): the mean costs O(M d n), the variance O(M^2 n) per sample.
    pub fn basis_len(&self) -> usize {
        self.basis.len() / self.d.max(1)
    }

    /// Scratch space for [`Gpr::predict_with_variance`].
    pub fn workspace(&self) -> GprWorkspace {
        GprWorkspace {
            k: vec![0.0; self.basis_len()],
        }
    }

    /// Predictive mean (`mean`, n) and the variance of the latent f (`var`, n; add
    /// [`Gpr::noise_variance`] for that of a measured torque), in output units, without
    /// allocation. Exact: var = k** - k*^T K^-1 k*; FITC: var = k** - Q** + k*m Sigma k_m*.
    pub fn predict_with_variance(
        &self,
        x: &[f64],
        mean: &mut [f64],
        var: &mut [f64],
        ws: &mut GprWorkspace,
    ) -> Result<()> {
        check_len("x", x.len(), self.d)?;
        check_len("mean", mean.len(), self.n)?;
        check_len("var", var.len(), self.n)?;
        check_len("workspace", ws.k.len(), self.basis_len())?;
        check_finite("x", x)?;
        let d = self.d;
        let mut zbuf = [0.0; MAX_INPUT_DIM];
        let z = &mut zbuf[..d];
        self.x_std.apply(x, z);
        let mut ilbuf = [0.0; MAX_INPUT_DIM];
        for (j, gp) in self.joints.iter().enumerate() {
            let il = &mut ilbuf[..d];
            for (il, l) in il.iter_mut().zip(&gp.hyper.lengthscales) {
                *il = 1.0 / l;
            }
            let sf2 = gp.hyper.signal_std.powi(2);
            let mut m = 0.0;
            for ((b, a), k) in self
                .basis
                .chunks_exact(d)
                .zip(&gp.alpha)
                .zip(ws.k.iter_mut())
            {
                *k = sf2 * (-0.5 * scaled_dist2(z, b, il)).exp();
                m += a * *k;
            }
            forward_solve_packed(&gp.chol, &mut ws.k);
            let mut v = sf2 - ws.k.iter().map(|w| w * w).sum::<f64>();
            if let Some(la) = &gp.chol_a {
                forward_solve_packed(la, &mut ws.k);
                v += ws.k.iter().map(|w| w * w).sum::<f64>();
            }
            let s = self.y_std.scale[j];
            mean[j] = self.y_std.mean[j] + s * m;
            var[j] = v.max(0.0) * s * s;
        }
        Ok(())
    }

    /// Noise variance sn^2 of joint `j` in output units (None past the last joint).
    pub fn noise_variance(&self, j: usize) -> Option<f64> {
        let gp = self.joints.get(j)?;
        Some((gp.hyper.noise_std * self.y_std.scale[j]).powi(2))
    }

    /// Refuses an inconsistent model (wrong lengths, non-positive factors), e.g. from a
    /// corrupted file.
    pub fn check(&self) -> Result<()> {
        let (d, n) = (self.d, self.n);
        if d == 0 || d > MAX_INPUT_DIM || n == 0 {
            return Err(Error::Config(format!(
                "gpr: d = {d} must be in 1..={MAX_INPUT_DIM} and n = {n} >= 1"
            )));
        }
        self.x_std.check("gpr.x_std", d)?;
        self.y_std.check("gpr.y_std", n)?;
        let m = check_rows("gpr.basis", &self.basis, d)?;
        if m == 0 {
            return Err(Error::Config("gpr.basis: empty".into()));
        }
        check_finite("gpr.basis", &self.basis)?;
        check_len("gpr.joints", self.joints.len(), n)?;
        for (j, gp) in self.joints.iter().enumerate() {
            gp.hyper.check(&format!("gpr.joints[{j}].hyper"), d)?;
            check_len("gpr.joints[].alpha", gp.alpha.len(), m)?;
            check_finite("gpr.joints[].alpha", &gp.alpha)?;
            check_packed("gpr.joints[].chol", &gp.chol, m)?;
            match (&gp.chol_a, self.kind) {
                (None, GprKind::Exact) => {}
                (Some(a), GprKind::Fitc) => check_packed("gpr.joints[].chol_a", a, m)?,
                _ => {
                    return Err(Error::Config(format!(
                        "gpr.joints[{j}].chol_a must be present exactly for FITC"
                    )))
                }
            }
        }
        Ok(())
    }
}

impl Regressor for Gpr {
    fn name(&self) -> &'static str {
        LEARNER
    }
    fn input_dim(&self) -> usize {
        self.d
    }
    fn output_dim(&self) -> usize {
        self.n
    }
    /// Predictive mean: O(M d n), no allocation.
    fn predict_unchecked(&self, x: &[f64], out: &mut [f64]) {
        let d = self.d;
        let mut zbuf = [0.0; MAX_INPUT_DIM];
        let z = &mut zbuf[..d];
        self.x_std.apply(x, z);
        let mut ilbuf = [0.0; MAX_INPUT_DIM];
        for (j, gp) in self.joints.iter().enumerate() {
            let il = &mut ilbuf[..d];
            for (il, l) in il.iter_mut().zip(&gp.hyper.lengthscales) {
                *il = 1.0 / l;
            }
            let mut m = 0.0;
            for (b, a) in self.basis.chunks_exact(d).zip(&gp.alpha) {
                m += a * (-0.5 * scaled_dist2(z, b, il)).exp();
            }
            m *= gp.hyper.signal_std.powi(2);
            out[j] = self.y_std.mean[j] + self.y_std.scale[j] * m;
        }
    }
}
