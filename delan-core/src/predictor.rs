//! The real-time predictor: a trained model compiled into flat, preallocated buffers that
//! answer single-sample queries in microseconds, with no allocation, lock or autograd graph.
//!
//! Every layer evaluates its value and its Jacobian rows together as one small product
//! `Y = X W^T` with X = [h; dh/dq_1; ...; dh/dq_n] ((n + 1) rows), then
//! `h' = g(Y_0 + b)` and `dh'/dq_k = g'(Y_0 + b) * Y_k` (thesis eq. 3.11). The prior's terms
//! use only the lower-triangular entries of L and dL/dq_k:
//!
//! ```text
//! u = L^T qd,  dL/dt = sum_k qd_k dL/dq_k,  c = L (dL/dt^T qd) + dL/dt u - [qd^T dL/dq_k u]_k
//! H qdd = L (L^T qdd) + eps qdd,  qdd = H^-1 (tau - c - g) by two triangular solves
//! ```
// Index loops over several equally long arrays read more plainly than zipped iterators here.
#![allow(clippy::needless_range_loop)]

use crate::activation::Activation;
use crate::checkpoint;
use crate::error::{Error, Result};
use crate::features::Features;
use crate::layer::LagrangianLayer;
use crate::linalg;
use crate::model::{Model, ModelConfig};
use crate::prior::{lower_indices, MassMatrixConfig, PriorConfig};
use candle_core::DType;
use std::path::Path;
use std::sync::Arc;

/// Floating-point types the predictor runs in (f64 and f32).
pub trait Real:
    Copy
    + Send
    + Sync
    + PartialOrd
    + std::fmt::Debug
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::AddAssign
    + std::ops::SubAssign
    + 'static
{
    const ZERO: Self;
    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
    fn sqrt(self) -> Self;
    fn is_finite(self) -> bool;
    /// self * a + b; a single instruction only where FMA is enabled (the AVX2 kernel).
    fn mul_add(self, a: Self, b: Self) -> Self;
}

/// `Real` for a primitive float; the conversions are `as` casts.
macro_rules! impl_real {
    ($t:ty) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            #[inline(always)]
            fn from_f64(v: f64) -> Self {
                v as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline(always)]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline(always)]
            fn mul_add(self, a: Self, b: Self) -> Self {
                <$t>::mul_add(self, a, b)
            }
        }
    };
}

impl_real!(f64);
impl_real!(f32);

/// Output columns are padded to a multiple of this, so the kernel has no column tail.
const LANES: usize = 8;

fn padded(n: usize) -> usize {
    n.div_ceil(LANES) * LANES
}

/// One layer's weights, shared between clones.
#[derive(Clone, Debug)]
struct Layer<T> {
    /// W^T, (inputs, stride) row-major, columns past `outputs` zero.
    wt: Arc<[T]>,
    b: Option<Arc<[T]>>,
    act: Activation,
    shift: f64,
    inputs: usize,
    outputs: usize,
    /// Row stride of the layer's output buffer: `outputs` padded to LANES.
    stride: usize,
}

impl<T: Real> Layer<T> {
    fn from_candle(l: &LagrangianLayer) -> Result<Self> {
        let host = |t: &candle_core::Tensor| -> Result<Vec<f64>> {
            Ok(t.flatten_all()?.to_dtype(DType::F64)?.to_vec1()?)
        };
        let (inputs, outputs) = (l.inputs(), l.outputs());
        let stride = padded(outputs);
        let w = host(l.weight())?;
        let mut wt = vec![T::ZERO; inputs * stride];
        for i in 0..outputs {
            for j in 0..inputs {
                wt[j * stride + i] = T::from_f64(w[i * inputs + j]);
            }
        }
        let b = l
            .bias()
            .map(|b| Ok::<_, Error>(host(b)?.into_iter().map(T::from_f64).collect()))
            .transpose()?;
        Ok(Self {
            wt: wt.into(),
            b,
            act: l.activation(),
            shift: l.shift(),
            inputs,
            outputs,
            stride,
        })
    }

    /// Y = X W^T for `rows` rows of X (row stride `x_stride`), then the activation on row 0
    /// and its derivative times rows 1.. (thesis eq. 3.11). Y has row stride `self.stride`.
    /// `va`, `vd` are f64 workspaces of at least `outputs` entries.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn apply(
        &self,
        x: &[T],
        x_stride: usize,
        rows: usize,
        y: &mut [T],
        kernel: Kernel,
        va: &mut [f64],
        vd: &mut [f64],
    ) {
        kernel.affine_rows(x, x_stride, rows, self.inputs, &self.wt, self.stride, y);
        self.finish(None, rows, y, kernel, va, vd);
    }

    /// Bias, shift and activation of row 0 and the derivative times rows 1.., from the
    /// pre-activations in `pre` = (buffer, row stride, first column) or, without it, in
    /// place in `y` (row stride `self.stride`).
    #[inline(always)]
    fn finish(
        &self,
        pre: Option<(&[T], usize, usize)>,
        rows: usize,
        y: &mut [T],
        kernel: Kernel,
        va: &mut [f64],
        vd: &mut [f64],
    ) {
        let (st, out) = (self.stride, self.outputs);
        let at = |y: &[T], r: usize, i: usize| match pre {
            Some((p, ps, c0)) => p[r * ps + c0 + i],
            None => y[r * st + i],
        };
        let (va, vd) = (&mut va[..out], &mut vd[..out]);
        for i in 0..out {
            va[i] =
                at(y, 0, i).to_f64() + self.shift + self.b.as_ref().map_or(0.0, |b| b[i].to_f64());
        }
        let linear = matches!(self.act, Activation::Linear);
        match self.act {
            Activation::Linear => {}
            Activation::Softplus { beta } => kernel.softplus(beta, va, vd),
            act => {
                for (a, d) in va.iter_mut().zip(vd.iter_mut()) {
                    (*a, *d) = act.eval_scalar(*a);
                }
            }
        }
        for i in 0..out {
            y[i] = T::from_f64(va[i]);
        }
        for r in 1..rows {
            for i in 0..out {
                let v = at(y, r, i);
                y[r * st + i] = if linear { v } else { v * T::from_f64(vd[i]) };
            }
        }
    }
}

/// The heads that read the same trunk as one product: their W^T side by side, so one pass
/// of the kernel serves all of them; each head then finishes its own columns.
#[derive(Clone, Debug)]
struct FusedHeads<T> {
    /// Concatenated W^T, (inputs, stride).
    wt: Arc<[T]>,
    inputs: usize,
    stride: usize,
    /// (head index, first column) of each fused head.
    parts: Vec<(usize, usize)>,
}

impl<T: Real> FusedHeads<T> {
    fn new(heads: &[Layer<T>], which: &[usize]) -> Option<Self> {
        let first = heads.get(*which.first()?)?;
        let inputs = first.inputs;
        let total: usize = which.iter().map(|&h| heads[h].outputs).sum();
        let stride = padded(total);
        let mut wt = vec![T::ZERO; inputs * stride];
        let mut parts = Vec::new();
        let mut col = 0;
        for &h in which {
            let l = &heads[h];
            for j in 0..inputs {
                for i in 0..l.outputs {
                    wt[j * stride + col + i] = l.wt[j * l.stride + i];
                }
            }
            parts.push((h, col));
            col += l.outputs;
        }
        Some(Self {
            wt: wt.into(),
            inputs,
            stride,
            parts,
        })
    }
}

/// The matrix kernel, chosen once at construction for the CPU it runs on.
#[derive(Clone, Copy, Debug)]
enum Kernel {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Kernel {
    /// SoftPlus and its derivative over a slice (see [`crate::fastmath::softplus_slice`]).
    #[inline(always)]
    fn softplus(self, beta: f64, x: &mut [f64], d: &mut [f64]) {
        match self {
            Kernel::Portable => crate::fastmath::softplus_slice::<false>(beta, x, d),
            // SAFETY: Avx2 is only chosen after the features were detected.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe { softplus_avx2(beta, x, d) },
        }
    }

    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            return Kernel::Avx2;
        }
        Kernel::Portable
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn affine_rows<T: Real>(
        self,
        x: &[T],
        x_stride: usize,
        rows: usize,
        inp: usize,
        wt: &[T],
        stride: usize,
        y: &mut [T],
    ) {
        match self {
            Kernel::Portable => affine_rows::<T, false>(x, x_stride, rows, inp, wt, stride, y),
            // SAFETY: Avx2 is only chosen after is_x86_feature_detected!("avx2").
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe { affine_rows_avx2(x, x_stride, rows, inp, wt, stride, y) },
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn softplus_avx2(beta: f64, x: &mut [f64], d: &mut [f64]) {
    crate::fastmath::softplus_slice::<true>(beta, x, d)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn affine_rows_avx2<T: Real>(
    x: &[T],
    x_stride: usize,
    rows: usize,
    inp: usize,
    wt: &[T],
    stride: usize,
    y: &mut [T],
) {
    affine_rows::<T, true>(x, x_stride, rows, inp, wt, stride, y)
}

/// An R x LANES tile of Y kept in registers over the whole input dimension:
/// acc[r][l] += x[r][j] * wt[j][c + l]. Each weight load serves R rows; each lane sum is
/// independent, so the compiler vectorises across lanes without reassociating sums.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn tile<T: Real, const R: usize, const FMA: bool>(
    x: &[T],
    x_stride: usize,
    r0: usize,
    inp: usize,
    wt: &[T],
    stride: usize,
    c: usize,
    y: &mut [T],
) {
    let mut acc = [[T::ZERO; LANES]; R];
    for j in 0..inp {
        let w: &[T; LANES] = wt[j * stride + c..j * stride + c + LANES]
            .try_into()
            .expect("padded stride");
        for (r, a) in acc.iter_mut().enumerate() {
            let xv = x[(r0 + r) * x_stride + j];
            for l in 0..LANES {
                a[l] = if FMA {
                    xv.mul_add(w[l], a[l])
                } else {
                    a[l] + xv * w[l]
                };
            }
        }
    }
    for (r, a) in acc.iter().enumerate() {
        y[(r0 + r) * stride + c..(r0 + r) * stride + c + LANES].copy_from_slice(a);
    }
}

/// Y = X W^T: y[r * stride + i] = sum_j x[r * x_stride + j] wt[j * stride + i].
#[inline(always)]
fn affine_rows<T: Real, const FMA: bool>(
    x: &[T],
    x_stride: usize,
    rows: usize,
    inp: usize,
    wt: &[T],
    stride: usize,
    y: &mut [T],
) {
    for c in (0..stride).step_by(LANES) {
        let mut r = 0;
        while r + 4 <= rows {
            tile::<T, 4, FMA>(x, x_stride, r, inp, wt, stride, c, y);
            r += 4;
        }
        match rows - r {
            3 => tile::<T, 3, FMA>(x, x_stride, r, inp, wt, stride, c, y),
            2 => tile::<T, 2, FMA>(x, x_stride, r, inp, wt, stride, c, y),
            1 => tile::<T, 1, FMA>(x, x_stride, r, inp, wt, stride, c, y),
            _ => {}
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Gravity {
    /// g is the value of head 2 (thesis prior).
    Head,
    /// g = dV/dq from the Jacobian of the scalar head 2 (energy prior).
    Potential,
}

#[derive(Clone, Debug)]
enum Net<T> {
    Delan {
        features: Features,
        trunk: Vec<Layer<T>>,
        /// The gravity head's own trunk, where configured.
        trunk2: Option<Vec<Layer<T>>>,
        /// Per head: reads trunk2.
        own_trunk: [bool; 3],
        /// l_d, l_o, then g or V.
        heads: Box<[Layer<T>; 3]>,
        /// The heads on the shared trunk, fused into one product.
        fused: Option<FusedHeads<T>>,
        gravity: Gravity,
        mass: MassMatrixConfig,
        /// (row, column) of each entry of l = [l_d, l_o].
        entries: Arc<[(usize, usize)]>,
    },
    Ffnn {
        layers: Vec<Layer<T>>,
    },
}

/// Preallocated workspace.
#[derive(Clone, Debug)]
struct Scratch<T> {
    /// Ping-pong layer buffers, (n + 1) x max width.
    a: Vec<T>,
    b: Vec<T>,
    /// Pre-activations of the fused heads, (n + 1) x fused stride.
    hf: Vec<T>,
    /// The second trunk's ping-pong buffers (empty without one).
    a2: Vec<T>,
    b2: Vec<T>,
    /// Head outputs: value row then n Jacobian rows each.
    ld: Vec<T>,
    lo: Vec<T>,
    gv: Vec<T>,
    /// L entries (l vector), dL/dt entries, z_e = qd_r u_c, vectors of n.
    l: Vec<T>,
    dldt: Vec<T>,
    z: Vec<T>,
    u: Vec<T>,
    v: Vec<T>,
    w: Vec<T>,
    /// n x n matrices in f64 for the factorisation.
    h: Vec<f64>,
    chol: Vec<f64>,
    rhs: Vec<f64>,
    zero: Vec<T>,
    /// Feature evaluation in f64: q, features, their Jacobian.
    fq: Vec<f64>,
    fx: Vec<f64>,
    fj: Vec<f64>,
    /// Coriolis and gravity of one sample.
    c: Vec<T>,
    g: Vec<T>,
    /// Activation workspace: pre-activations in, values out; derivatives.
    va: Vec<f64>,
    vd: Vec<f64>,
}

/// Torque components of one sample, written by [`Predictor::decompose`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Components<T> {
    pub inertial: Vec<T>,
    pub coriolis: Vec<T>,
    pub gravity: Vec<T>,
}

/// A trained model as flat weights plus a workspace: `Send`, cheap to clone (weights are
/// shared, the workspace is copied), allocation-free after construction.
#[derive(Clone, Debug)]
pub struct Predictor<T: Real = f64> {
    n: usize,
    net: Net<T>,
    kernel: Kernel,
    s: Scratch<T>,
}

/// An output (or input) slice must hold exactly `n` values.
fn check_len(name: &'static str, len: usize, n: usize) -> Result<()> {
    if len != n {
        return Err(Error::Length {
            name,
            expected: n,
            got: len,
        });
    }
    Ok(())
}

/// An input slice must hold exactly `n` finite values.
fn check<T: Real>(name: &'static str, v: &[T], n: usize) -> Result<()> {
    check_len(name, v.len(), n)?;
    if let Some(index) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::NonFinite { name, index });
    }
    Ok(())
}

impl<T: Real> Predictor<T> {
    /// Compiles a candle model (DeLaN with a built-in prior, or the FF-NN).
    pub fn new(model: &Model) -> Result<Self> {
        let config = model.config().ok_or_else(|| {
            Error::Config("the predictor supports the built-in priors only".into())
        })?;
        let n = config.network().n_dof;
        let (net, max_width) = match (model, config) {
            (
                Model::Delan(d),
                ModelConfig::Delan {
                    features, prior, ..
                },
            ) => {
                let trunk: Vec<Layer<T>> = d
                    .trunk()
                    .iter()
                    .map(Layer::from_candle)
                    .collect::<Result<_>>()?;
                let trunk2: Option<Vec<Layer<T>>> = d
                    .own_trunk()
                    .map(|t| t.iter().map(Layer::from_candle).collect::<Result<_>>())
                    .transpose()?;
                let hl = d.head_layers();
                let own = d.head_reads_own_trunk();
                if hl.len() != 3 || own.len() != 3 {
                    return Err(Error::Config("expected three prior heads".into()));
                }
                let own_trunk = [own[0], own[1], own[2]];
                let shared_heads: Vec<usize> = (0..3).filter(|&h| !own_trunk[h]).collect();
                if hl.len() != 3 {
                    return Err(Error::Config("expected three prior heads".into()));
                }
                let heads = Box::new([
                    Layer::from_candle(&hl[0])?,
                    Layer::from_candle(&hl[1])?,
                    Layer::from_candle(&hl[2])?,
                ]);
                let (gravity, mass) = match prior {
                    PriorConfig::Thesis(m) => (Gravity::Head, m),
                    PriorConfig::Energy(m) => (Gravity::Potential, m),
                };
                let entries: Arc<[(usize, usize)]> =
                    (0..n).map(|i| (i, i)).chain(lower_indices(n)).collect();
                let width = trunk
                    .iter()
                    .map(|l| l.outputs)
                    .chain([features.width(n)])
                    .max()
                    .unwrap_or(0);
                (
                    Net::Delan {
                        features,
                        trunk,
                        trunk2,
                        own_trunk,
                        fused: FusedHeads::new(&heads[..], &shared_heads),
                        heads,
                        gravity,
                        mass,
                        entries,
                    },
                    width,
                )
            }
            (Model::Ffnn(f), ModelConfig::Ffnn { .. }) => {
                let layers: Vec<Layer<T>> = f
                    .layers()
                    .iter()
                    .map(Layer::from_candle)
                    .collect::<Result<_>>()?;
                let width = layers
                    .iter()
                    .map(|l| l.outputs)
                    .chain([3 * n])
                    .max()
                    .unwrap_or(0);
                (Net::Ffnn { layers }, width)
            }
            _ => return Err(Error::Config("model and configuration disagree".into())),
        };
        let m = n * (n + 1) / 2;
        let rows = n + 1;
        let second = usize::from(matches!(
            &net,
            Net::Delan {
                trunk2: Some(_),
                ..
            }
        ));
        let fused_stride = match &net {
            Net::Delan { fused: Some(f), .. } => f.stride,
            _ => 0,
        };
        let s = Scratch {
            a: vec![T::ZERO; rows * padded(max_width)],
            b: vec![T::ZERO; rows * padded(max_width)],
            hf: vec![T::ZERO; rows * fused_stride],
            a2: vec![T::ZERO; rows * padded(max_width) * second],
            b2: vec![T::ZERO; rows * padded(max_width) * second],
            ld: vec![T::ZERO; rows * padded(n)],
            lo: vec![T::ZERO; rows * padded(m)],
            gv: vec![T::ZERO; rows * padded(n)],
            l: vec![T::ZERO; m],
            dldt: vec![T::ZERO; m],
            z: vec![T::ZERO; m],
            u: vec![T::ZERO; n],
            v: vec![T::ZERO; n],
            w: vec![T::ZERO; n],
            h: vec![0.0; n * n],
            chol: vec![0.0; n * n],
            rhs: vec![0.0; n],
            zero: vec![T::ZERO; n],
            fq: vec![0.0; n],
            fx: vec![0.0; 2 * n],
            fj: vec![0.0; 2 * n * n],
            c: vec![T::ZERO; n],
            g: vec![T::ZERO; n],
            va: vec![0.0; max_width.max(m).max(n)],
            vd: vec![0.0; max_width.max(m).max(n)],
        };
        Ok(Self {
            n,
            net,
            kernel: Kernel::detect(),
            s,
        })
    }

    /// Loads a checkpoint directory and compiles it.
    pub fn from_checkpoint(dir: impl AsRef<Path>) -> Result<Self> {
        Self::new(&checkpoint::load(dir)?.model)
    }

    /// Degrees of freedom.
    pub fn n_dof(&self) -> usize {
        self.n
    }

    /// True for DeLaN (forward dynamics, mass matrix and energy available).
    pub fn is_lagrangian(&self) -> bool {
        matches!(self.net, Net::Delan { .. })
    }

    /// Runs features and trunk and heads for q; leaves head outputs in the scratch.
    #[inline]
    fn delan_heads(&mut self, q: &[T]) {
        let Net::Delan {
            features,
            trunk,
            trunk2,
            own_trunk,
            heads,
            fused,
            ..
        } = &self.net
        else {
            unreachable!("delan only")
        };
        let n = self.n;
        let rows = n + 1;
        let s = &mut self.s;
        // Row 0: features; rows 1..: their Jacobian rows, one per q direction.
        let fw = features.width(n);
        for k in 0..n {
            s.fq[k] = q[k].to_f64();
        }
        features.eval_scalar(&s.fq, &mut s.fx[..fw], &mut s.fj[..n * fw]);
        for j in 0..fw {
            s.a[j] = T::from_f64(s.fx[j]);
        }
        for k in 0..n * fw {
            s.a[fw + k] = T::from_f64(s.fj[k]);
        }
        if trunk2.is_some() {
            s.a2[..rows * fw].copy_from_slice(&s.a[..rows * fw]);
        }
        let (va, vd) = (&mut s.va, &mut s.vd);
        let kernel = self.kernel;
        // Runs a trunk over ping-pong buffers; returns which buffer holds the output.
        let run = |layers: &[Layer<T>],
                   a: &mut Vec<T>,
                   b: &mut Vec<T>,
                   va: &mut [f64],
                   vd: &mut [f64]| {
            let (mut in_a, mut x_stride) = (true, fw);
            for layer in layers {
                if in_a {
                    layer.apply(a, x_stride, rows, b, kernel, va, vd);
                } else {
                    layer.apply(b, x_stride, rows, a, kernel, va, vd);
                }
                in_a = !in_a;
                x_stride = layer.stride;
            }
            (in_a, x_stride)
        };
        let (in_a, stride) = run(trunk, &mut s.a, &mut s.b, va, vd);
        let shared: &[T] = if in_a { &s.a } else { &s.b };
        let own: (&[T], usize) = match trunk2 {
            Some(t2) => {
                let (in_a2, st2) = run(t2, &mut s.a2, &mut s.b2, va, vd);
                (if in_a2 { &s.a2 } else { &s.b2 }, st2)
            }
            None => (shared, stride),
        };
        if let Some(f) = fused {
            kernel.affine_rows(shared, stride, rows, f.inputs, &f.wt, f.stride, &mut s.hf);
        }
        let input = |h: usize| if own_trunk[h] { own } else { (shared, stride) };
        for (h, out) in [&mut s.ld, &mut s.lo, &mut s.gv].into_iter().enumerate() {
            match fused
                .as_ref()
                .and_then(|f| f.parts.iter().find(|p| p.0 == h).map(|p| (f, p.1)))
            {
                Some((f, col)) => {
                    heads[h].finish(Some((&s.hf, f.stride, col)), rows, out, kernel, va, vd)
                }
                None => {
                    let (x, st) = input(h);
                    heads[h].apply(x, st, rows, out, kernel, va, vd);
                }
            }
        }
    }

    /// Assembles l (the entries of L, diagonal then strictly lower) into the scratch.
    #[inline]
    fn assemble_l(&mut self) {
        let Net::Delan { mass, .. } = &self.net else {
            unreachable!("delan only")
        };
        let n = self.n;
        let off = T::from_f64(mass.diag_offset);
        for i in 0..n {
            self.s.l[i] = self.s.ld[i] + off;
        }
        let m = n * (n - 1) / 2;
        self.s.l[n..n + m].copy_from_slice(&self.s.lo[..m]);
    }

    /// d l_e / d q_k.
    #[inline(always)]
    fn dl(&self, k: usize, e: usize) -> T {
        let n = self.n;
        if e < n {
            self.s.ld[(k + 1) * padded(n) + e]
        } else {
            let m = n * (n - 1) / 2;
            self.s.lo[(k + 1) * padded(m) + e - n]
        }
    }

    /// Writes inertial (if qdd given), Coriolis and gravity torques. Needs delan_heads and
    /// assemble_l first.
    #[inline]
    fn delan_terms(
        &mut self,
        qd: &[T],
        qdd: Option<&[T]>,
        inertial: &mut [T],
        coriolis: &mut [T],
        gravity: &mut [T],
    ) {
        let Net::Delan {
            gravity: gkind,
            mass,
            entries,
            ..
        } = &self.net
        else {
            unreachable!("delan only")
        };
        let n = self.n;
        let me = n * (n + 1) / 2;
        // u = L^T qd.
        for c in 0..n {
            self.s.u[c] = T::ZERO;
        }
        for (e, &(r, c)) in entries.iter().enumerate() {
            self.s.u[c] += self.s.l[e] * qd[r];
        }
        // dL/dt entries and z_e = qd_r u_c.
        for (e, &(r, c)) in entries.iter().enumerate() {
            let mut acc = T::ZERO;
            for (k, qdk) in qd.iter().enumerate() {
                acc += self.dl(k, e) * *qdk;
            }
            self.s.dldt[e] = acc;
            self.s.z[e] = qd[r] * self.s.u[c];
        }
        // v = dL/dt^T qd, then c = L v + dL/dt u - quad.
        for c in 0..n {
            self.s.v[c] = T::ZERO;
            coriolis[c] = T::ZERO;
        }
        for (e, &(r, c)) in entries.iter().enumerate() {
            self.s.v[c] += self.s.dldt[e] * qd[r];
        }
        for (e, &(r, c)) in entries.iter().enumerate() {
            coriolis[r] += self.s.l[e] * self.s.v[c] + self.s.dldt[e] * self.s.u[c];
        }
        for (k, ck) in coriolis.iter_mut().enumerate() {
            let mut quad = T::ZERO;
            for e in 0..me {
                quad += self.dl(k, e) * self.s.z[e];
            }
            *ck -= quad;
        }
        // H qdd = L (L^T qdd) + eps qdd.
        if let Some(qdd) = qdd {
            for c in 0..n {
                self.s.w[c] = T::ZERO;
                inertial[c] = T::from_f64(mass.eps) * qdd[c];
            }
            for (e, &(r, c)) in entries.iter().enumerate() {
                self.s.w[c] += self.s.l[e] * qdd[r];
            }
            for (e, &(r, c)) in entries.iter().enumerate() {
                inertial[r] += self.s.l[e] * self.s.w[c];
            }
        }
        match gkind {
            Gravity::Head => gravity.copy_from_slice(&self.s.gv[..n]),
            Gravity::Potential => {
                // V has one output: its Jacobian row k sits at row k + 1 of a LANES stride.
                for (k, g) in gravity.iter_mut().enumerate() {
                    *g = self.s.gv[(k + 1) * LANES];
                }
            }
        }
    }

    fn ffnn(&mut self, q: &[T], qd: &[T], qdd: &[T], tau: &mut [T]) {
        let Net::Ffnn { layers } = &self.net else {
            unreachable!("ffnn only")
        };
        let n = self.n;
        let s = &mut self.s;
        s.a[..n].copy_from_slice(q);
        s.a[n..2 * n].copy_from_slice(qd);
        s.a[2 * n..3 * n].copy_from_slice(qdd);
        let (mut src, mut dst) = (&mut s.a, &mut s.b);
        let mut x_stride = 3 * n;
        let (va, vd) = (&mut s.va, &mut s.vd);
        for layer in layers {
            layer.apply(src, x_stride, 1, dst, self.kernel, va, vd);
            x_stride = layer.stride;
            std::mem::swap(&mut src, &mut dst);
        }
        tau.copy_from_slice(&src[..n]);
    }

    /// Inverse dynamics tau = f^-1(q, qd, qdd). Errors on wrong lengths or non-finite input.
    pub fn inverse(&mut self, q: &[T], qd: &[T], qdd: &[T], tau: &mut [T]) -> Result<()> {
        let n = self.n;
        check("q", q, n)?;
        check("qd", qd, n)?;
        check("qdd", qdd, n)?;
        check_len("tau", tau.len(), n)?;
        if !self.is_lagrangian() {
            self.ffnn(q, qd, qdd, tau);
            return Ok(());
        }
        self.delan_heads(q);
        self.assemble_l();
        // Inertial torque lands in tau; c and g in the workspace (taken, not reallocated).
        let (mut c, mut g) = (std::mem::take(&mut self.s.c), std::mem::take(&mut self.s.g));
        self.delan_terms(qd, Some(qdd), tau, &mut c, &mut g);
        for i in 0..n {
            tau[i] = tau[i] + c[i] + g[i];
        }
        (self.s.c, self.s.g) = (c, g);
        Ok(())
    }

    /// The decomposition H qdd, c, g (for the FF-NN by the public code's three
    /// evaluations: g = f(q,0,0), c = f(q,qd,0) - g, H qdd = f(q,0,qdd) - g).
    pub fn decompose(
        &mut self,
        q: &[T],
        qd: &[T],
        qdd: &[T],
        out: &mut Components<T>,
    ) -> Result<()> {
        let n = self.n;
        check("q", q, n)?;
        check("qd", qd, n)?;
        check("qdd", qdd, n)?;
        for v in [&out.inertial, &out.coriolis, &out.gravity] {
            check_len("components", v.len(), n)?;
        }
        if self.is_lagrangian() {
            self.delan_heads(q);
            self.assemble_l();
            self.delan_terms(
                qd,
                Some(qdd),
                &mut out.inertial,
                &mut out.coriolis,
                &mut out.gravity,
            );
        } else {
            let zero = std::mem::take(&mut self.s.zero);
            self.ffnn(q, &zero, &zero, &mut out.gravity);
            self.ffnn(q, qd, &zero, &mut out.coriolis);
            self.ffnn(q, &zero, qdd, &mut out.inertial);
            for i in 0..n {
                out.coriolis[i] -= out.gravity[i];
                out.inertial[i] -= out.gravity[i];
            }
            self.s.zero = zero;
        }
        Ok(())
    }

    fn require_lagrangian(&self) -> Result<()> {
        if self.is_lagrangian() {
            Ok(())
        } else {
            Err(Error::Config(
                "the FF-NN has no mass matrix or forward model".into(),
            ))
        }
    }

    /// The dense lower-triangular L (n x n row-major, f64) into the `chol` workspace.
    fn dense_l(&mut self) {
        let Net::Delan { entries, .. } = &self.net else {
            unreachable!("delan only")
        };
        let n = self.n;
        self.s.chol.iter_mut().for_each(|v| *v = 0.0);
        for (e, &(r, c)) in entries.iter().enumerate() {
            self.s.chol[r * n + c] = self.s.l[e].to_f64();
        }
    }

    /// H = L L^T + eps I into `h` (n x n row-major, f64 workspace).
    fn fill_mass_matrix(&mut self) {
        let Net::Delan { mass, .. } = &self.net else {
            unreachable!("delan only")
        };
        let n = self.n;
        let eps = mass.eps;
        // Dense L in chol as scratch, then H = L L^T.
        self.dense_l();
        let l_dense = &self.s.chol;
        for i in 0..n {
            for j in 0..=i {
                let mut acc = 0.0;
                for k in 0..=j {
                    acc += l_dense[i * n + k] * l_dense[j * n + k];
                }
                if i == j {
                    acc += eps;
                }
                self.s.h[i * n + j] = acc;
                self.s.h[j * n + i] = acc;
            }
        }
    }

    /// The mass matrix H(q) into `h` (n x n, row-major).
    pub fn mass_matrix(&mut self, q: &[T], h: &mut [T]) -> Result<()> {
        self.require_lagrangian()?;
        let n = self.n;
        check("q", q, n)?;
        check_len("h", h.len(), n * n)?;
        self.delan_heads(q);
        self.assemble_l();
        self.fill_mass_matrix();
        for (d, s) in h.iter_mut().zip(&self.s.h) {
            *d = T::from_f64(*s);
        }
        Ok(())
    }

    /// Forward dynamics qdd = H^-1 (tau - c - g): two triangular solves with the Cholesky
    /// factor of H (the network's own L when eps = 0, else H is factored).
    pub fn forward(&mut self, q: &[T], qd: &[T], tau: &[T], qdd: &mut [T]) -> Result<()> {
        self.require_lagrangian()?;
        let n = self.n;
        check("q", q, n)?;
        check("qd", qd, n)?;
        check("tau", tau, n)?;
        check_len("qdd", qdd.len(), n)?;
        self.delan_heads(q);
        self.assemble_l();
        let (mut c, mut g) = (std::mem::take(&mut self.s.c), std::mem::take(&mut self.s.g));
        self.delan_terms(qd, None, qdd, &mut c, &mut g);
        for i in 0..n {
            self.s.rhs[i] = (tau[i] - c[i] - g[i]).to_f64();
        }
        (self.s.c, self.s.g) = (c, g);
        let Net::Delan { mass, .. } = &self.net else {
            unreachable!("checked")
        };
        if mass.eps == 0.0 {
            self.dense_l();
        } else {
            self.fill_mass_matrix();
            linalg::cholesky(&self.s.h, &mut self.s.chol, n).map_err(Error::Config)?;
        }
        linalg::cholesky_solve(&self.s.chol, &mut self.s.rhs, n);
        for i in 0..n {
            qdd[i] = T::from_f64(self.s.rhs[i]);
        }
        Ok(())
    }

    /// Kinetic energy T = 1/2 qd^T H qd and, for the energy prior, the potential V(q).
    pub fn energy(&mut self, q: &[T], qd: &[T]) -> Result<(T, Option<T>)> {
        self.require_lagrangian()?;
        let n = self.n;
        check("q", q, n)?;
        check("qd", qd, n)?;
        self.delan_heads(q);
        self.assemble_l();
        let Net::Delan {
            mass,
            gravity,
            entries,
            ..
        } = &self.net
        else {
            unreachable!("checked")
        };
        // T = 1/2 (|L^T qd|^2 + eps |qd|^2).
        let u = &mut self.s.rhs;
        u.iter_mut().for_each(|v| *v = 0.0);
        for (e, &(r, c)) in entries.iter().enumerate() {
            u[c] += self.s.l[e].to_f64() * qd[r].to_f64();
        }
        let t: f64 = 0.5
            * (u.iter().map(|v| v * v).sum::<f64>()
                + mass.eps * qd.iter().map(|v| v.to_f64().powi(2)).sum::<f64>());
        let v = (*gravity == Gravity::Potential).then(|| self.s.gv[0]);
        Ok((T::from_f64(t), v))
    }
}
