//! Hyperparameters by maximum marginal likelihood (analytic gradient, L-BFGS in log space
//! inside a box), and the k-means choice of FITC's inducing points.
use super::config::GprConfig;
use super::kernel::{cholesky_solve, kernel_matrix, not_pd, Hyper, LEARNER};
use crate::error::{Error, Result};
use crate::learners::control::FitControl;
use crate::learners::dense;
use crate::learners::regressor::{check_training, Standardizer};
use argmin::core::{CostFunction, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use nalgebra::DVector;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use std::sync::Mutex;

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
    lml_with(x, d, y, hyper, jitter, &FitControl::new())
}

/// [`log_marginal_likelihood`] asking `control` within its factor and between its O(N^3)
/// stages (factor, inverse, gradient), so a cancel waits for at most one of them.
fn lml_with(
    x: &[f64],
    d: usize,
    y: &[f64],
    hyper: &Hyper,
    jitter: f64,
    control: &FitControl,
) -> Result<(f64, Vec<f64>)> {
    let rows = check_training(x, d, y, 1)?;
    hyper.check("hyper", d)?;
    let kf = kernel_matrix(x, d, hyper);
    let mut k = kf.clone();
    let sn2 = hyper.noise_std.powi(2);
    for i in 0..rows {
        k[(i, i)] += sn2 + jitter;
    }
    let l = dense::cholesky_with(k, control)?.ok_or_else(|| not_pd("K", 0, hyper))?;
    let yv = DVector::from_column_slice(y);
    let a = cholesky_solve(&l, yv.clone());
    let logdet_half: f64 = (0..rows).map(|i| l[(i, i)].ln()).sum();
    let ll =
        -0.5 * yv.dot(&a) - logdet_half - 0.5 * rows as f64 * (2.0 * std::f64::consts::PI).ln();
    control.check()?;
    let kinv = dense::inverse_from_cholesky(&l);
    control.check()?;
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
pub(super) fn log_box(d: usize, k: usize) -> (f64, f64) {
    if k == d + 1 {
        (1e-4f64.ln(), 10f64.ln())
    } else {
        (1e-3f64.ln(), 1e3f64.ln())
    }
}

pub(super) fn phi_to_theta(phi: &[f64]) -> Vec<f64> {
    let d = phi.len() - 2;
    phi.iter()
        .enumerate()
        .map(|(k, p)| {
            let (lo, hi) = log_box(d, k);
            lo + (hi - lo) * 0.5 * (1.0 + p.tanh())
        })
        .collect()
}

pub(super) fn theta_to_phi(theta: &[f64]) -> Vec<f64> {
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
    /// Asked before each evaluation: a cancelled search ends at the next one.
    control: &'a FitControl,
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
        if self.control.is_cancelled() {
            return Err(argmin::core::Error::msg("cancelled"));
        }
        if phi.iter().any(|p| !p.is_finite()) {
            return Err(argmin::core::Error::msg("non-finite hyperparameters"));
        }
        let theta = phi_to_theta(phi);
        let (ll, g) = lml_with(
            self.x,
            self.d,
            self.y,
            &Hyper::from_log(&theta).map_err(|e| argmin::core::Error::msg(e.to_string()))?,
            self.jitter,
            self.control,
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
/// log space (inside `log_box`); returns the best hyperparameters and their log
/// likelihood.
pub fn optimize_hyperparameters(
    x: &[f64],
    d: usize,
    y: &[f64],
    init: &Hyper,
    cfg: &GprConfig,
) -> Result<(Hyper, f64)> {
    optimize_with(x, d, y, init, cfg, &FitControl::new())
}

/// [`optimize_hyperparameters`] under `control`: `Err(Error::Cancelled)` when it is
/// cancelled during the search (checked before each likelihood evaluation, O(N^3) each).
fn optimize_with(
    x: &[f64],
    d: usize,
    y: &[f64],
    init: &Hyper,
    cfg: &GprConfig,
    control: &FitControl,
) -> Result<(Hyper, f64)> {
    cfg.validate()?;
    let rows = check_training(x, d, y, 1)?;
    init.check("gpr.init", d)?;
    let problem = Nlml {
        x,
        d,
        y,
        jitter: cfg.jitter,
        control,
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
    control.check()?;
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

#[allow(clippy::too_many_arguments)]
pub(super) fn fit_hyperparameters(
    xs: &[f64],
    d: usize,
    y: &[f64],
    n: usize,
    y_std: &Standardizer,
    cfg: &GprConfig,
    rng: &mut ChaCha8Rng,
    control: &FitControl,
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
                optimize_with(&xsub, d, &ysub, &init, cfg, control).map_err(|e| match e {
                    Error::Fit { reason, .. } => Error::Fit {
                        learner: LEARNER,
                        reason: format!("joint {j}: {reason}"),
                    },
                    other => other,
                })?;
            control.step()?;
            Ok((h, Some(ll)))
        })
        .collect()
}

/// Lloyd's k-means with `m` centres initialised at distinct random rows; an empty
/// cluster keeps its centre. O(N m d) per iteration.
pub(super) fn kmeans(
    xs: &[f64],
    d: usize,
    m: usize,
    iters: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<f64> {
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
