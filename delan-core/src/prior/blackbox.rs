//! The black-box Lagrangian of the public JAX DeLaN code: one network L(q, qd) -> scalar
//! with no structure imposed, and the torque from the Euler-Lagrange equation,
//!
//! ```text
//! tau = d/dt (dL/dqd) - dL/dq = (d2L/dqd2) qdd + (d2L/dqd dq) qd - dL/dq
//! ```
//!
//! The second derivatives of the network with respect to its inputs ride along the forward
//! pass ([`crate::nn::layer::Jet2`]); candle's autograd differentiates them with respect to the
//! weights, as it does the Jacobians of the structured priors. There is no finite
//! difference anywhere.
//!
//! The "mass matrix" M = d2L/dqd2 is not guaranteed positive definite (the evaluation reports
//! its smallest eigenvalue) and the terms M qdd, (d2L/dqd dq) qd and -dL/dq are not the
//! physical inertial, Coriolis and gravity torques (-dL/dq holds dT/dq too), so the model's
//! decomposition is the public code's three-evaluation definition. Forward dynamics
//! regularises M as the public code does: qdd = (M + lambda I)^-1 (tau - C qd + dL/dq).
use crate::error::{Error, Result};
use crate::nn::activation::Activation;
use crate::nn::features::Features;
use crate::nn::layer::{LayerInit, OUTPUT_GAIN};
use crate::prior::scalar::{NetView, ScalarForces, ScalarInput, ScalarPrior};
use crate::prior::{
    parse_config, to_config, Forces, NetworkInput, NetworkSpec, Prior, PriorEntry, PriorInput,
    Properties,
};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

/// Settings of the black-box Lagrangian.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlackboxConfig {
    /// Transform of q in the input [features(q), qd]; `null`: the model's features.
    pub features: Option<Features>,
    /// Hidden sizes and activation of L; `null`: the model's.
    pub width: Option<usize>,
    pub depth: Option<usize>,
    pub activation: Option<Activation>,
    /// lambda of the forward model's (d2L/dqd2 + lambda I)^-1 (the public code: 1e-4).
    pub forward_regularisation: f64,
}

impl Default for BlackboxConfig {
    fn default() -> Self {
        Self {
            features: None,
            width: None,
            depth: None,
            activation: None,
            forward_regularisation: 1e-4,
        }
    }
}

/// The registry entry of [`BlackboxPrior`].
pub const ENTRY: PriorEntry = PriorEntry {
    name: "blackbox-lagrangian",
    about: "the public JAX code's black-box Lagrangian: one network L(q, qd), tau by the Euler-Lagrange equation from its input Hessian",
    default_config: || to_config(&BlackboxConfig::default()),
    build: |v, _| {
        let cfg: BlackboxConfig = parse_config("blackbox-lagrangian", v)?;
        if let Some(a) = cfg.activation {
            a.validate()?;
        }
        if !(cfg.forward_regularisation.is_finite() && cfg.forward_regularisation >= 0.0) {
            return Err(Error::PriorConfig {
                prior: "blackbox-lagrangian".into(),
                reason: format!(
                    "forward_regularisation must be finite and >= 0, got {}",
                    cfg.forward_regularisation
                ),
            });
        }
        super::check_network_sizes("blackbox-lagrangian", cfg.width, cfg.depth)?;
        Ok(Box::new(BlackboxPrior { cfg }))
    },
};

/// The one second-order network of a black-box energy prior: x = [features(q), v] -> a
/// scalar (L or H) with the given (features, width, depth, activation) overrides, no output
/// bias (a constant added to the energy changes no torque, so its bias would never receive
/// a gradient), and its Hessian either as Hessian-vector products (`forces_hvp`) or whole.
pub(crate) fn scalar_network(
    name: &'static str,
    (features, width, depth, activation): (
        Option<Features>,
        Option<usize>,
        Option<usize>,
        Option<Activation>,
    ),
    forces_hvp: bool,
) -> NetworkSpec {
    NetworkSpec {
        name,
        input: NetworkInput::QQd,
        features,
        outputs: 1,
        width,
        depth,
        activation,
        output_init: LayerInit {
            gain: OUTPUT_GAIN,
            bias: None,
        },
        second_order: true,
        forces_hvp,
    }
}

/// The black-box Lagrangian prior.
#[derive(Clone, Debug, PartialEq)]
pub struct BlackboxPrior {
    pub cfg: BlackboxConfig,
}

/// dL/dq, (b, n): the jet's first n directions are q (jac (m, b, 1)).
fn dl_dq(j: &crate::nn::layer::Jet2, n: usize) -> Result<Tensor> {
    Ok(j.jac.narrow(0, 0, n)?.squeeze(2)?.t()?.contiguous()?)
}

/// (dL/dq (b, n), d2L/dqd2 (b, n, n), d2L/dqd dq (b, n, n)) from the network's jet, where
/// matrix entry [b, i, j] is d2L / dqd_i dqd_j and d2L / dqd_i dq_j.
fn derivatives(x: &PriorInput<'_>) -> Result<(Tensor, Tensor, Tensor)> {
    let j = x.networks[0].jet2()?;
    let (_, n) = x.q.dims2()?;
    let dl_dq = dl_dq(j, n)?;
    // hess (n, 2n, b, 1): [i, k, b] = d2L / dqd_i dx_k.
    let h = j.hess.squeeze(3)?.permute((2, 0, 1))?; // (b, n, 2n)
    let m = h.narrow(2, n, n)?.contiguous()?;
    let c = h.narrow(2, 0, n)?.contiguous()?;
    Ok((dl_dq, m, c))
}

impl Prior for BlackboxPrior {
    fn name(&self) -> &str {
        "blackbox-lagrangian"
    }

    fn config(&self) -> serde_json::Value {
        to_config(&self.cfg)
    }

    fn networks(&self, _n: usize) -> Vec<NetworkSpec> {
        let c = &self.cfg;
        vec![scalar_network(
            "lagrangian",
            (c.features, c.width, c.depth, c.activation),
            true,
        )]
    }

    fn properties(&self) -> Properties {
        Properties {
            mass_matrix_pd: false,
            structural_decomposition: false,
            forward_regularisation: self.cfg.forward_regularisation,
            ..Properties::default()
        }
    }

    fn forces(&self, x: &PriorInput<'_>) -> Result<Forces> {
        let j = x.networks[0].jet2()?;
        let (_, n) = x.q.dims2()?;
        if j.col0 != 2 * n {
            // All Hessian columns (a caller of the full jet): the matrices times qdd, qd.
            let (dl_dq, m, c) = derivatives(x)?;
            return Ok(Forces {
                inertial: crate::prior::mass::matvec(&m, x.qdd)?,
                coriolis: crate::prior::mass::matvec(&c, x.qd)?,
                gravity: dl_dq.neg()?,
                non_conservative: Vec::new(),
            });
        }
        // The Hessian-vector products ([`NetworkSpec::forces_hvp`]): hess (n, 2, b, 1),
        // column 0 along (0, qdd) = d2L/dqd2 qdd, column 1 along (qd, 0) = d2L/dqd dq qd.
        let h = j.hess.squeeze(3)?; // (n, 2, b)
        let column =
            |c: usize| -> Result<Tensor> { Ok(h.narrow(1, c, 1)?.squeeze(1)?.t()?.contiguous()?) };
        Ok(Forces {
            inertial: column(0)?,
            coriolis: column(1)?,
            gravity: dl_dq(j, n)?.neg()?,
            non_conservative: Vec::new(),
        })
    }

    fn mass_matrix(&self, x: &PriorInput<'_>) -> Result<Tensor> {
        Ok(derivatives(x)?.1)
    }

    fn compile(&self, n_dof: usize) -> Result<Option<Box<dyn ScalarPrior>>> {
        Ok(Some(Box::new(CompiledBlackbox { n: n_dof })))
    }
}

/// The compiled Euler-Lagrange terms from the scalar network jet.
#[derive(Clone, Debug)]
struct CompiledBlackbox {
    n: usize,
}

impl CompiledBlackbox {
    /// d2L / dqd_i dx_k from the view (2n directions x = (q, qd)).
    #[inline(always)]
    fn h(&self, v: &NetView<'_>, i: usize, k: usize) -> f64 {
        v.hess[(i * 2 * self.n + k) * v.stride]
    }
}

impl ScalarPrior for CompiledBlackbox {
    fn boxed_clone(&self) -> Box<dyn ScalarPrior> {
        Box::new(self.clone())
    }

    fn forces(&mut self, x: &ScalarInput<'_>, out: &mut ScalarForces) {
        let v = &x.networks[0];
        let n = self.n;
        // An inverse query carries the two Hessian-vector products alone (forces_hvp).
        if !v.hvp.is_empty() {
            for i in 0..n {
                out.coriolis[i] = v.hvp[(2 * i + 1) * v.stride];
                out.gravity[i] = -v.jac[i * v.stride];
                if x.qdd.is_some() {
                    out.inertial[i] = v.hvp[2 * i * v.stride];
                }
            }
            return;
        }
        for i in 0..n {
            let mut c = 0.0;
            for (j, v_j) in x.qd.iter().enumerate() {
                c += self.h(v, i, j) * v_j;
            }
            out.coriolis[i] = c;
            out.gravity[i] = -v.jac[i * v.stride];
            if let Some(qdd) = x.qdd {
                let mut m = 0.0;
                for (j, a) in qdd.iter().enumerate() {
                    m += self.h(v, i, n + j) * a;
                }
                out.inertial[i] = m;
            }
        }
    }

    fn mass_matrix(&mut self, x: &ScalarInput<'_>, h: &mut [f64]) {
        let v = &x.networks[0];
        let n = self.n;
        for i in 0..n {
            for j in 0..n {
                h[i * n + j] = self.h(v, i, n + j);
            }
        }
    }
}
