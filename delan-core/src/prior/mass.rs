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
use crate::error::{config_err, Result};
use crate::nn::activation::Activation;
use crate::nn::layer::{Jet, LayerInit, DIAG_BIAS, HIDDEN_BIAS, HIDDEN_GAIN};
use crate::prior::HeadSpec;
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp3, DType, Device, Layout, Shape, Storage, Tensor};
use serde::{Deserialize, Serialize};

/// X = A^-1 B for symmetric A (positive definite, or not), differentiable: the solve inside
/// forward dynamics and the Hamiltonian prior's H = (H^-1)^-1.
pub use crate::cpu::solve::{spd_solve, symmetric_solve};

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
    /// The public JAX code's factor: L_ii = softplus(l_d + 2) + 0.1, H = L L^T (eps 0),
    /// and a potential network of its own.
    pub const PUBLIC_JAX: MassMatrixConfig = MassMatrixConfig {
        diag_activation: Activation::SOFTPLUS,
        diag_shift: 2.0,
        diag_offset: 0.1,
        eps: 0.0,
        separate_gravity: true,
    };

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
fn scatter_matrix(n: usize, dtype: DType, device: &Device) -> Result<Tensor> {
    let m = n * (n - 1) / 2;
    let mut s = vec![0.0f64; (n + m) * n * n];
    for i in 0..n {
        s[i * n * n + i * n + i] = 1.0;
    }
    for (p, (r, c)) in lower_indices(n).enumerate() {
        s[(n + p) * n * n + r * n + c] = 1.0;
    }
    Ok(Tensor::from_vec(s, (n + m, n * n), device)?.to_dtype(dtype)?)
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
    let s = scatter_matrix(n, ld.value.dtype(), ld.value.device())?;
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

/// dL/dt = sum_k dL/dq_k v_k along a velocity v (qd), (b, n, n); n small adds, no reduction
/// over a non-trailing axis.
pub fn factor_rate(f: &Factor, v: &Tensor) -> Result<Tensor> {
    let (b, n) = v.dims2()?;
    let mut dldt = f.dl.get(0)?.broadcast_mul(&v.narrow(1, 0, 1)?)?;
    for k in 1..n {
        dldt = (dldt + f.dl.get(k)?.broadcast_mul(&v.narrow(1, k, 1)?)?)?;
    }
    Ok(dldt.reshape((b, n, n))?)
}

/// [x^T dL/dq_k y]_k, (b, n): each dL/dq_k contracted with the outer product x y^T.
pub fn factor_quadratic(f: &Factor, x: &Tensor, y: &Tensor) -> Result<Tensor> {
    let (b, n) = x.dims2()?;
    let outer = x
        .unsqueeze(2)?
        .broadcast_mul(&y.unsqueeze(1)?)?
        .reshape((b, n * n))?;
    let quad = (0..n)
        .map(|k| Ok((f.dl.get(k)? * &outer)?.sum_keepdim(1)?))
        .collect::<Result<Vec<_>>>()?;
    Ok(Tensor::cat(&quad, 1)?)
}

/// c = L (dL/dt^T qd) + dL/dt (L^T qd) - [qd^T dL/dq_k (L^T qd)]_k with
/// dL/dt = sum_k dL/dq_k qd_k (eps I is constant and adds nothing).
pub fn coriolis(f: &Factor, qd: &Tensor) -> Result<Tensor> {
    let l = &f.l;
    let u = matvec_t(l, qd)?; // L^T qd
    let dldt = factor_rate(f, qd)?;
    let hdot_qd = (matvec(l, &matvec_t(&dldt, qd)?)? + matvec(&dldt, &u)?)?;
    Ok((hdot_qd - factor_quadratic(f, qd, &u)?)?)
}

/// H = L L^T + eps I, (b, n, n).
pub fn mass_matrix(cfg: &MassMatrixConfig, l: &Tensor) -> Result<Tensor> {
    let (_, n, _) = l.dims3()?;
    let h = l.matmul(&l.t()?.contiguous()?)?;
    Ok(if cfg.eps != 0.0 {
        let eye = Tensor::eye(n, h.dtype(), h.device())?.affine(cfg.eps, 0.0)?;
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

/// (H qdd, c) from the l_d, l_o head jets: [`factor`] then [`inertial`] and [`coriolis`],
/// as one fused op with its own backward (`FusedForces`) on the CPU when qd and qdd are
/// data (not differentiated); candle ops elsewhere ([`crate::device::composed_ops`]).
pub fn inertial_and_coriolis(
    cfg: &MassMatrixConfig,
    ld: &Jet,
    lo: &Jet,
    qd: &Tensor,
    qdd: &Tensor,
) -> Result<(Tensor, Tensor)> {
    let (_, n) = ld.value.dims2()?;
    let fusable = crate::cpu::ops::fused_on(&ld.value)
        && matches!(ld.value.dtype(), DType::F32 | DType::F64)
        && !qd.track_op()
        && !qdd.track_op()
        && n > 1;
    if fusable {
        let q2 = Tensor::cat(&[qd, qdd], 1)?.to_dtype(ld.value.dtype())?;
        let out = ld.stacked()?.apply_op3(
            &lo.stacked()?,
            &q2,
            FusedForces {
                n,
                pairs: lower_indices(n).collect(),
                offset: cfg.diag_offset,
                eps: cfg.eps,
            },
        )?;
        return Ok((out.get(0)?, out.get(1)?));
    }
    let f = factor(cfg, ld, lo)?;
    Ok((inertial(cfg, &f.l, qdd)?, coriolis(&f, qd)?))
}

/// H qdd and c of [`inertial`] and [`coriolis`] from the stacked head jets
/// ([`Jet::stacked`]: l_d (1 + n, b, n), l_o (1 + n, b, n(n-1)/2)) and [qd, qdd] (b, 2n),
/// per sample in f64, out (2, b, n) = [H qdd; c]. Composed from candle ops the same is some
/// forty broadcast multiplies, sums and copies over (b, n, n) and (n, b, n n) tensors, each
/// an autograd node; the backward here is the reverse of the per-sample formulas:
///
/// ```text
/// forward:  u = L^T qd, y = L^T qdd, Ld = sum_k dL_k qd_k, w = Ld^T qd, z_k = qd^T dL_k u
///           H qdd = L y + eps qdd,   c = L w + Ld u - z
/// backward (a = dJ/d(H qdd), e = dJ/dc):
///   dL  += a y^T + qdd (L^T a)^T + e w^T + qd gu^T,   gu = Ld^T e - sum_k e_k dL_k^T qd
///   dLd  = qd (L^T e)^T + e u^T,   d(dL_k) = qd_k dLd - e_k qd u^T
/// ```
///
/// (lower triangles only: L's upper entries are constant zeros).
struct FusedForces {
    n: usize,
    /// The strictly-lower entries of L in l_o's order ([`lower_indices`]).
    pairs: Vec<(usize, usize)>,
    offset: f64,
    eps: f64,
}

/// Per-sample scratch of [`FusedForces`]: L, dL_k (n of n x n) and vectors.
struct ForceScratch {
    l: Vec<f64>,
    dl: Vec<f64>,
    ldot: Vec<f64>,
    u: Vec<f64>,
    y: Vec<f64>,
    w: Vec<f64>,
    z: Vec<f64>,
}

impl FusedForces {
    fn scratch(&self) -> ForceScratch {
        let n = self.n;
        ForceScratch {
            l: vec![0.0; n * n],
            dl: vec![0.0; n * n * n],
            ldot: vec![0.0; n * n],
            u: vec![0.0; n],
            y: vec![0.0; n],
            w: vec![0.0; n],
            z: vec![0.0; n],
        }
    }

    /// Fills L, dL_k, u, y, Ld, w, z of sample `s` of a batch of `b`.
    fn load<T: Copy + Into<f64>>(
        &self,
        sd: &[T],
        so: &[T],
        q2: &[T],
        b: usize,
        s: usize,
        x: &mut ForceScratch,
    ) {
        let n = self.n;
        let m = n * (n - 1) / 2;
        let qd = |i: usize| -> f64 { q2[s * 2 * n + i].into() };
        let qdd = |i: usize| -> f64 { q2[s * 2 * n + n + i].into() };
        for i in 0..n {
            x.l[i * n + i] = sd[s * n + i].into() + self.offset;
        }
        for (p, &(r, c)) in self.pairs.iter().enumerate() {
            x.l[r * n + c] = so[s * m + p].into();
        }
        for k in 0..n {
            let dk = &mut x.dl[k * n * n..(k + 1) * n * n];
            for i in 0..n {
                dk[i * n + i] = sd[((1 + k) * b + s) * n + i].into();
            }
            for (p, &(r, c)) in self.pairs.iter().enumerate() {
                dk[r * n + c] = so[((1 + k) * b + s) * m + p].into();
            }
        }
        x.ldot.iter_mut().for_each(|v| *v = 0.0);
        for k in 0..n {
            let qk = qd(k);
            for (o, &d) in x.ldot.iter_mut().zip(&x.dl[k * n * n..(k + 1) * n * n]) {
                *o += qk * d;
            }
        }
        for j in 0..n {
            let (mut u, mut y, mut w) = (0.0, 0.0, 0.0);
            for i in j..n {
                u += x.l[i * n + j] * qd(i);
                y += x.l[i * n + j] * qdd(i);
                w += x.ldot[i * n + j] * qd(i);
            }
            x.u[j] = u;
            x.y[j] = y;
            x.w[j] = w;
        }
        for k in 0..n {
            let dk = &x.dl[k * n * n..(k + 1) * n * n];
            let mut z = 0.0;
            for i in 0..n {
                let mut row = 0.0;
                for j in 0..=i {
                    row += dk[i * n + j] * x.u[j];
                }
                z += qd(i) * row;
            }
            x.z[k] = z;
        }
    }

    fn forward<T: Copy + Into<f64>>(&self, sd: &[T], so: &[T], q2: &[T], b: usize) -> Vec<f64> {
        let n = self.n;
        let mut out = vec![0.0f64; 2 * b * n];
        let mut x = self.scratch();
        for s in 0..b {
            self.load(sd, so, q2, b, s, &mut x);
            for i in 0..n {
                let (mut ly, mut lw, mut ldu) = (0.0, 0.0, 0.0);
                for j in 0..=i {
                    ly += x.l[i * n + j] * x.y[j];
                    lw += x.l[i * n + j] * x.w[j];
                    ldu += x.ldot[i * n + j] * x.u[j];
                }
                let qdd_i: f64 = q2[s * 2 * n + n + i].into();
                out[s * n + i] = ly + self.eps * qdd_i;
                out[(b + s) * n + i] = lw + ldu - x.z[i];
            }
        }
        out
    }

    /// Gradients of the stacked l_d and l_o jets from the output gradient `g` (2, b, n).
    fn backward<T: Copy + Into<f64>>(
        &self,
        sd: &[T],
        so: &[T],
        q2: &[T],
        g: &[T],
        b: usize,
    ) -> (Vec<f64>, Vec<f64>) {
        let n = self.n;
        let m = n * (n - 1) / 2;
        let mut gd = vec![0.0f64; (1 + n) * b * n];
        let mut go = vec![0.0f64; (1 + n) * b * m];
        let mut x = self.scratch();
        let mut gl = vec![0.0f64; n * n];
        let mut gldot = vec![0.0f64; n * n];
        let (mut lta, mut lte, mut gu) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for s in 0..b {
            self.load(sd, so, q2, b, s, &mut x);
            let qd = |i: usize| -> f64 { q2[s * 2 * n + i].into() };
            let qdd = |i: usize| -> f64 { q2[s * 2 * n + n + i].into() };
            let a = |i: usize| -> f64 { g[s * n + i].into() };
            let e = |i: usize| -> f64 { g[(b + s) * n + i].into() };
            for j in 0..n {
                let (mut ta, mut te, mut gj) = (0.0, 0.0, 0.0);
                for i in j..n {
                    ta += x.l[i * n + j] * a(i);
                    te += x.l[i * n + j] * e(i);
                    gj += x.ldot[i * n + j] * e(i);
                }
                lta[j] = ta;
                lte[j] = te;
                gu[j] = gj;
            }
            // gu -= sum_k e_k dL_k^T qd
            for k in 0..n {
                let ek = e(k);
                let dk = &x.dl[k * n * n..(k + 1) * n * n];
                for j in 0..n {
                    let mut t = 0.0;
                    for i in j..n {
                        t += dk[i * n + j] * qd(i);
                    }
                    gu[j] -= ek * t;
                }
            }
            for i in 0..n {
                for j in 0..=i {
                    gl[i * n + j] = a(i) * x.y[j] + qdd(i) * lta[j] + e(i) * x.w[j] + qd(i) * gu[j];
                    gldot[i * n + j] = qd(i) * lte[j] + e(i) * x.u[j];
                }
            }
            for i in 0..n {
                gd[s * n + i] = gl[i * n + i];
            }
            for (p, &(r, c)) in self.pairs.iter().enumerate() {
                go[s * m + p] = gl[r * n + c];
            }
            for k in 0..n {
                let (qk, ek) = (qd(k), e(k));
                let gdk = |i: usize, j: usize| qk * gldot[i * n + j] - ek * qd(i) * x.u[j];
                for i in 0..n {
                    gd[((1 + k) * b + s) * n + i] = gdk(i, i);
                }
                for (p, &(r, c)) in self.pairs.iter().enumerate() {
                    go[((1 + k) * b + s) * m + p] = gdk(r, c);
                }
            }
        }
        (gd, go)
    }

    /// The three inputs as contiguous slices of one float type, with the batch size.
    fn check(&self, l1: &Layout, l2: &Layout, l3: &Layout) -> candle_core::Result<usize> {
        let n = self.n;
        let (k1, b, w1) = l1.shape().dims3()?;
        let (k2, b2, w2) = l2.shape().dims3()?;
        let (b3, w3) = l3.shape().dims2()?;
        if k1 != 1 + n
            || k2 != 1 + n
            || w1 != n
            || w2 != n * (n - 1) / 2
            || b2 != b
            || b3 != b
            || w3 != 2 * n
        {
            candle_core::bail!(
                "fused forces: l_d {:?}, l_o {:?}, [qd, qdd] {:?} for {n} dof",
                l1.shape(),
                l2.shape(),
                l3.shape()
            );
        }
        Ok(b)
    }
}

/// A contiguous slice of a CPU storage as `T`, or an error naming the fused-forces op.
fn cpu_slice<'a, T: candle_core::WithDType>(
    s: &'a CpuStorage,
    l: &Layout,
) -> candle_core::Result<&'a [T]> {
    crate::cpu::ops::slice(s, l, "fused forces")
}

impl CustomOp3 for FusedForces {
    fn name(&self) -> &'static str {
        "fused-forces"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let b = self.check(l1, l2, l3)?;
        let out = match s1 {
            CpuStorage::F32(_) => {
                let o = self.forward(
                    cpu_slice::<f32>(s1, l1)?,
                    cpu_slice(s2, l2)?,
                    cpu_slice(s3, l3)?,
                    b,
                );
                CpuStorage::F32(o.into_iter().map(|v| v as f32).collect())
            }
            CpuStorage::F64(_) => CpuStorage::F64(self.forward(
                cpu_slice::<f64>(s1, l1)?,
                cpu_slice(s2, l2)?,
                cpu_slice(s3, l3)?,
                b,
            )),
            other => candle_core::bail!("fused forces: dtype {:?}", other.dtype()),
        };
        Ok((out, Shape::from((2, b, self.n))))
    }

    fn bwd(
        &self,
        sd: &Tensor,
        so: &Tensor,
        q2: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (sd, so, q2, grad) = (
            sd.contiguous()?,
            so.contiguous()?,
            q2.contiguous()?,
            grad.contiguous()?,
        );
        let b = self.check(sd.layout(), so.layout(), q2.layout())?;
        let (s1, l1) = sd.storage_and_layout();
        let (s2, l2) = so.storage_and_layout();
        let (s3, l3) = q2.storage_and_layout();
        let (s4, l4) = grad.storage_and_layout();
        let (Storage::Cpu(s1), Storage::Cpu(s2), Storage::Cpu(s3), Storage::Cpu(s4)) =
            (&*s1, &*s2, &*s3, &*s4)
        else {
            candle_core::bail!("fused forces: cpu tensors only");
        };
        let (gd, go) = match s1 {
            CpuStorage::F32(_) => self.backward(
                cpu_slice::<f32>(s1, l1)?,
                cpu_slice(s2, l2)?,
                cpu_slice(s3, l3)?,
                cpu_slice(s4, l4)?,
                b,
            ),
            CpuStorage::F64(_) => self.backward(
                cpu_slice::<f64>(s1, l1)?,
                cpu_slice(s2, l2)?,
                cpu_slice(s3, l3)?,
                cpu_slice(s4, l4)?,
                b,
            ),
            other => candle_core::bail!("fused forces: dtype {:?}", other.dtype()),
        };
        let dt = sd.dtype();
        let dev = sd.device();
        let tensor = |v: Vec<f64>, shape: &Shape| -> candle_core::Result<Tensor> {
            if dt == DType::F32 {
                Tensor::from_vec(
                    v.into_iter().map(|x| x as f32).collect::<Vec<_>>(),
                    shape,
                    dev,
                )
            } else {
                Tensor::from_vec(v, shape, dev)
            }
        };
        let gd = tensor(gd, sd.shape())?;
        let go = tensor(go, so.shape())?;
        // qd and qdd are data here (checked before the op is used).
        Ok((Some(gd), Some(go), None))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    /// The fused H qdd and c and their gradients with respect to the head jets equal the
    /// composed candle ops of [`factor`], [`inertial`] and [`coriolis`] to round-off.
    #[test]
    fn fused_forces_match_composed_ops_and_their_gradients() {
        let (n, b) = (4, 3);
        let m = n * (n - 1) / 2;
        let data = |len: usize, k: f64| -> Vec<f64> {
            (0..len)
                .map(|i| ((i as f64 * 0.61 + k) * 1.9).sin())
                .collect()
        };
        let var = |v: Vec<f64>, shape: (usize, usize, usize)| {
            Var::from_tensor(&Tensor::from_vec(v, shape, &Device::Cpu).unwrap()).unwrap()
        };
        let sd = var(data((1 + n) * b * n, 0.2), (1 + n, b, n));
        let so = var(data((1 + n) * b * m, 0.7), (1 + n, b, m));
        let qd = Tensor::from_vec(data(b * n, 1.1), (b, n), &Device::Cpu).unwrap();
        let qdd = Tensor::from_vec(data(b * n, 1.6), (b, n), &Device::Cpu).unwrap();
        let wts = Tensor::from_vec(data(2 * b * n, 2.4), (2, b, n), &Device::Cpu).unwrap();
        let cfg = MassMatrixConfig {
            diag_offset: 0.3,
            eps: 0.05,
            ..Default::default()
        };
        let ld = Jet::from_stacked(&sd).unwrap();
        let lo = Jet::from_stacked(&so).unwrap();
        let run = |fused: bool| -> Vec<Vec<f64>> {
            let (h, c) = if fused {
                inertial_and_coriolis(&cfg, &ld, &lo, &qd, &qdd).unwrap()
            } else {
                let f = factor(&cfg, &ld, &lo).unwrap();
                (
                    inertial(&cfg, &f.l, &qdd).unwrap(),
                    coriolis(&f, &qd).unwrap(),
                )
            };
            let out = Tensor::stack(&[&h, &c], 0).unwrap();
            let g = (&out * &wts)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let host = |t: &Tensor| -> Vec<f64> { t.flatten_all().unwrap().to_vec1().unwrap() };
            vec![
                host(&out),
                host(g.get(&sd).unwrap()),
                host(g.get(&so).unwrap()),
            ]
        };
        let (f, c) = (run(true), run(false));
        for (what, (a, b)) in ["forces", "d l_d", "d l_o"].iter().zip(f.iter().zip(&c)) {
            for (p, q) in a.iter().zip(b) {
                assert!(
                    (p - q).abs() <= 1e-13 * (1.0 + q.abs()),
                    "{what}: fused {p} composed {q}"
                );
            }
        }
    }
}
