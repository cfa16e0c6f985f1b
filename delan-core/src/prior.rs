//! Physics priors: how head outputs of the shared trunk become torques.
//!
//! A prior declares the heads it needs ([`HeadSpec`]) and maps their jets plus (qd, qdd) to
//! torque components ([`Forces`]). Both built-in priors parametrise the mass matrix the
//! same way ([`MassMatrixConfig`]):
//!
//! ```text
//! L = diag(act(l_d + shift) + offset) + lower(l_o),   H = L L^T + eps I
//! c = dH/dt qd - 1/2 [qd^T dH/dq_k qd]_k
//!   = L (dL/dt^T qd) + dL/dt (L^T qd) - [qd^T dL/dq_k (L^T qd)]_k,   dL/dt = sum_k dL/dq_k qd_k
//! ```
//!
//! They differ in gravity: the thesis prior has a linear head g(q); the energy prior of the
//! public DeLaN code has a scalar potential V(q) with g = dV/dq, read off V's Jacobian.
use crate::activation::Activation;
use crate::error::{config_err, Result};
use crate::layer::{Jet, LayerInit, DIAG_BIAS, HIDDEN_BIAS, HIDDEN_GAIN, OUTPUT_GAIN};
use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};
use std::fmt::Debug;

/// One output head of the trunk: a Lagrangian layer of `size` outputs.
#[derive(Clone, Debug)]
pub struct HeadSpec {
    /// Parameter name prefix (`head.<name>`).
    pub name: &'static str,
    pub size: usize,
    pub activation: Activation,
    /// Constant added before the activation.
    pub shift: f64,
    pub init: LayerInit,
    /// Read a trunk of its own (same sizes) instead of the shared one.
    pub own_trunk: bool,
}

/// Torque components of a rigid-body model, each (batch, n_dof).
#[derive(Clone, Debug)]
pub struct Forces {
    /// H(q) qdd.
    pub inertial: Tensor,
    /// c(q, qd).
    pub coriolis: Tensor,
    /// g(q).
    pub gravity: Tensor,
    /// Any further term a prior models (friction, a residual); not part of the thesis.
    pub extra: Option<Tensor>,
}

impl Forces {
    /// tau = H qdd + c + g (+ extra).
    pub fn total(&self) -> Result<Tensor> {
        let t = ((&self.inertial + &self.coriolis)? + &self.gravity)?;
        Ok(match &self.extra {
            Some(e) => (t + e)?,
            None => t,
        })
    }
}

/// A physics prior over the shared trunk. Implement this to try a new structure; the
/// network code (trunk, heads, training, checkpoints of the weights) stays as it is.
pub trait Prior: Send + Sync + Debug {
    /// Short name, as in checkpoints and on the command line.
    fn name(&self) -> &'static str;
    /// The heads this prior needs, in order; [`Prior::forces`] receives their jets likewise.
    fn heads(&self, n_dof: usize) -> Vec<HeadSpec>;
    /// Torque components from the head jets and the joint velocity and acceleration.
    fn forces(&self, heads: &[Jet], qd: &Tensor, qdd: &Tensor) -> Result<Forces>;
    /// The mass matrix H(q), (batch, n_dof, n_dof).
    fn mass_matrix(&self, heads: &[Jet]) -> Result<Tensor>;
    /// The potential energy V(q), (batch, 1), where the prior has one.
    fn potential_energy(&self, _heads: &[Jet]) -> Result<Option<Tensor>> {
        Ok(None)
    }
    /// The serialisable description, for built-in priors (checkpoints rebuild from it).
    fn config(&self) -> Option<PriorConfig> {
        None
    }
}

/// The parametrisation of H through its factor L.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MassMatrixConfig {
    /// Non-negative activation of the diagonal head l_d.
    pub diag_activation: Activation,
    /// Constant added to l_d before the activation.
    pub diag_shift: f64,
    /// Positive constant added to the diagonal of L after the activation.
    pub diag_offset: f64,
    /// H = L L^T + eps I.
    pub eps: f64,
    /// Give the gravity (or potential) head a trunk of its own, as the public JAX code's
    /// separate potential network, instead of sharing the mass matrix's (figure 3.1).
    #[serde(default)]
    pub separate_gravity: bool,
}

impl Default for MassMatrixConfig {
    /// SoftPlus diagonal (ReLU dies at initialisation for most seeds, thesis 4.4),
    /// eps = 0.01 as the public code.
    fn default() -> Self {
        Self {
            diag_activation: Activation::SOFTPLUS,
            diag_shift: 0.0,
            diag_offset: 0.0,
            eps: 0.01,
            separate_gravity: false,
        }
    }
}

impl MassMatrixConfig {
    /// Checks that H is guaranteed positive definite.
    pub fn validate(&self) -> Result<()> {
        if !self.diag_activation.is_non_negative() {
            return config_err(format!(
                "diagonal activation must be non-negative (relu, softplus), got {}",
                self.diag_activation
            ));
        }
        if !(self.eps.is_finite() && self.eps >= 0.0) {
            return config_err(format!("eps must be >= 0, got {}", self.eps));
        }
        if !(self.diag_offset.is_finite() && self.diag_offset >= 0.0) {
            return config_err(format!(
                "diag offset must be >= 0, got {}",
                self.diag_offset
            ));
        }
        if self.eps == 0.0 && self.diag_offset == 0.0 {
            return config_err("eps and diag offset are both 0: H would only be semi-definite");
        }
        if !self.diag_shift.is_finite() {
            return config_err("diag shift must be finite");
        }
        Ok(())
    }

    fn heads(&self, n: usize) -> [HeadSpec; 2] {
        [
            HeadSpec {
                name: "l_d",
                size: n,
                activation: self.diag_activation,
                shift: self.diag_shift,
                init: LayerInit {
                    gain: HIDDEN_GAIN,
                    bias: Some(DIAG_BIAS),
                },
                own_trunk: false,
            },
            HeadSpec {
                name: "l_o",
                size: n * (n - 1) / 2,
                activation: Activation::Linear,
                shift: 0.0,
                init: LayerInit {
                    gain: HIDDEN_GAIN,
                    bias: Some(HIDDEN_BIAS),
                },
                own_trunk: false,
            },
        ]
    }
}

/// Strictly-lower entries of L in the order of l_o: row by row, (1,0), (2,0), (2,1), ...
pub fn lower_indices(n: usize) -> impl Iterator<Item = (usize, usize)> {
    (1..n).flat_map(|r| (0..r).map(move |c| (r, c)))
}

/// The 0/1 matrix S with L_flat = [l_d, l_o] S, (n + n(n-1)/2, n*n).
fn scatter_matrix(n: usize, dtype: DType) -> Result<Tensor> {
    let m = n * (n - 1) / 2;
    let mut s = vec![0.0f64; (n + m) * n * n];
    for i in 0..n {
        s[i * n * n + i * n + i] = 1.0;
    }
    for (p, (r, c)) in lower_indices(n).enumerate() {
        s[(n + p) * n * n + r * n + c] = 1.0;
    }
    Ok(Tensor::from_vec(s, (n + m, n * n), &Device::Cpu)?.to_dtype(dtype)?)
}

/// Batched matrix-vector product for small matrices: (b, n, n) x (b, n) -> (b, n).
fn matvec(a: &Tensor, x: &Tensor) -> Result<Tensor> {
    Ok(a.broadcast_mul(&x.unsqueeze(1)?)?.sum(2)?)
}

/// Batched transposed matrix-vector product: A^T x, (b, n, n) x (b, n) -> (b, n).
fn matvec_t(a: &Tensor, x: &Tensor) -> Result<Tensor> {
    Ok(a.broadcast_mul(&x.unsqueeze(2)?)?.sum(1)?)
}

/// L and dL/dq from the two head jets: L (b, n, n) and dL (n_k, b, n*n) with
/// dL[k, b] = flattened dL/dq_k.
fn factor(cfg: &MassMatrixConfig, ld: &Jet, lo: &Jet) -> Result<(Tensor, Tensor)> {
    let (b, n) = ld.value.dims2()?;
    let s = scatter_matrix(n, ld.value.dtype())?;
    let ld_val = if cfg.diag_offset != 0.0 {
        ld.value.affine(1.0, cfg.diag_offset)?
    } else {
        ld.value.clone()
    };
    let (l_val, l_jac) = if n > 1 {
        (
            Tensor::cat(&[&ld_val, &lo.value], 1)?,
            Tensor::cat(&[&ld.jac, &lo.jac], 2)?,
        )
    } else {
        (ld_val, ld.jac.clone())
    };
    let width = l_val.dim(1)?;
    let l = l_val.matmul(&s)?.reshape((b, n, n))?;
    let dl = l_jac
        .reshape((n * b, width))?
        .matmul(&s)?
        .reshape((n, b, n * n))?;
    Ok((l, dl))
}

/// H qdd and c from the factor L of H (see the module doc for the formulas).
fn inertial_and_coriolis(
    cfg: &MassMatrixConfig,
    ld: &Jet,
    lo: &Jet,
    qd: &Tensor,
    qdd: &Tensor,
) -> Result<(Tensor, Tensor)> {
    let (b, n) = qd.dims2()?;
    let (l, dl) = factor(cfg, ld, lo)?;
    // H qdd = L (L^T qdd) + eps qdd.
    let mut inertial = matvec(&l, &matvec_t(&l, qdd)?)?;
    if cfg.eps != 0.0 {
        inertial = (inertial + qdd.affine(cfg.eps, 0.0)?)?;
    }
    let u = matvec_t(&l, qd)?; // L^T qd
                               // dL/dt = sum_k dL/dq_k qd_k, accumulated per direction (n small adds, no reduction
                               // over a non-trailing axis).
    let mut dldt = dl.get(0)?.broadcast_mul(&qd.narrow(1, 0, 1)?)?;
    for k in 1..n {
        dldt = (dldt + dl.get(k)?.broadcast_mul(&qd.narrow(1, k, 1)?)?)?;
    }
    let dldt = dldt.reshape((b, n, n))?;
    let hdot_qd = (matvec(&l, &matvec_t(&dldt, qd)?)? + matvec(&dldt, &u)?)?;
    // [qd^T dL/dq_k u]_k: contraction of each dL/dq_k with the outer product qd u^T.
    let outer = qd
        .unsqueeze(2)?
        .broadcast_mul(&u.unsqueeze(1)?)?
        .reshape((b, n * n))?;
    let quad = (0..n)
        .map(|k| Ok((dl.get(k)? * &outer)?.sum_keepdim(1)?))
        .collect::<Result<Vec<_>>>()?;
    let quad = Tensor::cat(&quad, 1)?;
    Ok((inertial, (hdot_qd - quad)?))
}

fn mass_matrix(cfg: &MassMatrixConfig, ld: &Jet, lo: &Jet) -> Result<Tensor> {
    let (l, _) = factor(cfg, ld, lo)?;
    let (_, n, _) = l.dims3()?;
    let h = l.matmul(&l.t()?.contiguous()?)?;
    Ok(if cfg.eps != 0.0 {
        let eye = Tensor::eye(n, h.dtype(), &Device::Cpu)?.affine(cfg.eps, 0.0)?;
        h.broadcast_add(&eye.unsqueeze(0)?)?
    } else {
        h
    })
}

/// The thesis prior (figure 3.1): heads l_d, l_o and a linear gravity head g.
#[derive(Clone, Debug, PartialEq)]
pub struct ThesisPrior {
    pub mass: MassMatrixConfig,
}

impl Prior for ThesisPrior {
    fn name(&self) -> &'static str {
        "thesis"
    }

    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        let [ld, lo] = self.mass.heads(n);
        let g = HeadSpec {
            name: "g",
            size: n,
            activation: Activation::Linear,
            shift: 0.0,
            init: LayerInit {
                gain: OUTPUT_GAIN,
                bias: Some(HIDDEN_BIAS),
            },
            own_trunk: self.mass.separate_gravity,
        };
        vec![ld, lo, g]
    }

    fn forces(&self, heads: &[Jet], qd: &Tensor, qdd: &Tensor) -> Result<Forces> {
        let (inertial, coriolis) =
            inertial_and_coriolis(&self.mass, &heads[0], &heads[1], qd, qdd)?;
        Ok(Forces {
            inertial,
            coriolis,
            gravity: heads[2].value.clone(),
            extra: None,
        })
    }

    fn mass_matrix(&self, heads: &[Jet]) -> Result<Tensor> {
        mass_matrix(&self.mass, &heads[0], &heads[1])
    }

    fn config(&self) -> Option<PriorConfig> {
        Some(PriorConfig::Thesis(self.mass))
    }
}

/// The energy prior of the public DeLaN code: heads l_d, l_o and a scalar potential V,
/// with g(q) = dV/dq taken from V's Jacobian.
#[derive(Clone, Debug, PartialEq)]
pub struct EnergyPrior {
    pub mass: MassMatrixConfig,
}

impl Prior for EnergyPrior {
    fn name(&self) -> &'static str {
        "energy"
    }

    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        let [ld, lo] = self.mass.heads(n);
        let v = HeadSpec {
            name: "V",
            size: 1,
            activation: Activation::Linear,
            shift: 0.0,
            init: LayerInit {
                gain: OUTPUT_GAIN,
                // The potential's constant is unobservable from torques (L' = L + beta,
                // thesis 3.2): a bias on V would never receive a gradient.
                bias: None,
            },
            own_trunk: self.mass.separate_gravity,
        };
        vec![ld, lo, v]
    }

    fn forces(&self, heads: &[Jet], qd: &Tensor, qdd: &Tensor) -> Result<Forces> {
        let (inertial, coriolis) =
            inertial_and_coriolis(&self.mass, &heads[0], &heads[1], qd, qdd)?;
        Ok(Forces {
            inertial,
            coriolis,
            // V's Jacobian is (n, b, 1): g[b, k] = dV/dq_k.
            gravity: heads[2].jac.squeeze(2)?.t()?.contiguous()?,
            extra: None,
        })
    }

    fn mass_matrix(&self, heads: &[Jet]) -> Result<Tensor> {
        mass_matrix(&self.mass, &heads[0], &heads[1])
    }

    fn potential_energy(&self, heads: &[Jet]) -> Result<Option<Tensor>> {
        Ok(Some(heads[2].value.clone()))
    }

    fn config(&self) -> Option<PriorConfig> {
        Some(PriorConfig::Energy(self.mass))
    }
}

/// A built-in prior, as stored in checkpoints.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "mass_matrix", rename_all = "lowercase")]
pub enum PriorConfig {
    Thesis(MassMatrixConfig),
    Energy(MassMatrixConfig),
}

impl PriorConfig {
    /// The prior's name: `thesis` or `energy`.
    pub fn name(&self) -> &'static str {
        match self {
            PriorConfig::Thesis(_) => "thesis",
            PriorConfig::Energy(_) => "energy",
        }
    }

    /// The mass-matrix parametrisation.
    pub fn mass(&self) -> &MassMatrixConfig {
        match self {
            PriorConfig::Thesis(m) | PriorConfig::Energy(m) => m,
        }
    }

    /// A prior by name (`thesis`, `energy`) with the given mass-matrix parametrisation.
    pub fn from_name(name: &str, mass: MassMatrixConfig) -> Result<Self> {
        match name.trim().to_ascii_lowercase().as_str() {
            "thesis" => Ok(PriorConfig::Thesis(mass)),
            "energy" => Ok(PriorConfig::Energy(mass)),
            other => config_err(format!("unknown prior '{other}' (thesis, energy)")),
        }
    }

    /// The prior object.
    pub fn build(&self) -> Result<Box<dyn Prior>> {
        self.mass().validate()?;
        Ok(match *self {
            PriorConfig::Thesis(mass) => Box::new(ThesisPrior { mass }),
            PriorConfig::Energy(mass) => Box::new(EnergyPrior { mass }),
        })
    }
}
