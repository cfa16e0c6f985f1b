//! The building blocks of the mass-matrix priors, public so that a new prior built on the
//! same parametrisation is a few lines:
//!
//! ```text
//! L = diag(act(l_d + shift) + offset) + lower(l_o),   H = L L^T + eps I
//! H qdd = L (L^T qdd) + eps qdd
//! c = dH/dt qd - 1/2 [qd^T dH/dq_k qd]_k
//!   = L (dL/dt^T qd) + dL/dt (L^T qd) - [qd^T dL/dq_k (L^T qd)]_k,   dL/dt = sum_k dL/dq_k qd_k
//! g = dV/dq   (a potential head V), or g read directly off a linear head
//! ```
//!
//! ([`factor`], [`inertial`], [`coriolis`], [`mass_matrix`], [`gravity_from_potential`]),
//! and the two heads l_d, l_o ([`MassMatrixConfig::heads`]).
use crate::activation::Activation;
use crate::error::{config_err, Result};
use crate::layer::{Jet, LayerInit, DIAG_BIAS, HIDDEN_BIAS, HIDDEN_GAIN};
use crate::prior::HeadSpec;
use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

/// The parametrisation of H through its factor L.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
        self.diag_activation.validate()?;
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

    /// The heads l_d (n entries, the diagonal before its offset) and l_o (n(n-1)/2
    /// strictly-lower entries, row by row) that parametrise L.
    pub fn heads(&self, n: usize) -> [HeadSpec; 2] {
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

/// Batched matrix-vector product for small matrices: A x, (b, n, n) x (b, n) -> (b, n).
pub fn matvec(a: &Tensor, x: &Tensor) -> Result<Tensor> {
    Ok(a.broadcast_mul(&x.unsqueeze(1)?)?.sum(2)?)
}

/// Batched transposed matrix-vector product: A^T x, (b, n, n) x (b, n) -> (b, n).
pub fn matvec_t(a: &Tensor, x: &Tensor) -> Result<Tensor> {
    Ok(a.broadcast_mul(&x.unsqueeze(2)?)?.sum(1)?)
}

/// The factor L of H and its derivatives: `l` is (b, n, n) and `dl[k, b]` the flattened
/// dL/dq_k, (n, b, n*n).
#[derive(Clone, Debug)]
pub struct Factor {
    pub l: Tensor,
    pub dl: Tensor,
}

/// L = diag(l_d + offset) + lower(l_o) and dL/dq from the two head jets (the activation and
/// shift of l_d are already in its head).
pub fn factor(cfg: &MassMatrixConfig, ld: &Jet, lo: &Jet) -> Result<Factor> {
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
    Ok(Factor { l, dl })
}

/// H qdd = L (L^T qdd) + eps qdd.
pub fn inertial(cfg: &MassMatrixConfig, l: &Tensor, qdd: &Tensor) -> Result<Tensor> {
    let hq = matvec(l, &matvec_t(l, qdd)?)?;
    Ok(if cfg.eps != 0.0 {
        (hq + qdd.affine(cfg.eps, 0.0)?)?
    } else {
        hq
    })
}

/// c = L (dL/dt^T qd) + dL/dt (L^T qd) - [qd^T dL/dq_k (L^T qd)]_k with
/// dL/dt = sum_k dL/dq_k qd_k (eps I is constant and adds nothing).
pub fn coriolis(f: &Factor, qd: &Tensor) -> Result<Tensor> {
    let (b, n) = qd.dims2()?;
    let l = &f.l;
    let u = matvec_t(l, qd)?; // L^T qd
                              // dL/dt accumulated per direction (n small adds, no reduction over a non-trailing axis).
    let mut dldt = f.dl.get(0)?.broadcast_mul(&qd.narrow(1, 0, 1)?)?;
    for k in 1..n {
        dldt = (dldt + f.dl.get(k)?.broadcast_mul(&qd.narrow(1, k, 1)?)?)?;
    }
    let dldt = dldt.reshape((b, n, n))?;
    let hdot_qd = (matvec(l, &matvec_t(&dldt, qd)?)? + matvec(&dldt, &u)?)?;
    // [qd^T dL/dq_k u]_k: contraction of each dL/dq_k with the outer product qd u^T.
    let outer = qd
        .unsqueeze(2)?
        .broadcast_mul(&u.unsqueeze(1)?)?
        .reshape((b, n * n))?;
    let quad = (0..n)
        .map(|k| Ok((f.dl.get(k)? * &outer)?.sum_keepdim(1)?))
        .collect::<Result<Vec<_>>>()?;
    let quad = Tensor::cat(&quad, 1)?;
    Ok((hdot_qd - quad)?)
}

/// H = L L^T + eps I, (b, n, n).
pub fn mass_matrix(cfg: &MassMatrixConfig, l: &Tensor) -> Result<Tensor> {
    let (_, n, _) = l.dims3()?;
    let h = l.matmul(&l.t()?.contiguous()?)?;
    Ok(if cfg.eps != 0.0 {
        let eye = Tensor::eye(n, h.dtype(), &Device::Cpu)?.affine(cfg.eps, 0.0)?;
        h.broadcast_add(&eye.unsqueeze(0)?)?
    } else {
        h
    })
}

/// g = dV/dq from the jet of a scalar potential head V: V's Jacobian is (n, b, 1), so
/// g[b, k] = jac[k, b, 0].
pub fn gravity_from_potential(v: &Jet) -> Result<Tensor> {
    Ok(v.jac.squeeze(2)?.t()?.contiguous()?)
}

/// (H qdd, c) from the l_d, l_o head jets: [`factor`] then [`inertial`] and [`coriolis`].
pub fn inertial_and_coriolis(
    cfg: &MassMatrixConfig,
    ld: &Jet,
    lo: &Jet,
    qd: &Tensor,
    qdd: &Tensor,
) -> Result<(Tensor, Tensor)> {
    let f = factor(cfg, ld, lo)?;
    Ok((inertial(cfg, &f.l, qdd)?, coriolis(&f, qd)?))
}
