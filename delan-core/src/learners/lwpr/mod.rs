//! Locally weighted projection regression (Vijayakumar, D'Souza & Schaal 2005,
//! "Incremental online learning in high dimensions"), one model per output joint, on
//! standardised inputs and outputs.
//!
//! Each receptive field k has a centre c_k, a distance metric D_k = M_k^T M_k (M upper
//! triangular) and a local linear model fitted by incremental partial least squares:
//!
//! ```text
//! w_k(z) = exp(-1/2 (z - c_k)^T D_k (z - c_k))
//! y_k(z) = beta0_k + sum_r beta_kr s_kr,  s_kr = u_kr^T z_r / |u_kr|,  z_{r+1} = z_r - s_kr p_kr
//! y(z)   = sum_k w_k y_k(z) / sum_k w_k      (fields with w_k > 0.001)
//! ```
//!
//! A sample updates every field it activates (PLS statistics with forgetting factor lambda,
//! annealed from `init_lambda` to `final_lambda`), adds a projection when the last one cut
//! the residual by more than `add_threshold`, and adapts M by stochastic gradient descent
//! on the penalised leave-one-out cost J = E_cv / W + gamma / d sum_ij D_ij^2 (the paper's
//! incremental approximation, without its meta-learning of the rates). A new field is
//! placed at the sample when no field's activation exceeds `w_gen`. Nothing grows with the
//! number of samples seen: an update costs O(K d^2 + A (R^2 d + d^3)) for K fields of
//! which A are activated, R projections; prediction O(K d^2) with no allocation.
mod entry;
use super::regressor::{
    check_finite, check_len, check_training, positive, within, Regressor, Standardizer,
    MAX_INPUT_DIM,
};
use crate::bounds::check_count;
use crate::error::{Error, Result};
use crate::learners::control::FitControl;
pub use entry::{LwprSettings, LWPR};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The most receptive fields per output (`lwpr.max_fields`): fields are added as the data
/// asks, each holding d x d statistics (3.5 KB at d = 21, a 7-joint arm), so 100,000 fields
/// per joint are about 2.5 GB for seven joints.
pub const MAX_FIELDS: usize = 100_000;
pub(crate) const MAX_FIELDS_WHY: &str =
    "each field holds d x d statistics: 2.5 GB at the bound for a 7-joint arm";

const LEARNER: &str = "lwpr";
/// Activations below this neither predict nor learn.
pub const W_CUTOFF: f64 = 1e-3;
/// Sums of squares below this count as empty (a projection without data yet).
const TINY: f64 = 1e-12;

/// LWPR's settings; distances in standardised inputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LwprConfig {
    /// Initial distance metric D = init_d I of a new field (> 0): its width is
    /// 1 / sqrt(init_d) input standard deviations.
    pub init_d: f64,
    /// A sample activating no field above this (in (0, 1)) creates one.
    pub w_gen: f64,
    /// Initial forgetting factor of a field's statistics, (0, 1].
    pub init_lambda: f64,
    /// Final forgetting factor, (0, 1].
    pub final_lambda: f64,
    /// Annealing rate lambda <- tau lambda + (1 - tau) final_lambda, [0, 1].
    pub tau_lambda: f64,
    /// Add a projection when the last one's residual ratio falls below this, (0, 1).
    pub add_threshold: f64,
    /// Projections of a new field (>= 1, at most d).
    pub init_projections: usize,
    /// Most projections per field (0 = d).
    pub max_projections: usize,
    /// Adapt the distance metrics (else D stays at its initial value).
    pub update_d: bool,
    /// Learning rate of M (> 0).
    pub init_alpha: f64,
    /// Penalty gamma on large D, >= 0.
    pub penalty: f64,
    /// Adapt only the diagonal of M.
    pub diag_only: bool,
    /// Most fields per joint (>= 1); beyond it no field is added.
    pub max_fields: usize,
    /// Passes over the data in [`Lwpr::fit`] (>= 1), each in a fresh random order.
    pub passes: usize,
    /// Seed of the pass order.
    pub seed: u64,
}

impl Default for LwprConfig {
    fn default() -> Self {
        Self {
            init_d: 1.0,
            w_gen: 0.2,
            init_lambda: 0.999,
            final_lambda: 0.99999,
            tau_lambda: 0.9999,
            add_threshold: 0.5,
            init_projections: 2,
            max_projections: 0,
            update_d: true,
            init_alpha: 50.0,
            penalty: 1e-6,
            diag_only: false,
            max_fields: 2000,
            passes: 3,
            seed: 0,
        }
    }
}

impl LwprConfig {
    /// Refuses out-of-range fields, naming them.
    pub fn validate(&self) -> Result<()> {
        positive("lwpr.init_d", self.init_d)?;
        within(
            "lwpr.w_gen",
            self.w_gen,
            f64::MIN_POSITIVE,
            1.0 - f64::EPSILON,
        )?;
        within("lwpr.init_lambda", self.init_lambda, f64::MIN_POSITIVE, 1.0)?;
        within(
            "lwpr.final_lambda",
            self.final_lambda,
            f64::MIN_POSITIVE,
            1.0,
        )?;
        within("lwpr.tau_lambda", self.tau_lambda, 0.0, 1.0)?;
        within(
            "lwpr.add_threshold",
            self.add_threshold,
            f64::MIN_POSITIVE,
            1.0 - f64::EPSILON,
        )?;
        check_count(
            "lwpr.init_projections",
            self.init_projections,
            1,
            MAX_INPUT_DIM,
            "no more projections than input dimensions",
        )?;
        positive("lwpr.init_alpha", self.init_alpha)?;
        if !(self.penalty.is_finite() && self.penalty >= 0.0) {
            return Err(Error::Config(format!(
                "lwpr.penalty must be finite and >= 0, got {}",
                self.penalty
            )));
        }
        check_count(
            "lwpr.max_fields",
            self.max_fields,
            1,
            MAX_FIELDS,
            MAX_FIELDS_WHY,
        )?;
        check_count(
            "lwpr.passes",
            self.passes,
            1,
            crate::bounds::MAX_STEPS,
            "a budget of work",
        )
    }

    fn max_reg(&self, d: usize) -> usize {
        if self.max_projections == 0 {
            d
        } else {
            self.max_projections.min(d)
        }
    }
}

/// One receptive field: its kernel, its local PLS model and the statistics both learn from.
/// Matrices are row-major; `m`, `dist`, `alpha` are d x d; per-projection arrays hold
/// `n_reg` entries (rows of d for u, p, ss_zs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Field {
    /// Centre c.
    pub center: Vec<f64>,
    /// Upper-triangular M with D = M^T M.
    pub m: Vec<f64>,
    /// Distance metric D.
    pub dist: Vec<f64>,
    /// Learning rates of M's entries.
    pub alpha: Vec<f64>,
    /// Weighted mean of the inputs x0.
    pub x0: Vec<f64>,
    /// Weighted mean of the output beta0.
    pub beta0: f64,
    /// Discounted sum of activations W.
    pub sum_w: f64,
    /// Discounted number of samples.
    pub n_data: f64,
    /// Current forgetting factor.
    pub lambda: f64,
    /// Number of projections R.
    pub n_reg: usize,
    /// Projection directions u_r (unnormalised).
    pub u: Vec<f64>,
    /// Input loadings p_r.
    pub p: Vec<f64>,
    /// Regression coefficients beta_r.
    pub beta: Vec<f64>,
    /// Discounted sum w s_r^2.
    pub ss_s2: Vec<f64>,
    /// Discounted sum w s_r res_r.
    pub ss_ys: Vec<f64>,
    /// Discounted sum w s_r z_r.
    pub ss_zs: Vec<f64>,
    /// Discounted sum w res^2 before any projection (entry 0) and after projection r
    /// (entry r + 1); n_reg + 1 entries.
    pub ss_res2: Vec<f64>,
    /// Discounted number of samples each projection has seen.
    pub n_proj: Vec<f64>,
    /// The last update's projections s_r.
    pub s: Vec<f64>,
    /// Distance-metric statistic H_r.
    pub stat_h: Vec<f64>,
    /// Distance-metric statistic R_r.
    pub stat_r: Vec<f64>,
    /// Discounted sum w e_cv^2 of leave-one-out errors.
    pub sum_e_cv2: f64,
    /// Discounted sum w e^2 of fitted errors.
    pub sum_e2: f64,
    /// The local model as one linear map: y_k(z) = beta0 + slope^T (z - x0).
    pub slope: Vec<f64>,
}

impl Field {
    fn new(center: &[f64], template: Option<&Field>, cfg: &LwprConfig) -> Self {
        let d = center.len();
        let (m, dist, alpha) = match template {
            Some(t) => (t.m.clone(), t.dist.clone(), t.alpha.clone()),
            None => {
                let mut m = vec![0.0; d * d];
                let mut dist = vec![0.0; d * d];
                let mut alpha = vec![0.0; d * d];
                for k in 0..d {
                    m[k * d + k] = cfg.init_d.sqrt();
                    dist[k * d + k] = cfg.init_d;
                    for l in k..d {
                        alpha[k * d + l] = cfg.init_alpha;
                    }
                }
                (m, dist, alpha)
            }
        };
        let r = cfg.init_projections.min(cfg.max_reg(d)).max(1);
        Self {
            center: center.to_vec(),
            m,
            dist,
            alpha,
            x0: center.to_vec(),
            beta0: 0.0,
            sum_w: 0.0,
            n_data: 0.0,
            lambda: cfg.init_lambda,
            n_reg: r,
            u: vec![0.0; r * d],
            p: vec![0.0; r * d],
            beta: vec![0.0; r],
            ss_s2: vec![0.0; r],
            ss_ys: vec![0.0; r],
            ss_zs: vec![0.0; r * d],
            ss_res2: vec![0.0; r + 1],
            n_proj: vec![0.0; r],
            s: vec![0.0; r],
            stat_h: vec![0.0; r],
            stat_r: vec![0.0; r],
            sum_e_cv2: 0.0,
            sum_e2: 0.0,
            slope: vec![0.0; d],
        }
    }

    /// w = exp(-1/2 |M (z - c)|^2); `v` receives z - c and `mv` M (z - c).
    #[inline]
    fn activation(&self, z: &[f64], v: &mut [f64], mv: &mut [f64]) -> f64 {
        let d = z.len();
        for ((v, z), c) in v.iter_mut().zip(z).zip(&self.center) {
            *v = z - c;
        }
        let mut q = 0.0;
        for k in 0..d {
            let row = &self.m[k * d + k..(k + 1) * d];
            let t: f64 = row.iter().zip(&v[k..]).map(|(m, v)| m * v).sum();
            mv[k] = t;
            q += t * t;
        }
        (-0.5 * q).exp()
    }

    /// The local prediction y_k(z) = beta0 + slope^T (z - x0).
    #[inline]
    fn local(&self, z: &[f64]) -> f64 {
        self.beta0
            + self
                .slope
                .iter()
                .zip(z.iter().zip(&self.x0))
                .map(|(b, (z, x0))| b * (z - x0))
                .sum::<f64>()
    }

    fn add_projection(&mut self) {
        let d = self.center.len();
        self.n_reg += 1;
        self.u.extend(std::iter::repeat_n(0.0, d));
        self.p.extend(std::iter::repeat_n(0.0, d));
        self.ss_zs.extend(std::iter::repeat_n(0.0, d));
        for v in [
            &mut self.beta,
            &mut self.ss_s2,
            &mut self.ss_ys,
            &mut self.n_proj,
            &mut self.s,
            &mut self.stat_h,
            &mut self.stat_r,
        ] {
            v.push(0.0);
        }
        self.ss_res2.push(0.0);
    }

    /// slope = sum_r beta_r t_r with t_r = u_r/|u_r| - sum_{k<r} (u_r/|u_r| . p_k) t_k, the
    /// PLS chain written as one linear map; `t` is scratch of R x d.
    fn refresh_slope(&mut self, t: &mut Vec<f64>) {
        let d = self.center.len();
        let r = self.n_reg;
        t.clear();
        t.resize(r * d, 0.0);
        self.slope.iter_mut().for_each(|s| *s = 0.0);
        for i in 0..r {
            let u = &self.u[i * d..(i + 1) * d];
            let nu = u.iter().map(|v| v * v).sum::<f64>().sqrt();
            if nu <= 0.0 {
                continue;
            }
            let (done, rest) = t.split_at_mut(i * d);
            let ti = &mut rest[..d];
            for (t, u) in ti.iter_mut().zip(u) {
                *t = u / nu;
            }
            for k in 0..i {
                let pk = &self.p[k * d..(k + 1) * d];
                let c: f64 = u.iter().zip(pk).map(|(u, p)| u * p).sum::<f64>() / nu;
                for (t, tk) in ti.iter_mut().zip(&done[k * d..(k + 1) * d]) {
                    *t -= c * tk;
                }
            }
            for (s, t) in self.slope.iter_mut().zip(ti.iter()) {
                *s += self.beta[i] * t;
            }
        }
    }

    /// One sample (z, y) with activation w; `v`, `mv` hold z - c and M (z - c).
    #[allow(clippy::too_many_arguments)]
    fn update(
        &mut self,
        z: &[f64],
        y: f64,
        w: f64,
        v: &[f64],
        mv: &[f64],
        cfg: &LwprConfig,
        scratch: &mut Vec<f64>,
    ) {
        let d = z.len();
        // Predicted before the sample is learnt: a true leave-one-out error.
        let e_cv = y - self.local(z);
        let lam = self.lambda;
        let w_old = lam * self.sum_w;
        self.sum_w = w_old + w;
        for (x0, z) in self.x0.iter_mut().zip(z) {
            *x0 = (w_old * *x0 + w * z) / self.sum_w;
        }
        self.beta0 = (w_old * self.beta0 + w * y) / self.sum_w;
        let mut zbuf = [0.0; MAX_INPUT_DIM];
        let zr = &mut zbuf[..d];
        for ((zr, z), x0) in zr.iter_mut().zip(z).zip(&self.x0) {
            *zr = z - x0;
        }
        let mut res = y - self.beta0;
        self.ss_res2[0] = lam * self.ss_res2[0] + w * res * res;
        for r in 0..self.n_reg {
            let u = &mut self.u[r * d..(r + 1) * d];
            for (u, z) in u.iter_mut().zip(zr.iter()) {
                *u = lam * *u + w * res * z;
            }
            let nu = u.iter().map(|v| v * v).sum::<f64>().sqrt();
            let s = if nu > 0.0 {
                u.iter().zip(zr.iter()).map(|(u, z)| u * z).sum::<f64>() / nu
            } else {
                0.0
            };
            self.ss_s2[r] = lam * self.ss_s2[r] + w * s * s;
            self.ss_ys[r] = lam * self.ss_ys[r] + w * s * res;
            let szs = &mut self.ss_zs[r * d..(r + 1) * d];
            for (a, z) in szs.iter_mut().zip(zr.iter()) {
                *a = lam * *a + w * s * z;
            }
            let p = &mut self.p[r * d..(r + 1) * d];
            if self.ss_s2[r] > TINY {
                self.beta[r] = self.ss_ys[r] / self.ss_s2[r];
                for (p, a) in p.iter_mut().zip(szs.iter()) {
                    *p = a / self.ss_s2[r];
                }
            } else {
                self.beta[r] = 0.0;
                p.iter_mut().for_each(|p| *p = 0.0);
            }
            for (z, p) in zr.iter_mut().zip(p.iter()) {
                *z -= s * p;
            }
            res -= s * self.beta[r];
            self.ss_res2[r + 1] = lam * self.ss_res2[r + 1] + w * res * res;
            self.n_proj[r] = lam * self.n_proj[r] + 1.0;
            self.s[r] = s;
        }
        let e = res;
        self.n_data = lam * self.n_data + 1.0;
        self.sum_e_cv2 = lam * self.sum_e_cv2 + w * e_cv * e_cv;
        self.sum_e2 = lam * self.sum_e2 + w * e * e;
        self.refresh_slope(scratch);
        if cfg.update_d {
            self.update_metric(w, e_cv, e, v, mv, cfg);
        }
        self.lambda = cfg.tau_lambda * lam + (1.0 - cfg.tau_lambda) * cfg.final_lambda;
        let r = self.n_reg;
        if r < cfg.max_reg(d)
            && self.n_data > 10.0 * r as f64
            && self.ss_res2[r - 1] > TINY * (1.0 + self.ss_res2[0])
            && self.ss_res2[r] / self.ss_res2[r - 1] < cfg.add_threshold
        {
            self.add_projection();
        }
    }

    /// Gradient step on M for J = sum_i w_i e_cv,i^2 / W + gamma/d sum D_ij^2 with the
    /// paper's incremental estimate of dJ/dw, then the H and R statistics.
    // Index loops: the (k, l) entries of triangular matrices read clearer than iterators.
    #[allow(clippy::needless_range_loop)]
    fn update_metric(
        &mut self,
        w: f64,
        e_cv: f64,
        e: f64,
        v: &[f64],
        mv: &[f64],
        cfg: &LwprConfig,
    ) {
        let d = v.len();
        let lam = self.lambda;
        // Projections that have seen too little data would give wild derivatives.
        let ok = |r: usize| self.n_proj[r] > 0.1 / (1.0 - lam).max(1e-12);
        if !ok(0) {
            return;
        }
        let w_sum = self.sum_w;
        let big_e = self.sum_e_cv2;
        let mut h = 0.0;
        let mut dj1dw = e_cv * e_cv;
        for r in 0..self.n_reg {
            if ok(r) && self.ss_s2[r] > TINY {
                let ps = self.s[r] / self.ss_s2[r];
                h += w * self.s[r] * ps;
                dj1dw -= 2.0 * ps * e * self.stat_h[r] + 2.0 * ps * ps * self.stat_r[r];
            }
        }
        if h >= 0.99 {
            return;
        }
        let dj1dw = -big_e / (w_sum * w_sum) + dj1dw / w_sum;
        let transient = (self.sum_e2 / (big_e + 1e-10)).powi(4).min(1.0);
        let gamma = cfg.penalty / d as f64;
        let max_m = self.m.iter().fold(0.0f64, |a, m| a.max(m.abs()));
        let mut changed = false;
        for k in 0..d {
            let l_end = if cfg.diag_only { k + 1 } else { d };
            for l in k..l_end {
                // dw/dM_kl = -1/2 w dq/dM_kl, q = |M v|^2, dq/dM_kl = 2 (M v)_k v_l.
                let dwdm = -w * mv[k] * v[l];
                // dJ2/dM_kl = 2 gamma sum_ij D_ij dD_ij/dM_kl = 4 gamma (M D)_kl.
                let md: f64 = (k..d)
                    .map(|j| self.m[k * d + j] * self.dist[j * d + l])
                    .sum();
                let djdm = dwdm * dj1dw + w / w_sum * 4.0 * gamma * md;
                let delta = self.alpha[k * d + l] * djdm * transient;
                if delta.abs() > 0.1 * max_m {
                    self.alpha[k * d + l] *= 0.5;
                } else if delta != 0.0 {
                    self.m[k * d + l] -= delta;
                    changed = true;
                }
            }
        }
        if changed {
            for i in 0..d {
                for j in i..d {
                    let dij: f64 = (0..=i).map(|k| self.m[k * d + i] * self.m[k * d + j]).sum();
                    self.dist[i * d + j] = dij;
                    self.dist[j * d + i] = dij;
                }
            }
        }
        for r in 0..self.n_reg {
            if ok(r) {
                let s = self.s[r];
                self.stat_h[r] = lam * self.stat_h[r] + w / (1.0 - h) * s * e_cv * transient;
                self.stat_r[r] =
                    lam * self.stat_r[r] + w * w * e_cv * e_cv / (1.0 - h) * s * s * transient;
            }
        }
    }

    fn check(&self, d: usize, j: usize, k: usize) -> Result<()> {
        let bad = |what: &str| {
            Error::Config(format!(
                "lwpr.joints[{j}].fields[{k}].{what} has the wrong length or a non-finite value"
            ))
        };
        let r = self.n_reg;
        let sized: [(&str, &Vec<f64>, usize); 17] = [
            ("center", &self.center, d),
            ("m", &self.m, d * d),
            ("dist", &self.dist, d * d),
            ("alpha", &self.alpha, d * d),
            ("x0", &self.x0, d),
            ("u", &self.u, r * d),
            ("p", &self.p, r * d),
            ("beta", &self.beta, r),
            ("ss_s2", &self.ss_s2, r),
            ("ss_ys", &self.ss_ys, r),
            ("ss_zs", &self.ss_zs, r * d),
            ("ss_res2", &self.ss_res2, r + 1),
            ("n_proj", &self.n_proj, r),
            ("s", &self.s, r),
            ("stat_h", &self.stat_h, r),
            ("stat_r", &self.stat_r, r),
            ("slope", &self.slope, d),
        ];
        for (name, v, len) in sized {
            if v.len() != len || v.iter().any(|x| !x.is_finite()) {
                return Err(bad(name));
            }
        }
        if r == 0 || r > d {
            return Err(bad("n_reg"));
        }
        for (name, v) in [
            ("beta0", self.beta0),
            ("sum_w", self.sum_w),
            ("n_data", self.n_data),
            ("lambda", self.lambda),
            ("sum_e_cv2", self.sum_e_cv2),
            ("sum_e2", self.sum_e2),
        ] {
            if !v.is_finite() {
                return Err(bad(name));
            }
        }
        Ok(())
    }
}

/// One joint's receptive fields.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LwprJoint {
    /// The receptive fields, in creation order.
    pub fields: Vec<Field>,
}

/// LWPR models, one per output joint, with their standardisation.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(try_from = "LwprUnchecked")]
pub struct Lwpr {
    /// Input width d.
    pub d: usize,
    /// Output width n.
    pub n: usize,
    /// The settings updates follow.
    pub cfg: LwprConfig,
    /// Input standardisation.
    pub x_std: Standardizer,
    /// Output standardisation.
    pub y_std: Standardizer,
    /// Per joint: receptive fields.
    pub joints: Vec<LwprJoint>,
    /// Samples learnt.
    pub updates: u64,
    #[serde(skip)]
    scratch: Vec<f64>,
}

impl PartialEq for Lwpr {
    fn eq(&self, o: &Self) -> bool {
        self.d == o.d
            && self.n == o.n
            && self.cfg == o.cfg
            && self.x_std == o.x_std
            && self.y_std == o.y_std
            && self.joints == o.joints
            && self.updates == o.updates
    }
}

#[derive(Deserialize)]
struct LwprUnchecked {
    d: usize,
    n: usize,
    cfg: LwprConfig,
    x_std: Standardizer,
    y_std: Standardizer,
    joints: Vec<LwprJoint>,
    updates: u64,
}

impl TryFrom<LwprUnchecked> for Lwpr {
    type Error = Error;
    fn try_from(u: LwprUnchecked) -> Result<Self> {
        let l = Lwpr {
            d: u.d,
            n: u.n,
            cfg: u.cfg,
            x_std: u.x_std,
            y_std: u.y_std,
            joints: u.joints,
            updates: u.updates,
            scratch: Vec::new(),
        };
        l.check()?;
        Ok(l)
    }
}

impl Lwpr {
    /// An empty model for d inputs and n outputs that learns online; `x_std`/`y_std` fix
    /// the units distances and the penalty are measured in (typical ranges of the inputs
    /// and torques, e.g. from a first trajectory; [`Standardizer::identity`] for raw units).
    pub fn new(
        d: usize,
        n: usize,
        cfg: LwprConfig,
        x_std: Standardizer,
        y_std: Standardizer,
    ) -> Result<Self> {
        cfg.validate()?;
        if d == 0 || d > MAX_INPUT_DIM || n == 0 {
            return Err(Error::Config(format!(
                "lwpr: d = {d} must be in 1..={MAX_INPUT_DIM} and n = {n} >= 1"
            )));
        }
        x_std.check("lwpr.x_std", d)?;
        y_std.check("lwpr.y_std", n)?;
        Ok(Self {
            d,
            n,
            cfg,
            x_std,
            y_std,
            joints: vec![LwprJoint { fields: Vec::new() }; n],
            updates: 0,
            scratch: Vec::new(),
        })
    }

    /// Learns rows `x` (N x d) -> `y` (N x n) in `cfg.passes` shuffled passes, with the
    /// standardisation fitted to the data.
    pub fn fit(x: &[f64], d: usize, y: &[f64], n: usize, cfg: &LwprConfig) -> Result<Self> {
        Self::fit_with(x, d, y, n, cfg, &FitControl::new())
    }

    /// [`Lwpr::fit`] under `control`: one step per pass, a check every 256 samples
    /// (`Err(Error::Cancelled)` once cancelled).
    pub fn fit_with(
        x: &[f64],
        d: usize,
        y: &[f64],
        n: usize,
        cfg: &LwprConfig,
        control: &FitControl,
    ) -> Result<Self> {
        cfg.validate()?;
        let rows = check_training(x, d, y, n)?;
        let mut model = Self::new(
            d,
            n,
            cfg.clone(),
            Standardizer::fit(x, d),
            Standardizer::fit(y, n),
        )?;
        let mut order: Vec<usize> = (0..rows).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        control.add_total(cfg.passes);
        for _ in 0..cfg.passes {
            order.shuffle(&mut rng);
            for (k, &i) in order.iter().enumerate() {
                if k % 256 == 0 {
                    control.check()?;
                }
                model.update_unchecked(&x[i * d..(i + 1) * d], &y[i * n..(i + 1) * n]);
            }
            control.step()?;
        }
        Ok(model)
    }

    /// Learns one sample (x: d, y: n). Cost independent of the samples seen (see the
    /// module documentation).
    pub fn update(&mut self, x: &[f64], y: &[f64]) -> Result<()> {
        check_len("x", x.len(), self.d)?;
        check_len("y", y.len(), self.n)?;
        check_finite("x", x)?;
        check_finite("y", y)?;
        self.update_unchecked(x, y);
        Ok(())
    }

    fn update_unchecked(&mut self, x: &[f64], y: &[f64]) {
        let d = self.d;
        let mut zbuf = [0.0; MAX_INPUT_DIM];
        let z = &mut zbuf[..d];
        self.x_std.apply(x, z);
        let mut vbuf = [0.0; MAX_INPUT_DIM];
        let mut mvbuf = [0.0; MAX_INPUT_DIM];
        let (v, mv) = (&mut vbuf[..d], &mut mvbuf[..d]);
        for (j, joint) in self.joints.iter_mut().enumerate() {
            let t = (y[j] - self.y_std.mean[j]) / self.y_std.scale[j];
            let mut best: Option<(f64, usize)> = None;
            for (k, f) in joint.fields.iter_mut().enumerate() {
                let w = f.activation(z, v, mv);
                if best.is_none_or(|(b, _)| w > b) {
                    best = Some((w, k));
                }
                if w > W_CUTOFF {
                    f.update(z, t, w, v, mv, &self.cfg, &mut self.scratch);
                }
            }
            let w_max = best.map_or(0.0, |(w, _)| w);
            if w_max < self.cfg.w_gen && joint.fields.len() < self.cfg.max_fields {
                let template = best
                    .filter(|(w, _)| *w > W_CUTOFF)
                    .map(|(_, k)| &joint.fields[k]);
                let mut f = Field::new(z, template, &self.cfg);
                let w = f.activation(z, v, mv);
                f.update(z, t, w, v, mv, &self.cfg, &mut self.scratch);
                joint.fields.push(f);
            }
        }
        self.updates += 1;
    }

    /// Receptive fields per joint.
    pub fn field_counts(&self) -> Vec<usize> {
        self.joints.iter().map(|j| j.fields.len()).collect()
    }

    /// Refuses an inconsistent model (wrong lengths, non-finite state), e.g. from a
    /// corrupted file.
    pub fn check(&self) -> Result<()> {
        let (d, n) = (self.d, self.n);
        if d == 0 || d > MAX_INPUT_DIM || n == 0 {
            return Err(Error::Config(format!(
                "lwpr: d = {d} must be in 1..={MAX_INPUT_DIM} and n = {n} >= 1"
            )));
        }
        self.cfg.validate()?;
        self.x_std.check("lwpr.x_std", d)?;
        self.y_std.check("lwpr.y_std", n)?;
        check_len("lwpr.joints", self.joints.len(), n)?;
        for (j, joint) in self.joints.iter().enumerate() {
            for (k, f) in joint.fields.iter().enumerate() {
                f.check(d, j, k)?;
            }
        }
        Ok(())
    }
}

impl Regressor for Lwpr {
    fn name(&self) -> &'static str {
        LEARNER
    }
    fn input_dim(&self) -> usize {
        self.d
    }
    fn output_dim(&self) -> usize {
        self.n
    }
    /// Activation-weighted mean of the local models, O(K d^2) per joint, no allocation;
    /// where no field is active the prediction is the training mean.
    fn predict_unchecked(&self, x: &[f64], out: &mut [f64]) {
        let d = self.d;
        let mut zbuf = [0.0; MAX_INPUT_DIM];
        let z = &mut zbuf[..d];
        self.x_std.apply(x, z);
        let mut vbuf = [0.0; MAX_INPUT_DIM];
        let mut mvbuf = [0.0; MAX_INPUT_DIM];
        let (v, mv) = (&mut vbuf[..d], &mut mvbuf[..d]);
        for (j, joint) in self.joints.iter().enumerate() {
            let (mut num, mut den) = (0.0, 0.0);
            for f in &joint.fields {
                let w = f.activation(z, v, mv);
                if w > W_CUTOFF {
                    num += w * f.local(z);
                    den += w;
                }
            }
            let t = if den > 0.0 { num / den } else { 0.0 };
            out[j] = self.y_std.mean[j] + self.y_std.scale[j] * t;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// dw/dM of the metric update against central differences of w(M).
    #[test]
    #[allow(clippy::needless_range_loop)]
    fn activation_derivative_matches_finite_differences() {
        let d = 3;
        let cfg = LwprConfig::default();
        let mut f = Field::new(&[0.1, -0.2, 0.3], None, &cfg);
        f.m = vec![1.2, 0.3, -0.1, 0.0, 0.8, 0.2, 0.0, 0.0, 1.5];
        let z = [0.4, 0.1, -0.2];
        let (mut v, mut mv) = ([0.0; 3], [0.0; 3]);
        let w = f.activation(&z, &mut v, &mut mv);
        for k in 0..d {
            for l in k..d {
                let analytic = -w * mv[k] * v[l];
                let h = 1e-6;
                let mut g = f.clone();
                g.m[k * d + l] += h;
                let wp = g.activation(&z, &mut [0.0; 3], &mut [0.0; 3]);
                g.m[k * d + l] -= 2.0 * h;
                let wm = g.activation(&z, &mut [0.0; 3], &mut [0.0; 3]);
                let fd = (wp - wm) / (2.0 * h);
                assert!(
                    (analytic - fd).abs() < 1e-8,
                    "M[{k},{l}]: {analytic} vs {fd}"
                );
            }
        }
    }

    /// The PLS chain written as one slope gives what the projection loop gives.
    #[test]
    fn slope_equals_projection_chain() {
        let d = 3;
        let cfg = LwprConfig {
            init_projections: 3,
            ..Default::default()
        };
        let mut f = Field::new(&[0.0; 3], None, &cfg);
        f.u = vec![1.0, 2.0, 0.5, -0.3, 1.0, 0.2, 0.1, 0.1, 1.0];
        f.p = vec![0.9, 0.1, 0.3, 0.2, 1.1, -0.4, 0.0, 0.3, 0.7];
        f.beta = vec![0.7, -1.3, 0.4];
        f.x0 = vec![0.1, 0.2, -0.1];
        f.beta0 = 0.25;
        f.refresh_slope(&mut Vec::new());
        let x = [0.5, -0.4, 0.9];
        let mut z: Vec<f64> = x.iter().zip(&f.x0).map(|(x, c)| x - c).collect();
        let mut y = f.beta0;
        for r in 0..3 {
            let u = &f.u[r * d..(r + 1) * d];
            let nu = u.iter().map(|v| v * v).sum::<f64>().sqrt();
            let s: f64 = u.iter().zip(&z).map(|(u, z)| u * z).sum::<f64>() / nu;
            y += f.beta[r] * s;
            for (z, p) in z.iter_mut().zip(&f.p[r * d..(r + 1) * d]) {
                *z -= s * p;
            }
        }
        assert!((f.local(&x) - y).abs() < 1e-14, "{} vs {y}", f.local(&x));
    }
}
