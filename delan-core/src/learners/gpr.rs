//! Gaussian process regression, one independent GP per output joint, with an ARD
//! squared-exponential kernel on standardised inputs and outputs:
//!
//! ```text
//! k(x, x') = sf^2 exp(-1/2 sum_k (x_k - x'_k)^2 / l_k^2),   y = f(x) + N(0, sn^2)
//! ```
//!
//! Hyperparameters (l_1..l_d, sf, sn) maximise the log marginal likelihood
//! `log p(y) = -1/2 y^T K^-1 y - 1/2 log|K| - N/2 log 2 pi`, K = k(X, X) + (sn^2 + jitter) I,
//! with the analytic gradient ([`log_marginal_likelihood`]) and L-BFGS (argmin) in log space,
//! on a random subset of at most [`GprConfig::hyper_subset`] training samples (each
//! evaluation costs O(S^3) for a subset of S samples).
//!
//! Two fits share the hyperparameters and one predictor:
//! - **exact**: alpha = K^-1 y with the Cholesky factor of K over all N samples;
//!   O(N^3) fit, O(N d) mean and O(N^2) variance per prediction. Refused above
//!   [`GprConfig::max_exact`] samples.
//! - **sparse FITC** (Snelson & Ghahramani 2006) with M inducing points Z chosen by k-means
//!   or at random ([`SparseConfig`]): Q = K_nm K_mm^-1 K_mn, Lambda = diag(K_nn - Q_nn) + sn^2,
//!   mean = k_*m (K_mm + K_mn Lambda^-1 K_nm)^-1 K_mn Lambda^-1 y; O(N M^2) fit in chunks
//!   (memory O(M^2 + 1024 M)), O(M d) mean and O(M^2) variance per prediction.
//!
//! [`OnlineGpr`] keeps a sliding window of the last W samples and refits the exact GP on it.
use super::dense;
use super::{
    at_least, check_finite, check_len, check_rows, check_training, positive, within, Regressor,
    SampleWindow, Standardizer, MAX_INPUT_DIM,
};
use crate::error::{Error, Result};
use argmin::core::{CostFunction, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use nalgebra::{DMatrix, DVector};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Mutex;

const LEARNER: &str = "gpr";
/// Columns of K_mn processed at once by the FITC fit (bounds its memory).
const FITC_CHUNK: usize = 1024;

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

    fn check(&self, what: &str, d: usize) -> Result<()> {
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

/// How FITC picks its inducing points among the (standardised) training inputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InducingSelection {
    /// Lloyd's k-means centres (initialised at distinct random samples): O(N M d) per
    /// iteration.
    KMeans,
    /// A random subset of the training inputs.
    Random,
}

/// The sparse (FITC) variant's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SparseConfig {
    /// Number of inducing points M (>= 1; at most N).
    pub inducing: usize,
    /// How they are chosen.
    pub selection: InducingSelection,
    /// Lloyd iterations for [`InducingSelection::KMeans`].
    pub kmeans_iters: usize,
}

impl Default for SparseConfig {
    fn default() -> Self {
        Self {
            inducing: 500,
            selection: InducingSelection::KMeans,
            kmeans_iters: 10,
        }
    }
}

/// Settings of a GP fit; all values in standardised units (inputs and outputs divided by
/// their training standard deviation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GprConfig {
    /// Fit the hyperparameters by maximising the marginal likelihood (else keep the
    /// initial ones).
    pub optimize: bool,
    /// Training samples (a random subset) the marginal likelihood is maximised on (>= 2).
    pub hyper_subset: usize,
    /// L-BFGS iterations (>= 1).
    pub max_iters: u64,
    /// L-BFGS memory (>= 1).
    pub lbfgs_memory: usize,
    /// Initial length scale, all inputs (> 0).
    pub init_lengthscale: f64,
    /// Initial signal std (> 0).
    pub init_signal_std: f64,
    /// Initial noise std (> 0).
    pub init_noise_std: f64,
    /// Constant added to the kernel matrix's diagonal for numerical stability, [0, 1).
    pub jitter: f64,
    /// Largest N the exact fit accepts (>= 1); beyond it use `sparse`.
    pub max_exact: usize,
    /// Fit FITC with inducing points instead of the exact GP.
    pub sparse: Option<SparseConfig>,
    /// Seed of the hyperparameter subset and the inducing-point choice.
    pub seed: u64,
}

impl Default for GprConfig {
    fn default() -> Self {
        Self {
            optimize: true,
            hyper_subset: 800,
            max_iters: 60,
            lbfgs_memory: 10,
            init_lengthscale: 1.0,
            init_signal_std: 1.0,
            init_noise_std: 0.1,
            jitter: 1e-6,
            max_exact: 5000,
            sparse: None,
            seed: 0,
        }
    }
}

impl GprConfig {
    /// Refuses out-of-range fields, naming them.
    pub fn validate(&self) -> Result<()> {
        at_least("gpr.hyper_subset", self.hyper_subset, 2)?;
        at_least("gpr.max_iters", self.max_iters as usize, 1)?;
        at_least("gpr.lbfgs_memory", self.lbfgs_memory, 1)?;
        positive("gpr.init_lengthscale", self.init_lengthscale)?;
        positive("gpr.init_signal_std", self.init_signal_std)?;
        positive("gpr.init_noise_std", self.init_noise_std)?;
        within("gpr.jitter", self.jitter, 0.0, 0.999_999)?;
        at_least("gpr.max_exact", self.max_exact, 1)?;
        if let Some(s) = &self.sparse {
            at_least("gpr.sparse.inducing", s.inducing, 1)?;
            if s.selection == InducingSelection::KMeans {
                at_least("gpr.sparse.kmeans_iters", s.kmeans_iters, 1)?;
            }
        }
        Ok(())
    }

    fn init_hyper(&self, d: usize) -> Hyper {
        Hyper::isotropic(
            d,
            self.init_lengthscale,
            self.init_signal_std,
            self.init_noise_std,
        )
    }
}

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
        let hypers = fit_hyperparameters(&xs, d, y, n, &y_std, cfg, &mut rng)?;
        match &cfg.sparse {
            None => Self::assemble_exact(xs, d, y, n, x_std, y_std, hypers, cfg.jitter),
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
                Self::assemble_fitc(xs, z, d, y, n, x_std, y_std, hypers, cfg.jitter)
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
        Self::assemble_exact(xs, d, y, n, x_std, y_std, hypers, jitter)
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
            let l = dense::cholesky(k).ok_or_else(|| not_pd("K", j, &hyper))?;
            let alpha = cholesky_solve(&l, yj);
            joints.push(GpJoint {
                hyper,
                alpha: alpha.as_slice().to_vec(),
                chol: pack_lower(&l),
                chol_a: None,
                log_likelihood: ll,
            });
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

/// sum_k ((z_k - b_k) / l_k)^2 with `il` = 1 / l.
#[inline]
fn scaled_dist2(z: &[f64], b: &[f64], il: &[f64]) -> f64 {
    let mut r2 = 0.0;
    for ((z, b), il) in z.iter().zip(b).zip(il) {
        let t = (z - b) * il;
        r2 += t * t;
    }
    r2
}

fn not_pd(what: &str, j: usize, h: &Hyper) -> Error {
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
fn kernel_matrix(xs: &[f64], d: usize, h: &Hyper) -> DMatrix<f64> {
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
fn cholesky_solve(l: &DMatrix<f64>, mut b: DVector<f64>) -> DVector<f64> {
    l.solve_lower_triangular_mut(&mut b);
    l.tr_solve_lower_triangular_mut(&mut b);
    b
}

/// Lower triangle of a square matrix, packed by rows: row i holds l_i0 .. l_ii.
fn pack_lower(l: &DMatrix<f64>) -> Vec<f64> {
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
fn forward_solve_packed(l: &[f64], v: &mut [f64]) {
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

fn check_packed(name: &'static str, l: &[f64], m: usize) -> Result<()> {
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

/// Log marginal likelihood of a zero-mean GP on standardised rows `x` (N x d) and targets
/// `y` (N), and its gradient with respect to theta = [ln l_1..ln l_d, ln sf, ln sn]:
///
/// ```text
/// log p(y) = -1/2 y^T a - sum_i ln L_ii - N/2 ln 2 pi,   K = L L^T, a = K^-1 y
/// d log p / d theta = 1/2 tr((a a^T - K^-1) dK/dtheta)
/// dK_ij/d ln l_k = Kf_ij (x_ik - x_jk)^2 / l_k^2,  dK/d ln sf = 2 Kf,  dK/d ln sn = 2 sn^2 I
/// ```
///
/// with K = Kf + (sn^2 + jitter) I. O(N^3 + N^2 d).
pub fn log_marginal_likelihood(
    x: &[f64],
    d: usize,
    y: &[f64],
    hyper: &Hyper,
    jitter: f64,
) -> Result<(f64, Vec<f64>)> {
    let rows = check_training(x, d, y, 1)?;
    hyper.check("hyper", d)?;
    let kf = kernel_matrix(x, d, hyper);
    let mut k = kf.clone();
    let sn2 = hyper.noise_std.powi(2);
    for i in 0..rows {
        k[(i, i)] += sn2 + jitter;
    }
    let l = dense::cholesky(k).ok_or_else(|| not_pd("K", 0, hyper))?;
    let yv = DVector::from_column_slice(y);
    let a = cholesky_solve(&l, yv.clone());
    let logdet_half: f64 = (0..rows).map(|i| l[(i, i)].ln()).sum();
    let ll =
        -0.5 * yv.dot(&a) - logdet_half - 0.5 * rows as f64 * (2.0 * std::f64::consts::PI).ln();
    let kinv = dense::inverse_from_cholesky(&l);
    let il2: Vec<f64> = hyper.lengthscales.iter().map(|l| 1.0 / (l * l)).collect();
    let mut grad = vec![0.0; d + 2];
    let mut tr_w = 0.0;
    for j in 0..rows {
        let xj = &x[j * d..(j + 1) * d];
        let wjj = a[j] * a[j] - kinv[(j, j)];
        tr_w += wjj;
        grad[d] += wjj * kf[(j, j)];
        for i in j + 1..rows {
            // W is symmetric: each off-diagonal pair counts twice.
            let wk = 2.0 * (a[i] * a[j] - kinv[(i, j)]) * kf[(i, j)];
            grad[d] += wk;
            let xi = &x[i * d..(i + 1) * d];
            for ((g, (xi, xj)), il2) in grad[..d].iter_mut().zip(xi.iter().zip(xj)).zip(&il2) {
                *g += wk * (xi - xj) * (xi - xj) * il2;
            }
        }
    }
    for g in &mut grad[..d] {
        *g *= 0.5;
    }
    grad[d] *= 0.5 * 2.0;
    grad[d + 1] = 0.5 * tr_w * 2.0 * sn2;
    Ok((ll, grad))
}

/// Box of the optimiser in log space (standardised units): length scales and signal std in
/// [1e-3, 1e3], noise std in [1e-4, 10]. The optimiser moves phi with
/// theta = lo + (hi - lo) (1 + tanh phi) / 2, so no probe of the line search leaves it.
fn log_box(d: usize, k: usize) -> (f64, f64) {
    if k == d + 1 {
        (1e-4f64.ln(), 10f64.ln())
    } else {
        (1e-3f64.ln(), 1e3f64.ln())
    }
}

fn phi_to_theta(phi: &[f64]) -> Vec<f64> {
    let d = phi.len() - 2;
    phi.iter()
        .enumerate()
        .map(|(k, p)| {
            let (lo, hi) = log_box(d, k);
            lo + (hi - lo) * 0.5 * (1.0 + p.tanh())
        })
        .collect()
}

fn theta_to_phi(theta: &[f64]) -> Vec<f64> {
    let d = theta.len() - 2;
    theta
        .iter()
        .enumerate()
        .map(|(k, t)| {
            let (lo, hi) = log_box(d, k);
            let u = (2.0 * (t - lo) / (hi - lo) - 1.0).clamp(-1.0 + 1e-12, 1.0 - 1e-12);
            u.atanh()
        })
        .collect()
}

/// A point phi with its cost and gradient.
type Evaluation = (Vec<f64>, f64, Vec<f64>);

/// The negative log marginal likelihood per sample as a function of phi (see [`log_box`]),
/// as an argmin problem; it remembers its best point so that a failed line search still
/// yields the best hyperparameters seen.
struct Nlml<'a> {
    x: &'a [f64],
    d: usize,
    y: &'a [f64],
    jitter: f64,
    last: Mutex<Option<Evaluation>>,
    best: Mutex<Option<(f64, Vec<f64>)>>,
}

impl Nlml<'_> {
    fn eval(&self, phi: &[f64]) -> std::result::Result<(f64, Vec<f64>), argmin::core::Error> {
        if let Some((p, c, g)) = self.last.lock().expect("no poisoning").as_ref() {
            if p.as_slice() == phi {
                return Ok((*c, g.clone()));
            }
        }
        if phi.iter().any(|p| !p.is_finite()) {
            return Err(argmin::core::Error::msg("non-finite hyperparameters"));
        }
        let theta = phi_to_theta(phi);
        let (ll, g) = log_marginal_likelihood(
            self.x,
            self.d,
            self.y,
            &Hyper::from_log(&theta).map_err(|e| argmin::core::Error::msg(e.to_string()))?,
            self.jitter,
        )
        .map_err(|e| argmin::core::Error::msg(e.to_string()))?;
        let rows = (self.x.len() / self.d) as f64;
        let cost = -ll / rows;
        let grad: Vec<f64> = g
            .iter()
            .zip(phi)
            .enumerate()
            .map(|(k, (g, p))| {
                let (lo, hi) = log_box(self.d, k);
                let th = p.tanh();
                -g / rows * (hi - lo) * 0.5 * (1.0 - th * th)
            })
            .collect();
        if !cost.is_finite() || grad.iter().any(|g| !g.is_finite()) {
            return Err(argmin::core::Error::msg("non-finite likelihood"));
        }
        *self.last.lock().expect("no poisoning") = Some((phi.to_vec(), cost, grad.clone()));
        let mut best = self.best.lock().expect("no poisoning");
        if best.as_ref().is_none_or(|(c, _)| cost < *c) {
            *best = Some((cost, phi.to_vec()));
        }
        Ok((cost, grad))
    }
}

impl CostFunction for &Nlml<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> std::result::Result<f64, argmin::core::Error> {
        Ok(self.eval(p)?.0)
    }
}

impl Gradient for &Nlml<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, p: &Vec<f64>) -> std::result::Result<Vec<f64>, argmin::core::Error> {
        Ok(self.eval(p)?.1)
    }
}

/// Maximises the log marginal likelihood of standardised data from `init` with L-BFGS in
/// log space (inside [`log_box`]); returns the best hyperparameters and their log
/// likelihood.
pub fn optimize_hyperparameters(
    x: &[f64],
    d: usize,
    y: &[f64],
    init: &Hyper,
    cfg: &GprConfig,
) -> Result<(Hyper, f64)> {
    cfg.validate()?;
    let rows = check_training(x, d, y, 1)?;
    init.check("gpr.init", d)?;
    let problem = Nlml {
        x,
        d,
        y,
        jitter: cfg.jitter,
        last: Mutex::new(None),
        best: Mutex::new(None),
    };
    let phi0 = theta_to_phi(&init.to_log());
    let solver = LBFGS::new(MoreThuenteLineSearch::new(), cfg.lbfgs_memory)
        .with_tolerance_grad(1e-7)
        .and_then(|s| s.with_tolerance_cost(1e-12))
        .map_err(|e| Error::Fit {
            learner: LEARNER,
            reason: e.to_string(),
        })?;
    // A line search that fails (a probe where K is not positive definite) ends the run;
    // the best point evaluated so far is kept either way.
    let _ = Executor::new(&problem, solver)
        .configure(|state| state.param(phi0.clone()).max_iters(cfg.max_iters))
        .run();
    let best = problem.best.lock().expect("no poisoning").clone();
    let Some((cost, phi)) = best else {
        return Err(Error::Fit {
            learner: LEARNER,
            reason: "the marginal likelihood could not be evaluated at the initial \
                     hyperparameters (kernel matrix not positive definite)"
                .into(),
        });
    };
    Ok((Hyper::from_log(&phi_to_theta(&phi))?, -cost * rows as f64))
}

fn fit_hyperparameters(
    xs: &[f64],
    d: usize,
    y: &[f64],
    n: usize,
    y_std: &Standardizer,
    cfg: &GprConfig,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<(Hyper, Option<f64>)>> {
    let init = cfg.init_hyper(d);
    if !cfg.optimize {
        return Ok(vec![(init, None); n]);
    }
    let rows = xs.len() / d;
    let idx: Vec<usize> = if rows <= cfg.hyper_subset {
        (0..rows).collect()
    } else {
        let mut v = sample(rng, rows, cfg.hyper_subset).into_vec();
        v.sort_unstable();
        v
    };
    let xsub: Vec<f64> = idx
        .iter()
        .flat_map(|&i| xs[i * d..(i + 1) * d].iter().copied())
        .collect();
    (0..n)
        .map(|j| {
            let col = y_std.column(y, j);
            let ysub: Vec<f64> = idx.iter().map(|&i| col[i]).collect();
            let (h, ll) =
                optimize_hyperparameters(&xsub, d, &ysub, &init, cfg).map_err(|e| match e {
                    Error::Fit { reason, .. } => Error::Fit {
                        learner: LEARNER,
                        reason: format!("joint {j}: {reason}"),
                    },
                    other => other,
                })?;
            Ok((h, Some(ll)))
        })
        .collect()
}

/// Lloyd's k-means with `m` centres initialised at distinct random rows; an empty
/// cluster keeps its centre. O(N m d) per iteration.
fn kmeans(xs: &[f64], d: usize, m: usize, iters: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let rows = xs.len() / d;
    let mut c: Vec<f64> = sample(rng, rows, m)
        .into_iter()
        .flat_map(|i| xs[i * d..(i + 1) * d].iter().copied())
        .collect();
    let mut assign = vec![0usize; rows];
    for _ in 0..iters {
        let mut changed = false;
        for (i, x) in xs.chunks_exact(d).enumerate() {
            let mut best = (f64::INFINITY, 0);
            for (a, ca) in c.chunks_exact(d).enumerate() {
                let r2: f64 = x.iter().zip(ca).map(|(x, c)| (x - c) * (x - c)).sum();
                if r2 < best.0 {
                    best = (r2, a);
                }
            }
            changed |= assign[i] != best.1;
            assign[i] = best.1;
        }
        let mut sum = vec![0.0; m * d];
        let mut count = vec![0usize; m];
        for (x, &a) in xs.chunks_exact(d).zip(&assign) {
            count[a] += 1;
            for (s, x) in sum[a * d..(a + 1) * d].iter_mut().zip(x) {
                *s += x;
            }
        }
        for a in 0..m {
            if count[a] > 0 {
                for k in 0..d {
                    c[a * d + k] = sum[a * d + k] / count[a] as f64;
                }
            }
        }
        if !changed {
            break;
        }
    }
    c
}

/// A GP learning online on a sliding window of the last W samples: `push` is O(d + n),
/// `refit` fits the exact GP on the window in O(W^3 n) (the first refit also fits the
/// standardisation and, if configured, the hyperparameters; later refits keep them, so the
/// model changes only through its data), prediction costs O(W d n) for the mean.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct OnlineGpr {
    cfg: GprConfig,
    window: SampleWindow,
    model: Option<Gpr>,
}

impl OnlineGpr {
    /// An empty learner for d inputs and n outputs with a window of `window` samples
    /// (>= 2); `cfg.sparse` must be unset.
    pub fn new(d: usize, n: usize, window: usize, cfg: GprConfig) -> Result<Self> {
        cfg.validate()?;
        if cfg.sparse.is_some() {
            return Err(Error::Config(
                "gpr.sparse: the online GP refits the exact GP on its window".into(),
            ));
        }
        Ok(Self {
            window: SampleWindow::new(d, n, window, "gpr.window")?,
            cfg: GprConfig {
                max_exact: cfg.max_exact.max(window),
                ..cfg
            },
            model: None,
        })
    }

    /// Adds one sample, dropping the oldest once the window is full. O(d + n).
    pub fn push(&mut self, x: &[f64], y: &[f64]) -> Result<()> {
        self.window.push(x, y)
    }

    /// The samples the next refit uses.
    pub fn window(&self) -> &SampleWindow {
        &self.window
    }

    /// Refits the GP on the window (see the type's documentation for the cost).
    pub fn refit(&mut self) -> Result<&Gpr> {
        let (d, n) = self.window.dims();
        if self.window.len() < 2 {
            return Err(Error::Fit {
                learner: LEARNER,
                reason: format!(
                    "online GP needs 2 samples to fit, has {}",
                    self.window.len()
                ),
            });
        }
        let (x, y) = self.window.data();
        let model = match &self.model {
            None => Gpr::fit(x, d, y, n, &self.cfg)?,
            Some(m) => Gpr::fit_exact_with(
                x,
                d,
                y,
                n,
                m.x_std.clone(),
                m.y_std.clone(),
                m.joints.iter().map(|j| j.hyper.clone()).collect(),
                self.cfg.jitter,
            )?,
        };
        Ok(self.model.insert(model))
    }

    /// The last fitted model, if any.
    pub fn model(&self) -> Option<&Gpr> {
        self.model.as_ref()
    }
}
