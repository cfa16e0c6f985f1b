//! The black-box Hamiltonian of the public JAX code (`blackbox_hamiltonian_fn` in
//! `jax_HNN_model.py`): one network of (q, p) with no structure imposed,
//!
//! ```text
//! H(q, p) = net([features(q), p]) + c/2 p^T p
//! qd = dH/dp (q, p),   pd = tau - dH/dq (q, p)                       (Hamilton's equations)
//! ```
//!
//! (c, `kinetic`, is this prior's addition: the public code trains on measured momenta and
//! never solves for p, this prior must, and c p^T p / 2 makes the untrained network a unit
//! inverse mass, whose p(qd) exists; `kinetic: 0` is the public network alone.)
//!
//! **In (q, qd, qdd).** Every prior reads the state (q, qd, qdd), so p is implicit: the root
//! of dH/dp(q, p) = qd. Differentiating it in time, qdd = H_pq qd + H_pp pd, so with
//! H_pp = d2H/dp2 and H_pq[i, j] = d2H / dp_i dq_j at (q, p):
//!
//! ```text
//! inverse:  tau = H_pp^-1 (qdd - H_pq qd) + dH/dq
//! forward:  qdd = H_pq qd + H_pp (tau - dH/dq)
//! ```
//!
//! The torque is that of the Lagrangian L(q, qd) = p^T qd - H(q, p), the Legendre dual of H:
//! d2L/dqd2 = H_pp^-1, d2L/dqd dq = -H_pp^-1 H_pq and dL/dq = -dH/dq. The prior's terms are
//! named as the black-box Lagrangian's are: `inertial` = H_pp^-1 qdd, `coriolis` =
//! -H_pp^-1 H_pq qd, `gravity` = dH/dq (which holds the kinetic energy's q-dependence too, so
//! it is not the physical gravity), and the model's decomposition is the public code's
//! three-evaluation definition ([`Properties::structural_decomposition`] false). The mass
//! matrix is M(q, qd) = H_pp^-1, not positive definite by construction (the evaluation
//! reports its smallest eigenvalue). Forward dynamics multiplies by H_pp
//! ([`Prior::inverse_mass_matrix`]): qdd = H_pp (tau - c - g) with c = -H_pp^-1 H_pq qd.
//! Unlike the black-box Lagrangian's (M + lambda I)^-1 it is not regularised: a lambda
//! would bias qdd without removing the need for an invertible H_pp, which Newton's solve
//! below requires anyway (a singular one is an error naming d2H/dp2). It solves for p twice
//! (once for the forces, once for H_pp: the contract's two calls), so a forward step costs
//! about two inverse ones.
//!
//! **The momentum by Newton's method**, inside the graph: from p_0 = qd (the model's own
//! evaluation of the network at [features(q), qd] is the first iterate's jet; exact for the
//! untrained network with c = 1),
//!
//! ```text
//! p_{k+1} = p_k - H_pp(q, p_k)^-1 (dH/dp(q, p_k) - qd)
//! ```
//!
//! until max_i |dH/dp - qd|_i <= tol (1 + max_i |qd_i|) in every sample, at most
//! `newton_steps` steps. The network's second-order jet ([`crate::nn::layer::Jet2`]) gives
//! dH/dp and H_pp at each iterate; there is no finite difference anywhere.
//!
//! **Gradients by the implicit-function theorem, not through the unrolled iterations.** At
//! the root, dp/dtheta = -H_pp^-1 d(dH/dp)/dtheta. Every iterate but the last is detached,
//! and only the last step p* = p~ - H_pp(p~)^-1 (dH/dp(p~) - qd), from the detached p~, is
//! differentiated: its derivative is -H_pp^-1 d(dH/dp)/dtheta plus a term proportional to the
//! residual at p~, so it is the theorem's gradient up to that residual (<= tol). Unrolled
//! iterations give the same gradient at convergence (Newton's map has zero Jacobian in p at
//! the root) at the cost of backpropagating through every step; the detached ones are
//! dropped from the graph. The torque is then read off the network's jet at p*, so that
//! dtau/dtheta carries the third-order term (dH_pp/dp) dp*/dtheta through candle's
//! autograd of the jet.
//!
//! **Convergence is checked, not assumed.** The residual at p* is computed from the jet the
//! torque is read from; above the tolerance the call is an error ([`Error::Numerical`])
//! naming the sample, the residual and the steps, never a silent torque from an unsolved p.
//! The tolerance is `tolerance` or 1000 times the dtype's machine epsilon, the larger (f32:
//! 1.2e-4). [`Prior::report`] gives the solves' statistics (solves, most steps, largest
//! final residual) since the prior was built.
//!
//! **Real-time predictor.** The compiled path (`compiled.rs`) runs the same iteration on host
//! f64: the predictor evaluates the network's jet at each iterate the prior asks for
//! ([`crate::prior::ScalarPrior::implicit_step`]), allocation-free, and a failed solve is
//! the query's `Error::Numerical`. It does not add to [`BlackboxHamiltonianPrior::stats`]
//! (the statistics are the training's).
mod compiled;

use crate::error::{Error, Result};
use crate::nn::activation::Activation;
use crate::nn::features::Features;
use crate::nn::layer::Jet2;
use crate::prior::mass::{matvec, symmetric_solve};
use crate::prior::{
    parse_config, to_config, Forces, NetworkSpec, Prior, PriorEntry, PriorInput, Properties,
    ScalarPrior,
};
use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};
use std::sync::Mutex;

/// The registry name.
pub const NAME: &str = "blackbox-hamiltonian";

/// Most Newton steps a setting may ask for: quadratic convergence needs a handful, and each
/// step is one second-order pass of the network.
pub const MAX_NEWTON_STEPS: usize = 100;

/// Settings of the black-box Hamiltonian.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlackboxHamiltonianConfig {
    /// Transform of q in the input [features(q), p]; `null`: the model's features (the
    /// public code: cos q, sin q).
    pub features: Option<Features>,
    /// Hidden sizes and activation of the network; `null`: the model's.
    pub width: Option<usize>,
    pub depth: Option<usize>,
    pub activation: Option<Activation>,
    /// c of H = net([features(q), p]) + c/2 p^T p, >= 0 (0: the public network alone).
    pub kinetic: f64,
    /// Most Newton steps for p from dH/dp(q, p) = qd, 1..=[`MAX_NEWTON_STEPS`].
    pub newton_steps: usize,
    /// Accepted residual max_i |dH/dp - qd|_i / (1 + max_i |qd_i|), in (0, 1) (raised to
    /// 1000 machine epsilons of the model's dtype).
    pub tolerance: f64,
}

impl Default for BlackboxHamiltonianConfig {
    fn default() -> Self {
        Self {
            features: None,
            width: None,
            depth: None,
            activation: None,
            kinetic: 1.0,
            newton_steps: 20,
            tolerance: 1e-9,
        }
    }
}

impl BlackboxHamiltonianConfig {
    /// Every setting within its range, or an error naming it.
    pub fn validate(&self) -> Result<()> {
        let bad = |reason: String| {
            Err(Error::PriorConfig {
                prior: NAME.into(),
                reason,
            })
        };
        if let Some(a) = self.activation {
            a.validate()?;
        }
        if !(self.kinetic.is_finite() && self.kinetic >= 0.0) {
            return bad(format!(
                "kinetic must be finite and >= 0, got {}",
                self.kinetic
            ));
        }
        if !(1..=MAX_NEWTON_STEPS).contains(&self.newton_steps) {
            return bad(format!(
                "newton_steps must be in 1..={MAX_NEWTON_STEPS}, got {}",
                self.newton_steps
            ));
        }
        if !(self.tolerance > 0.0 && self.tolerance < 1.0) {
            return bad(format!(
                "tolerance must be in (0, 1), got {}",
                self.tolerance
            ));
        }
        super::check_network_sizes(NAME, self.width, self.depth)
    }
}

/// The registry entry of [`BlackboxHamiltonianPrior`].
pub const ENTRY: PriorEntry = PriorEntry {
    name: NAME,
    about: "the public JAX code's black-box Hamiltonian: one network H(q, p), p from qd = dH/dp by Newton's method in the graph (implicit-function gradients), tau = H_pp^-1 (qdd - H_pq qd) + dH/dq",
    default_config: || to_config(&BlackboxHamiltonianConfig::default()),
    build: |v, _| {
        let cfg: BlackboxHamiltonianConfig = parse_config(NAME, v)?;
        cfg.validate()?;
        Ok(Box::new(BlackboxHamiltonianPrior::new(cfg)))
    },
};

/// What the Newton solves have seen since the prior was built.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NewtonStats {
    /// Solves (one per batch the prior was evaluated on).
    pub solves: u64,
    /// Most Newton steps one solve took before its final, differentiated step.
    pub most_steps: usize,
    /// Largest final residual max_i |dH/dp - qd|_i / (1 + max_i |qd_i|) of a sample.
    pub largest_residual: f64,
}

/// The black-box Hamiltonian prior.
#[derive(Debug)]
pub struct BlackboxHamiltonianPrior {
    pub cfg: BlackboxHamiltonianConfig,
    stats: Mutex<NewtonStats>,
}

/// The network's derivatives at (q, p), each (b, n) or (b, n, n), the c/2 p^T p term
/// included: dH/dq, dH/dp, H_pp[i, j] = d2H / dp_i dp_j and H_pq[i, j] = d2H / dp_i dq_j.
#[derive(Clone, Debug)]
pub struct Derivatives {
    pub dh_dq: Tensor,
    pub dh_dp: Tensor,
    pub h_pp: Tensor,
    pub h_pq: Tensor,
}

/// The solved momentum and the derivatives there.
#[derive(Clone, Debug)]
pub struct Momentum {
    /// p*, (b, n), differentiable by the implicit-function theorem.
    pub p: Tensor,
    /// The derivatives at p* (the torque's).
    pub at: Derivatives,
    /// Newton steps before the final, differentiated one.
    pub steps: usize,
    /// Per sample, max_i |dH/dp(q, p*) - qd|_i / (1 + max_i |qd_i|).
    pub residual: Vec<f64>,
}

impl BlackboxHamiltonianPrior {
    /// The prior with these settings (not validated; the registry entry validates).
    pub fn new(cfg: BlackboxHamiltonianConfig) -> Self {
        Self {
            cfg,
            stats: Mutex::new(NewtonStats::default()),
        }
    }

    /// The Newton solves' statistics so far.
    pub fn stats(&self) -> NewtonStats {
        *self.stats.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The residual a solve accepts in `dtype`: the setting, or 1000 machine epsilons.
    pub fn tolerance(&self, dtype: DType) -> f64 {
        let eps = match dtype {
            DType::F64 => f64::EPSILON,
            DType::F32 => f32::EPSILON as f64,
            // bf16 / f16: 8 and 11 bits of mantissa.
            DType::BF16 => 2f64.powi(-7),
            _ => 2f64.powi(-10),
        };
        self.cfg.tolerance.max(1000.0 * eps)
    }

    /// dH/dq, dH/dp, H_pp, H_pq from the network's jet at (q, p) (all 2n Hessian columns),
    /// with c/2 p^T p added: dH/dp += c p, H_pp += c I.
    pub fn derivatives(&self, j: &Jet2, p: &Tensor) -> Result<Derivatives> {
        let (b, n) = p.dims2()?;
        let (rows, cols, _, _) = j.hess.dims4()?;
        if rows != n || cols != 2 * n || j.row0 != n || j.col0 != 0 {
            return Err(Error::Config(format!(
                "{NAME}: the network's jet must carry the Hessian rows of p in all {} columns \
                 (rows {rows} from {}, columns {cols} from {})",
                2 * n,
                j.row0,
                j.col0
            )));
        }
        // jac (2n, b, 1): directions q then p.
        let grad = |at: usize| -> Result<Tensor> {
            Ok(j.jac.narrow(0, at, n)?.squeeze(2)?.t()?.contiguous()?)
        };
        // hess (n, 2n, b, 1) -> (b, n, 2n): [b, i, k] = d2H / dp_i dx_k.
        let h = j.hess.squeeze(3)?.permute((2, 0, 1))?;
        let mut dh_dp = grad(n)?;
        let mut h_pp = h.narrow(2, n, n)?.contiguous()?;
        if self.cfg.kinetic != 0.0 {
            dh_dp = (dh_dp + p.affine(self.cfg.kinetic, 0.0)?)?;
            let eye = Tensor::eye(n, p.dtype(), p.device())?
                .affine(self.cfg.kinetic, 0.0)?
                .unsqueeze(0)?
                .broadcast_as((b, n, n))?;
            h_pp = (h_pp + eye)?.contiguous()?;
        }
        Ok(Derivatives {
            dh_dq: grad(0)?,
            dh_dp,
            h_pp,
            h_pq: h.narrow(2, 0, n)?.contiguous()?,
        })
    }

    /// p* with dH/dp(q, p*) = qd by Newton's method (see the module doc): the iterates
    /// detached, the final step differentiated. An error if the residual at p* is above
    /// [`BlackboxHamiltonianPrior::tolerance`] in any sample, or if H_pp is singular.
    pub fn momentum(&self, x: &PriorInput<'_>) -> Result<Momentum> {
        let at = x.network_at.ok_or_else(|| {
            Error::Config(format!(
                "{NAME}: Newton's solve for p evaluates the network at inputs other than \
                 [features(q), qd]; call it through a model (PriorInput::network_at is None)"
            ))
        })?;
        let tol = self.tolerance(x.q.dtype());
        let qd_host = x.qd.to_dtype(DType::F64)?.to_vec2::<f64>()?;
        // Per sample, max_i |r_i| / (1 + max_i |qd_i|).
        let residual = |d: &Derivatives| -> Result<Vec<f64>> {
            let r = (&d.dh_dp - x.qd)?.to_dtype(DType::F64)?.to_vec2::<f64>()?;
            Ok(r.iter()
                .zip(&qd_host)
                .map(|(r, v)| {
                    let scale = 1.0 + v.iter().fold(0.0, |m, x| nan_max(m, x.abs()));
                    r.iter().fold(0.0, |m, e| nan_max(m, e.abs() / scale))
                })
                .collect())
        };
        let converged = |r: &[f64]| r.iter().all(|&e| e <= tol);
        let step = |p: &Tensor, d: &Derivatives| -> Result<Tensor> {
            let r = (&d.dh_dp - x.qd)?;
            Ok((p - symmetric_solve(&d.h_pp, &r, "blackbox-hamiltonian: d2H/dp2")?)?)
        };
        // p_0 = qd: the model's own pass at [features(q), qd] is its jet.
        let mut p = x.qd.detach();
        let mut d = self.derivatives(x.networks[0].jet2()?, &p)?;
        let mut steps = 0;
        while steps < self.cfg.newton_steps && !converged(&residual(&d)?) {
            p = step(&p, &d)?.detach();
            d = self.derivatives(&at.jet2_at(0, x.q, &p)?, &p)?;
            steps += 1;
        }
        // The final step from the detached p~ carries dp*/dtheta = -H_pp^-1 d(dH/dp)/dtheta.
        let p = step(&p, &d)?;
        let d = self.derivatives(&at.jet2_at(0, x.q, &p)?, &p)?;
        let r = residual(&d)?;
        // The first NaN, else the largest.
        let worst = r.iter().enumerate().fold((0, 0.0), |(i, m), (k, &e)| {
            if nan_max(m, e) != m && !m.is_nan() {
                (k, e)
            } else {
                (i, m)
            }
        });
        {
            let mut s = self.stats.lock().unwrap_or_else(|e| e.into_inner());
            s.solves += 1;
            s.most_steps = s.most_steps.max(steps);
            s.largest_residual = nan_max(s.largest_residual, worst.1);
        }
        if worst.1.is_nan() || worst.1 > tol {
            return Err(Error::Numerical {
                what: format!("{NAME}: Newton's solve of dH/dp(q, p) = qd"),
                reason: format!(
                    "no convergence after {} steps: in sample {} of the batch max |dH/dp - qd| / \
                     (1 + max |qd|) = {:e} > tolerance {tol:e} (d2H/dp2 near singular there, or \
                     qd outside the range of dH/dp(q, .)); raise newton_steps or kinetic",
                    steps + 1,
                    worst.0,
                    worst.1
                ),
            });
        }
        Ok(Momentum {
            p,
            at: d,
            steps,
            residual: r,
        })
    }
}

/// max(a, b), NaN if either is (f64::max drops a NaN): a NaN residual is no convergence.
fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

impl Clone for BlackboxHamiltonianPrior {
    fn clone(&self) -> Self {
        Self {
            cfg: self.cfg.clone(),
            stats: Mutex::new(self.stats()),
        }
    }
}

impl Prior for BlackboxHamiltonianPrior {
    fn name(&self) -> &str {
        NAME
    }

    fn config(&self) -> serde_json::Value {
        to_config(&self.cfg)
    }

    fn networks(&self, _n: usize) -> Vec<NetworkSpec> {
        let c = &self.cfg;
        // Newton needs all of H_pp, not Hessian-vector products.
        vec![super::blackbox::scalar_network(
            "hamiltonian",
            (c.features, c.width, c.depth, c.activation),
            false,
        )]
    }

    fn properties(&self) -> Properties {
        Properties {
            mass_matrix_pd: false,
            structural_decomposition: false,
            affine_in_qdd: true,
            forward_regularisation: 0.0,
        }
    }

    fn forces(&self, x: &PriorInput<'_>) -> Result<Forces> {
        let m = self.momentum(x)?;
        let d = &m.at;
        // One solve for H_pp^-1 qdd and H_pp^-1 H_pq qd.
        let rhs = Tensor::stack(&[x.qdd, &matvec(&d.h_pq, x.qd)?], 2)?;
        let s = symmetric_solve(&d.h_pp, &rhs, "blackbox-hamiltonian: d2H/dp2")?;
        Ok(Forces {
            inertial: s.narrow(2, 0, 1)?.squeeze(2)?,
            coriolis: s.narrow(2, 1, 1)?.squeeze(2)?.neg()?,
            gravity: d.dh_dq.clone(),
            non_conservative: Vec::new(),
        })
    }

    /// M(q, qd) = H_pp^-1 at p(q, qd): d2L/dqd2 of the dual Lagrangian.
    fn mass_matrix(&self, x: &PriorInput<'_>) -> Result<Tensor> {
        let h = self.momentum(x)?.at.h_pp;
        let (b, n, _) = h.dims3()?;
        let eye = Tensor::eye(n, h.dtype(), h.device())?
            .unsqueeze(0)?
            .broadcast_as((b, n, n))?
            .contiguous()?;
        symmetric_solve(&h, &eye, "blackbox-hamiltonian: d2H/dp2")
    }

    /// H_pp = d2H/dp2 at p(q, qd): forward dynamics qdd = H_pp (tau - c - g) =
    /// H_pq qd + H_pp (tau - dH/dq) without a solve.
    fn inverse_mass_matrix(&self, x: &PriorInput<'_>) -> Result<Option<Tensor>> {
        Ok(Some(self.momentum(x)?.at.h_pp))
    }

    fn report(&self) -> Result<serde_json::Value> {
        Ok(serde_json::json!({ "newton": self.stats() }))
    }

    fn compile(&self, n_dof: usize) -> Result<Option<Box<dyn ScalarPrior>>> {
        Ok(Some(Box::new(compiled::CompiledBlackboxHamiltonian::new(
            n_dof,
            self.cfg.kinetic,
            self.cfg.newton_steps,
            self.cfg.tolerance,
        ))))
    }
}
