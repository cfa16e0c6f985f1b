//! The real-time predictor: a trained model compiled into flat, preallocated buffers that
//! answer single-sample queries in microseconds, with no allocation, lock or autograd graph.
//!
//! Every layer evaluates its value and its Jacobian rows together as one small product
//! `Y = X W^T` with X = [h; dh/dq_1; ...; dh/dq_n] ((n + 1) rows), then
//! `h' = g(Y_0 + b)` and `dh'/dq_k = g'(Y_0 + b) * Y_k` (thesis eq. 3.11). A prior's
//! second-order network carries its Hessian rows the same way (rows
//! d2h/dqd_r dx_k = g''(a) da_r da_k + g'(a) d2a_rk). The prior turns the head and network
//! outputs into torques through its compiled path ([`crate::prior::ScalarPrior`]); the
//! mass-matrix priors use only the lower-triangular entries of L and dL/dq_k:
//!
//! ```text
//! u = L^T qd,  dL/dt = sum_k qd_k dL/dq_k,  c = L (dL/dt^T qd) + dL/dt u - [qd^T dL/dq_k u]_k
//! H qdd = L (L^T qdd) + eps qdd,  qdd = H^-1 (tau - c - g - tau_nc) by two triangular solves
//! ```
//!
//! A prior without a compiled path is evaluated through its candle code at batch 1 instead:
//! exact, but allocating, so such a predictor reports [`Predictor::is_realtime`] false.
// Index loops over several equally long arrays read more plainly than zipped iterators here.
#![allow(clippy::needless_range_loop)]

use crate::cpu::linalg;
use crate::error::{Error, Result};
use crate::io::checkpoint;
use crate::model::{InverseDynamics, Model};
use crate::nn::activation::Activation;
use crate::nn::features::Features;
use crate::nn::layer::LagrangianLayer;
use crate::prior::{
    HeadView, NetView, NetworkInput, Properties, Registry, ScalarForces, ScalarInput, ScalarPrior,
};
use candle_core::{DType, Tensor};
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
    /// `v` in this type, or 0 where |v| is below its smallest normal (f64 2.2e-308, f32
    /// 1.2e-38): the optimiser's flush (`optim`), which the predictor applies to weights.
    fn from_f64_flushed(v: f64) -> Self;
    /// self * a + b; a single instruction only where FMA is enabled (the AVX2 kernel).
    fn mul_add(self, a: Self, b: Self) -> Self;
    /// The slice as f64, where `Self` is f64 (no copy on the f64 path).
    fn as_f64(s: &[Self]) -> Option<&[f64]>;
    /// The mutable slice as f64, where `Self` is f64.
    fn as_f64_mut(s: &mut [Self]) -> Option<&mut [f64]>;
}

/// `Real` for a primitive float; the conversions are `as` casts. `$f64` is the slice `$s`
/// as f64 (the identity for f64, `None` otherwise); `$flushed` the optimiser's flush into `$t`.
macro_rules! impl_real {
    ($t:ty, $flushed:path, $s:ident => $f64:expr) => {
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
            fn from_f64_flushed(v: f64) -> Self {
                $flushed(v)
            }
            #[inline(always)]
            fn mul_add(self, a: Self, b: Self) -> Self {
                <$t>::mul_add(self, a, b)
            }
            #[inline(always)]
            fn as_f64($s: &[Self]) -> Option<&[f64]> {
                $f64
            }
            #[inline(always)]
            fn as_f64_mut($s: &mut [Self]) -> Option<&mut [f64]> {
                $f64
            }
        }
    };
}

impl_real!(f64, crate::train::optim::flush_subnormal, s => Some(s));
impl_real!(f32, crate::train::optim::to_f32_flushed, _s => None);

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
        // Subnormal weights go to zero (`Real::from_f64_flushed`): one costs a microcode
        // assist in every multiply it enters (an order of magnitude on a gemm, see `optim`).
        // Training flushes them since 6ac12bc, but a checkpoint trained before, or an f64
        // weight below f32's smallest normal run in f32, still carries them; zero is their
        // limit, their products round away in the sums they enter.
        let mut wt = vec![T::ZERO; inputs * stride];
        for i in 0..outputs {
            for j in 0..inputs {
                wt[j * stride + i] = T::from_f64_flushed(w[i * inputs + j]);
            }
        }
        let b = l
            .bias()
            .map(|b| Ok::<_, Error>(host(b)?.into_iter().map(T::from_f64_flushed).collect()))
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
    /// AVX-512F (f64 products in 8-wide registers, 32 of them); only where the compiler
    /// has the AVX-512 intrinsics ([`avx512::available`]).
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Kernel {
    /// SoftPlus and its derivative over a slice (see [`crate::cpu::fastmath::softplus_slice`]).
    #[inline(always)]
    fn softplus(self, beta: f64, x: &mut [f64], d: &mut [f64]) {
        match self {
            Kernel::Portable => crate::cpu::fastmath::softplus_slice::<false>(beta, x, d),
            // SAFETY: Avx2 is only chosen after the features were detected.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe { softplus_avx2(beta, x, d) },
            // SAFETY: Avx512 is only chosen after avx512::available().
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => unsafe { avx512::softplus(beta, x, d) },
        }
    }

    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if avx512::available() {
                return Kernel::Avx512;
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                return Kernel::Avx2;
            }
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
            Kernel::Avx2 => match (T::as_f64(x), T::as_f64(wt), T::as_f64_mut(y)) {
                // SAFETY: Avx2 is only chosen after the features were detected.
                (Some(x), Some(wt), Some(y)) => unsafe {
                    avx2::affine_rows(x, x_stride, rows, inp, wt, stride, y)
                },
                // SAFETY: as above.
                _ => unsafe { affine_rows_avx2(x, x_stride, rows, inp, wt, stride, y) },
            },
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => match (T::as_f64(x), T::as_f64(wt), T::as_f64_mut(y)) {
                // SAFETY: Avx512 is only chosen after avx512::available().
                (Some(x), Some(wt), Some(y)) => unsafe {
                    avx512::affine_rows(x, x_stride, rows, inp, wt, stride, y)
                },
                // f32 keeps the AVX2 kernel (AVX-512 implies AVX2 and FMA).
                _ => unsafe { affine_rows_avx2(x, x_stride, rows, inp, wt, stride, y) },
            },
        }
    }
}

/// Register-tiled Y = X W^T for f64 over one SIMD width: `$lanes` f64 per register of type
/// `$v`. An R x ($lanes C) tile of Y stays in registers over the whole input dimension:
/// acc[r][c] += x[r0 + r][j] * wt[j][col + $lanes c ..]; each lane's sum runs over j in
/// order, as the portable kernel's (the same values up to FMA rounding). Raw pointers, so
/// the inner loop has no bounds checks; the caller asserts the bounds once.
#[cfg(target_arch = "x86_64")]
macro_rules! register_tiles {
    ($v:ty, $lanes:literal, $zero:ident, $load:ident, $set1:ident,
     $fmadd:ident, $store:ident) => {
        #[inline(always)]
        unsafe fn tile<const R: usize, const C: usize>(
            x: *const f64,
            x_stride: usize,
            inp: usize,
            wt: *const f64,
            stride: usize,
            y: *mut f64,
        ) {
            let mut acc: [[$v; C]; R] = [[$zero(); C]; R];
            for j in 0..inp {
                let mut w: [$v; C] = [$zero(); C];
                for (c, wc) in w.iter_mut().enumerate() {
                    *wc = $load(wt.add(j * stride + $lanes * c));
                }
                for (r, ar) in acc.iter_mut().enumerate() {
                    let xv = $set1(*x.add(r * x_stride + j));
                    for c in 0..C {
                        ar[c] = $fmadd(xv, w[c], ar[c]);
                    }
                }
            }
            for (r, ar) in acc.iter().enumerate() {
                for (c, a) in ar.iter().enumerate() {
                    $store(y.add(r * stride + $lanes * c), *a);
                }
            }
        }

        /// One group of R rows: column blocks of $lanes C, then single registers.
        #[inline(always)]
        unsafe fn row_group<const R: usize, const C: usize>(
            x: *const f64,
            x_stride: usize,
            inp: usize,
            wt: *const f64,
            stride: usize,
            y: *mut f64,
        ) {
            let mut col = 0;
            while col + $lanes * C <= stride {
                tile::<R, C>(x, x_stride, inp, wt.add(col), stride, y.add(col));
                col += $lanes * C;
            }
            while col < stride {
                tile::<R, 1>(x, x_stride, inp, wt.add(col), stride, y.add(col));
                col += $lanes;
            }
        }

        /// Checks that every read and write of the tiles stays inside the slices.
        #[inline(always)]
        fn check_bounds(
            x: &[f64],
            x_stride: usize,
            rows: usize,
            inp: usize,
            wt: &[f64],
            stride: usize,
            y: &[f64],
        ) {
            assert!(stride % $lanes == 0);
            assert!(rows == 0 || (rows - 1) * x_stride + inp <= x.len());
            assert!(inp * stride <= wt.len() && rows * stride <= y.len());
        }
    };
}

/// The AVX2/FMA f64 kernel (16 registers): groups of up to 4 rows by 12 columns, 12
/// accumulators, so each weight load serves 4 rows and each broadcast of x three products.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;
    register_tiles!(
        __m256d,
        4,
        _mm256_setzero_pd,
        _mm256_loadu_pd,
        _mm256_set1_pd,
        _mm256_fmadd_pd,
        _mm256_storeu_pd
    );

    /// Y = X W^T (see [`super::affine_rows`]).
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn affine_rows(
        x: &[f64],
        x_stride: usize,
        rows: usize,
        inp: usize,
        wt: &[f64],
        stride: usize,
        y: &mut [f64],
    ) {
        check_bounds(x, x_stride, rows, inp, wt, stride, y);
        let (xp, wp, yp) = (x.as_ptr(), wt.as_ptr(), y.as_mut_ptr());
        let mut r = 0;
        while r < rows {
            let (x0, y0) = (xp.add(r * x_stride), yp.add(r * stride));
            let g = (rows - r).min(4);
            match g {
                4 => row_group::<4, 3>(x0, x_stride, inp, wp, stride, y0),
                3 => row_group::<3, 3>(x0, x_stride, inp, wp, stride, y0),
                2 => row_group::<2, 3>(x0, x_stride, inp, wp, stride, y0),
                _ => row_group::<1, 3>(x0, x_stride, inp, wp, stride, y0),
            }
            r += g;
        }
    }
}

/// The AVX-512F kernels (32 registers). Their intrinsics and target feature are stable
/// from Rust 1.89; an older compiler (the workspace's MSRV is 1.85) builds the stub below,
/// which reports the kernel unavailable, so the AVX2 kernel runs.
#[cfg(target_arch = "x86_64")]
#[rustversion::since(1.89)]
mod avx512 {
    use std::arch::x86_64::*;
    register_tiles!(
        __m512d,
        8,
        _mm512_setzero_pd,
        _mm512_loadu_pd,
        _mm512_set1_pd,
        _mm512_fmadd_pd,
        _mm512_storeu_pd
    );

    /// The CPU has AVX-512F (and AVX2 and FMA, which the f32 path and the shared
    /// SoftPlus loop use).
    pub fn available() -> bool {
        std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma")
    }

    /// SoftPlus and its derivative over a slice, 8 lanes wide.
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub unsafe fn softplus(beta: f64, x: &mut [f64], d: &mut [f64]) {
        crate::cpu::fastmath::softplus_slice::<true>(beta, x, d)
    }

    /// Y = X W^T (see [`super::affine_rows`]) in groups of up to 8 rows: 8 rows by 16
    /// columns are 16 accumulators, so each weight load serves 8 rows and each broadcast
    /// of x two products; groups of up to 4 rows take 32 columns at a time.
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub unsafe fn affine_rows(
        x: &[f64],
        x_stride: usize,
        rows: usize,
        inp: usize,
        wt: &[f64],
        stride: usize,
        y: &mut [f64],
    ) {
        check_bounds(x, x_stride, rows, inp, wt, stride, y);
        let (xp, wp, yp) = (x.as_ptr(), wt.as_ptr(), y.as_mut_ptr());
        let mut r = 0;
        while r < rows {
            let (x0, y0) = (xp.add(r * x_stride), yp.add(r * stride));
            let g = (rows - r).min(8);
            match g {
                8 => row_group::<8, 2>(x0, x_stride, inp, wp, stride, y0),
                7 => row_group::<7, 2>(x0, x_stride, inp, wp, stride, y0),
                6 => row_group::<6, 2>(x0, x_stride, inp, wp, stride, y0),
                5 => row_group::<5, 2>(x0, x_stride, inp, wp, stride, y0),
                4 => row_group::<4, 4>(x0, x_stride, inp, wp, stride, y0),
                3 => row_group::<3, 4>(x0, x_stride, inp, wp, stride, y0),
                2 => row_group::<2, 4>(x0, x_stride, inp, wp, stride, y0),
                _ => row_group::<1, 4>(x0, x_stride, inp, wp, stride, y0),
            }
            r += g;
        }
    }
}

/// The stub of [`avx512`] for compilers before Rust 1.89.
#[cfg(target_arch = "x86_64")]
#[rustversion::before(1.89)]
mod avx512 {
    /// Never: this compiler has no AVX-512 intrinsics.
    pub fn available() -> bool {
        false
    }

    /// Unreachable ([`available`] is false).
    pub unsafe fn softplus(_: f64, _: &mut [f64], _: &mut [f64]) {
        unreachable!("no AVX-512 kernel in this build")
    }

    /// Unreachable ([`available`] is false).
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn affine_rows(
        _: &[f64],
        _: usize,
        _: usize,
        _: usize,
        _: &[f64],
        _: usize,
        _: &mut [f64],
    ) {
        unreachable!("no AVX-512 kernel in this build")
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn softplus_avx2(beta: f64, x: &mut [f64], d: &mut [f64]) {
    crate::cpu::fastmath::softplus_slice::<true>(beta, x, d)
}

/// The generic kernel compiled for AVX2 and FMA (the f32 path).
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

/// Most heads and networks a compiled prior can have (the views live on the stack).
const MAX_HEADS: usize = 8;
const MAX_NETWORKS: usize = 4;

/// One of the prior's networks, compiled.
#[derive(Clone, Debug)]
struct NetC<T> {
    input: NetworkInput,
    features: Features,
    layers: Vec<Layer<T>>,
    /// Carries the Jacobian over x = (q, qd) and the Hessian rows of the qd directions.
    second_order: bool,
    /// Rows of its buffers: 1 (plain) or 1 + 2n + 2n^2 (second order).
    rows: usize,
    /// Largest padded layer width.
    width: usize,
}

/// A DeLaN compiled: trunk, heads, the prior's networks and its compiled terms.
#[derive(Clone, Debug)]
struct DelanNet<T> {
    features: Features,
    trunk: Vec<Layer<T>>,
    /// The heads' own trunk, where configured.
    trunk2: Option<Vec<Layer<T>>>,
    /// Per head: reads trunk2.
    own_trunk: Vec<bool>,
    heads: Vec<Layer<T>>,
    /// The heads on the shared trunk, fused into one product.
    fused: Option<FusedHeads<T>>,
    networks: Vec<NetC<T>>,
    prior: Box<dyn ScalarPrior>,
    props: Properties,
}

#[derive(Clone, Debug)]
enum Net<T> {
    Delan(Box<DelanNet<T>>),
    Ffnn {
        layers: Vec<Layer<T>>,
    },
    /// A prior without a compiled path: its candle code at batch 1 (allocating).
    Fallback(Arc<Model>),
    /// A fitted baseline kind; `x` holds [q, qd, qdd], `y` the torque in f64.
    Baseline {
        model: Box<dyn crate::learners::kinds::Baseline>,
        x: Vec<f64>,
        y: Vec<f64>,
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
    /// Head outputs: value row then n Jacobian rows each, row stride padded(size).
    heads: Vec<Vec<T>>,
    /// The head outputs in f64 (only for T = f32).
    heads64: Vec<Vec<f64>>,
    /// Network ping-pong buffers (rows x width) and outputs in f64.
    na: Vec<T>,
    nb: Vec<T>,
    /// First-layer pre-activations of the Jacobian rows of a second-order network.
    nja: Vec<f64>,
    nets64: Vec<Vec<f64>>,
    /// The state in f64.
    q: Vec<f64>,
    qd: Vec<f64>,
    qdd: Vec<f64>,
    zero: Vec<f64>,
    /// The prior's outputs.
    forces: ScalarForces,
    /// n x n matrices in f64 for the factorisation.
    h: Vec<f64>,
    chol: Vec<f64>,
    rhs: Vec<f64>,
    /// Feature evaluation in f64: q, features, their Jacobian.
    fq: Vec<f64>,
    fx: Vec<f64>,
    fj: Vec<f64>,
    /// Activation workspace: pre-activations in, values out; first and second derivatives.
    va: Vec<f64>,
    vd: Vec<f64>,
    vdd: Vec<f64>,
    /// Zeros, and the outputs of the three-evaluation decomposition.
    zero_t: Vec<T>,
    t1: Vec<T>,
    t2: Vec<T>,
    t3: Vec<T>,
}

/// Torque components of one sample, written by [`Predictor::decompose`]; make one of the
/// right sizes with [`Predictor::components`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Components<T> {
    pub inertial: Vec<T>,
    pub coriolis: Vec<T>,
    pub gravity: Vec<T>,
    /// tau_nc, the sum of the non-conservative parts (empty for a conservative model).
    pub non_conservative_total: Vec<T>,
    /// The parts of tau_nc in [`Predictor::non_conservative_parts`] order.
    pub parts: Vec<Vec<T>>,
}

/// A trained model as flat weights plus a workspace: `Send`, cheap to clone (weights are
/// shared, the workspace is copied), allocation-free after construction when
/// [`Predictor::is_realtime`].
#[derive(Clone, Debug)]
pub struct Predictor<T: Real = f64> {
    n: usize,
    net: Net<T>,
    kernel: Kernel,
    /// Names of the non-conservative parts.
    parts: Vec<&'static str>,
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

fn layers<T: Real>(ls: &[LagrangianLayer]) -> Result<Vec<Layer<T>>> {
    ls.iter().map(Layer::from_candle).collect()
}

/// Copies `src` (T) into `dst` (f64).
#[inline(always)]
fn widen<T: Real>(src: &[T], dst: &mut [f64]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = s.to_f64();
    }
}

impl<T: Real> Predictor<T> {
    /// Compiles a candle model: DeLaN with any prior (its compiled path, or the fallback
    /// through candle for a prior without one) or the FF-NN.
    pub fn new(model: &Model) -> Result<Self> {
        let n = model.n_dof();
        let (net, max_width, parts) = match model {
            Model::Delan(d) => {
                let prior = d.prior();
                let parts = prior.non_conservative();
                match prior.compile(n)? {
                    None => {
                        let copy = Arc::new(model.deep_copy()?);
                        (Net::Fallback(copy), 0, parts)
                    }
                    Some(compiled) => {
                        let trunk: Vec<Layer<T>> = layers(d.trunk())?;
                        let trunk2 = d.own_trunk().map(layers).transpose()?;
                        let heads: Vec<Layer<T>> = layers(d.head_layers())?;
                        let own_trunk = d.head_reads_own_trunk().to_vec();
                        let networks = d
                            .networks()
                            .iter()
                            .map(|(spec, mlp)| {
                                let ls: Vec<Layer<T>> = layers(mlp.layers())?;
                                let rows = if spec.second_order {
                                    1 + 2 * n + 2 * n * n
                                } else {
                                    1
                                };
                                let features = spec.features.unwrap_or_default();
                                let inputs = crate::model::network_input_width(spec, n);
                                let width = ls
                                    .iter()
                                    .map(|l| l.stride)
                                    .chain([padded(inputs)])
                                    .max()
                                    .unwrap_or(0);
                                Ok(NetC {
                                    input: spec.input,
                                    features,
                                    layers: ls,
                                    second_order: spec.second_order,
                                    rows,
                                    width,
                                })
                            })
                            .collect::<Result<Vec<_>>>()?;
                        if heads.len() > MAX_HEADS || networks.len() > MAX_NETWORKS {
                            return Err(Error::Config(format!(
                                "prior '{}': the predictor compiles at most {MAX_HEADS} heads and {MAX_NETWORKS} networks",
                                prior.name()
                            )));
                        }
                        let shared: Vec<usize> =
                            (0..heads.len()).filter(|&h| !own_trunk[h]).collect();
                        let width = trunk
                            .iter()
                            .map(|l| l.outputs)
                            .chain([d.features().width(n)])
                            .max()
                            .unwrap_or(0);
                        (
                            Net::Delan(Box::new(DelanNet {
                                features: d.features(),
                                fused: FusedHeads::new(&heads, &shared),
                                trunk,
                                trunk2,
                                own_trunk,
                                heads,
                                networks,
                                prior: compiled,
                                props: prior.properties(),
                            })),
                            width,
                            parts,
                        )
                    }
                }
            }
            Model::Ffnn(f) => {
                let layers: Vec<Layer<T>> = layers(f.layers())?;
                let width = layers
                    .iter()
                    .map(|l| l.outputs)
                    .chain([3 * n])
                    .max()
                    .unwrap_or(0);
                (Net::Ffnn { layers }, width, Vec::new())
            }
            Model::Baseline(b) => (
                Net::Baseline {
                    model: b.fitted(),
                    x: vec![0.0; 3 * n],
                    y: vec![0.0; n],
                },
                n,
                Vec::new(),
            ),
        };
        let rows = n + 1;
        let mut s = Scratch {
            a: vec![T::ZERO; rows * padded(max_width)],
            b: vec![T::ZERO; rows * padded(max_width)],
            hf: Vec::new(),
            a2: Vec::new(),
            b2: Vec::new(),
            heads: Vec::new(),
            heads64: Vec::new(),
            na: Vec::new(),
            nb: Vec::new(),
            nja: Vec::new(),
            nets64: Vec::new(),
            q: vec![0.0; n],
            qd: vec![0.0; n],
            qdd: vec![0.0; n],
            zero: vec![0.0; n],
            forces: ScalarForces::new(n, parts.len()),
            h: vec![0.0; n * n],
            chol: vec![0.0; n * n],
            rhs: vec![0.0; n],
            fq: vec![0.0; n],
            fx: vec![0.0; 2 * n],
            fj: vec![0.0; 2 * n * n],
            va: Vec::new(),
            vd: Vec::new(),
            vdd: Vec::new(),
            zero_t: vec![T::ZERO; n],
            t1: vec![T::ZERO; n],
            t2: vec![T::ZERO; n],
            t3: vec![T::ZERO; n],
        };
        let mut act_width = max_width.max(n);
        if let Net::Delan(d) = &net {
            if let Some(f) = &d.fused {
                s.hf = vec![T::ZERO; rows * f.stride];
            }
            if d.trunk2.is_some() {
                s.a2 = vec![T::ZERO; rows * padded(max_width)];
                s.b2 = vec![T::ZERO; rows * padded(max_width)];
            }
            let is_f64 = T::as_f64(&s.a).is_some();
            for h in &d.heads {
                s.heads.push(vec![T::ZERO; rows * h.stride]);
                if !is_f64 {
                    s.heads64.push(vec![0.0; rows * h.stride]);
                }
                act_width = act_width.max(h.outputs);
            }
            let net_buf = d
                .networks
                .iter()
                .map(|c| c.rows * c.width)
                .max()
                .unwrap_or(0);
            s.na = vec![T::ZERO; net_buf];
            s.nb = vec![T::ZERO; net_buf];
            for c in &d.networks {
                let out = c.layers.last().map_or(0, |l| l.stride);
                s.nets64.push(vec![0.0; c.rows * out]);
                for l in &c.layers {
                    act_width = act_width.max(l.outputs);
                }
                if c.second_order {
                    s.nja.resize(s.nja.len().max(2 * n * c.width), 0.0);
                }
            }
        }
        s.va = vec![0.0; act_width];
        s.vd = vec![0.0; act_width];
        s.vdd = vec![0.0; act_width];
        let mut p = Self {
            n,
            net,
            kernel: Kernel::detect(),
            parts,
            s,
        };
        // One evaluation at construction, so no buffer is first touched inside a control
        // loop (and a compiled path that fails at once fails here).
        if p.is_realtime() {
            let z = vec![T::ZERO; n];
            let mut tau = vec![T::ZERO; n];
            p.inverse(&z, &z, &z, &mut tau)?;
        }
        Ok(p)
    }

    /// Loads a checkpoint directory, its prior resolved through `registry` (no default: see
    /// [`checkpoint::load`]), and compiles it.
    pub fn from_checkpoint(dir: impl AsRef<Path>, registry: &Registry) -> Result<Self> {
        Self::new(&checkpoint::load(dir, registry)?.model)
    }

    /// Degrees of freedom.
    pub fn n_dof(&self) -> usize {
        self.n
    }

    /// True for DeLaN (forward dynamics, mass matrix and energy available).
    pub fn is_lagrangian(&self) -> bool {
        matches!(self.net, Net::Delan(_) | Net::Fallback(_))
    }

    /// False when the prior has no compiled path and answers through candle (exact but
    /// allocating): such a predictor must not run inside a real-time loop.
    pub fn is_realtime(&self) -> bool {
        match &self.net {
            Net::Fallback(_) => false,
            Net::Baseline { model, .. } => model.realtime(),
            _ => true,
        }
    }

    /// The model kind's name for a baseline, `None` for DeLaN and the FF-NN.
    pub fn baseline_kind(&self) -> Option<&str> {
        match &self.net {
            Net::Baseline { model, .. } => Some(model.kind()),
            _ => None,
        }
    }

    /// Names of the non-conservative parts of [`Components::parts`] (empty for a
    /// conservative model).
    pub fn non_conservative_parts(&self) -> &[&'static str] {
        &self.parts
    }

    /// Components buffers of the right sizes for [`Predictor::decompose`].
    pub fn components(&self) -> Components<T> {
        let n = self.n;
        let k = self.parts.len();
        Components {
            inertial: vec![T::ZERO; n],
            coriolis: vec![T::ZERO; n],
            gravity: vec![T::ZERO; n],
            non_conservative_total: vec![T::ZERO; if k > 0 { n } else { 0 }],
            parts: vec![vec![T::ZERO; n]; k],
        }
    }

    /// Runs features, trunk and heads for q; leaves head outputs in the scratch.
    #[inline]
    fn run_heads(d: &DelanNet<T>, s: &mut Scratch<T>, kernel: Kernel, q: &[f64]) {
        if d.heads.is_empty() {
            return;
        }
        let n = q.len();
        let rows = n + 1;
        // Row 0: features; rows 1..: their Jacobian rows, one per q direction.
        let fw = d.features.width(n);
        s.fq.copy_from_slice(q);
        d.features
            .eval_scalar(&s.fq, &mut s.fx[..fw], &mut s.fj[..n * fw]);
        for j in 0..fw {
            s.a[j] = T::from_f64(s.fx[j]);
        }
        for k in 0..n * fw {
            s.a[fw + k] = T::from_f64(s.fj[k]);
        }
        if d.trunk2.is_some() {
            s.a2[..rows * fw].copy_from_slice(&s.a[..rows * fw]);
        }
        let (va, vd) = (&mut s.va, &mut s.vd);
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
        let (in_a, stride) = run(&d.trunk, &mut s.a, &mut s.b, va, vd);
        let shared: &[T] = if in_a { &s.a } else { &s.b };
        let own: (&[T], usize) = match &d.trunk2 {
            Some(t2) => {
                let (in_a2, st2) = run(t2, &mut s.a2, &mut s.b2, va, vd);
                (if in_a2 { &s.a2 } else { &s.b2 }, st2)
            }
            None => (shared, stride),
        };
        if let Some(f) = &d.fused {
            kernel.affine_rows(shared, stride, rows, f.inputs, &f.wt, f.stride, &mut s.hf);
        }
        for (h, out) in s.heads.iter_mut().enumerate() {
            match d
                .fused
                .as_ref()
                .and_then(|f| f.parts.iter().find(|p| p.0 == h).map(|p| (f, p.1)))
            {
                Some((f, col)) => {
                    d.heads[h].finish(Some((&s.hf, f.stride, col)), rows, out, kernel, va, vd)
                }
                None => {
                    let (x, st) = if d.own_trunk[h] {
                        own
                    } else {
                        (shared, stride)
                    };
                    d.heads[h].apply(x, st, rows, out, kernel, va, vd);
                }
            }
        }
        for (src, dst) in s.heads.iter().zip(s.heads64.iter_mut()) {
            widen(src, dst);
        }
    }

    /// Runs the prior's networks at (q, qd, qdd); leaves their outputs in `nets64`.
    fn run_networks(d: &DelanNet<T>, s: &mut Scratch<T>, kernel: Kernel, qdd_zero: bool) {
        let n = s.q.len();
        for (c, out64) in d.networks.iter().zip(s.nets64.iter_mut()) {
            let fw = c.features.width(n);
            c.features
                .eval_scalar(&s.q, &mut s.fx[..fw], &mut s.fj[..n * fw]);
            let qdd: &[f64] = if qdd_zero { &s.zero } else { &s.qdd };
            let na = &mut s.na;
            // Row 0: [features(q), qd(, qdd)].
            let w = c.width;
            for j in 0..fw {
                na[j] = T::from_f64(s.fx[j]);
            }
            for k in 0..n {
                na[fw + k] = T::from_f64(s.qd[k]);
            }
            let mut inputs = fw + n;
            if c.input == NetworkInput::QQdQdd {
                for k in 0..n {
                    na[fw + n + k] = T::from_f64(qdd[k]);
                }
                inputs += n;
            }
            let out_stride = c.layers.last().map_or(0, |l| l.stride);
            if !c.second_order {
                let (mut src, mut dst) = (&mut s.na, &mut s.nb);
                let mut x_stride = inputs;
                for layer in &c.layers {
                    layer.apply(src, x_stride, 1, dst, kernel, &mut s.va, &mut s.vd);
                    x_stride = layer.stride;
                    std::mem::swap(&mut src, &mut dst);
                }
                widen(&src[..out_stride], &mut out64[..out_stride]);
                continue;
            }
            // Jacobian rows 1..=2n over x = (q, qd): [df/dq_k, 0] and [0, e_k]; the
            // Hessian rows (qd_r, x_k) start at zero (qd enters linearly).
            let m = 2 * n;
            for k in 0..m {
                let row = &mut na[(1 + k) * w..(1 + k) * w + inputs];
                for (j, v) in row.iter_mut().enumerate() {
                    *v = if k < n {
                        if j < fw {
                            T::from_f64(s.fj[k * fw + j])
                        } else {
                            T::ZERO
                        }
                    } else if j == fw + (k - n) {
                        T::from_f64(1.0)
                    } else {
                        T::ZERO
                    };
                }
            }
            let (mut src, mut dst) = (&mut s.na, &mut s.nb);
            let mut x_stride = w;
            let mut first = true;
            for layer in &c.layers {
                // The first layer's input Hessian is zero: only rows 0..=m need the product.
                let rows = if first { 1 + m } else { c.rows };
                layer.apply2(
                    src,
                    x_stride,
                    rows,
                    first,
                    n,
                    dst,
                    kernel,
                    (&mut s.va, &mut s.vd, &mut s.vdd),
                    &mut s.nja,
                );
                x_stride = layer.stride;
                first = false;
                std::mem::swap(&mut src, &mut dst);
            }
            // Output rows: value, 2n Jacobian rows, 2n^2 Hessian rows, each out_stride wide.
            widen(
                &src[..c.rows * out_stride],
                &mut out64[..c.rows * out_stride],
            );
        }
    }

    /// Widens the state into the f64 scratch.
    #[inline(always)]
    fn load_state(s: &mut Scratch<T>, q: &[T], qd: Option<&[T]>, qdd: Option<&[T]>) {
        widen(q, &mut s.q);
        match qd {
            Some(v) => widen(v, &mut s.qd),
            None => s.qd.iter_mut().for_each(|x| *x = 0.0),
        }
        match qdd {
            Some(v) => widen(v, &mut s.qdd),
            None => s.qdd.iter_mut().for_each(|x| *x = 0.0),
        }
    }

    /// Heads and networks at the loaded state, then the prior's forces (with the inertial
    /// term when `with_qdd`).
    #[inline]
    fn delan_forces(&mut self, with_qdd: bool) {
        let Net::Delan(d) = &mut self.net else {
            unreachable!("delan only")
        };
        let s = &mut self.s;
        let q64 = std::mem::take(&mut s.q);
        Self::run_heads(d, s, self.kernel, &q64);
        s.q = q64;
        Self::run_networks(d, s, self.kernel, !with_qdd);
        let s = &mut self.s;
        with_views(d, s, |prior, x, forces| {
            let x = ScalarInput {
                qdd: if with_qdd { x.qdd } else { None },
                ..x
            };
            prior.forces(&x, forces)
        });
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

    /// The candle model at batch 1 (the fallback path).
    fn candle_row(v: &[T], dtype: DType) -> Result<Tensor> {
        let x: Vec<f64> = v.iter().map(|x| x.to_f64()).collect();
        Ok(Tensor::from_vec(x, (1, v.len()), &candle_core::Device::Cpu)?.to_dtype(dtype)?)
    }

    fn candle_host(t: &Tensor, out: &mut [T]) -> Result<()> {
        let v: Vec<f64> = t.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
        for (o, x) in out.iter_mut().zip(v) {
            *o = T::from_f64(x);
        }
        Ok(())
    }

    /// Inverse dynamics tau = f^-1(q, qd, qdd). Errors on wrong lengths or non-finite input.
    pub fn inverse(&mut self, q: &[T], qd: &[T], qdd: &[T], tau: &mut [T]) -> Result<()> {
        let n = self.n;
        check("q", q, n)?;
        check("qd", qd, n)?;
        check("qdd", qdd, n)?;
        check_len("tau", tau.len(), n)?;
        match &self.net {
            Net::Ffnn { .. } => {
                self.ffnn(q, qd, qdd, tau);
                return Ok(());
            }
            Net::Fallback(m) => {
                let dt = m.params().dtype();
                let t = m.inverse(
                    &Self::candle_row(q, dt)?,
                    &Self::candle_row(qd, dt)?,
                    &Self::candle_row(qdd, dt)?,
                )?;
                return Self::candle_host(&t, tau);
            }
            Net::Baseline { .. } | Net::Delan(_) => {}
        }
        if let Net::Baseline { model, x, y } = &mut self.net {
            widen(q, &mut x[..n]);
            widen(qd, &mut x[n..2 * n]);
            widen(qdd, &mut x[2 * n..]);
            model.predict(x, y);
            for (t, v) in tau.iter_mut().zip(y.iter()) {
                *t = T::from_f64(*v);
            }
            return Ok(());
        }
        Self::load_state(&mut self.s, q, Some(qd), Some(qdd));
        self.delan_forces(true);
        let f = &self.s.forces;
        match T::as_f64_mut(tau) {
            Some(t) => {
                for i in 0..n {
                    t[i] = f.inertial[i] + f.coriolis[i] + f.gravity[i];
                }
                for p in &f.parts {
                    for i in 0..n {
                        t[i] += p[i];
                    }
                }
            }
            None => {
                for i in 0..n {
                    let mut v = f.inertial[i] + f.coriolis[i] + f.gravity[i];
                    for p in &f.parts {
                        v += p[i];
                    }
                    tau[i] = T::from_f64(v);
                }
            }
        }
        Ok(())
    }

    /// The decomposition H qdd, c, g and tau_nc with its parts (for the FF-NN, and for a
    /// prior without a structural decomposition, by the public code's three evaluations:
    /// g = f(q,0,0), c = f(q,qd,0) - g, H qdd = f(q,0,qdd) - g).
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
        let k = self.parts.len();
        check_len("components.parts", out.parts.len(), k)?;
        check_len(
            "components.non_conservative_total",
            out.non_conservative_total.len(),
            if k > 0 { n } else { 0 },
        )?;
        for p in &out.parts {
            check_len("components.parts", p.len(), n)?;
        }
        if let Net::Baseline { model, .. } = &self.net {
            return Err(Error::NoDecomposition {
                kind: model.kind().to_string(),
                what: "torque decomposition (inertial, Coriolis, gravity)",
            });
        }
        let structural = match &self.net {
            Net::Delan(d) => d.props.structural_decomposition,
            Net::Fallback(m) => m
                .as_delan()
                .is_none_or(|d| d.prior().properties().structural_decomposition),
            Net::Ffnn { .. } | Net::Baseline { .. } => false,
        };
        if let Net::Fallback(m) = &self.net {
            let dt = m.params().dtype();
            let d = m.decompose(
                &Self::candle_row(q, dt)?,
                &Self::candle_row(qd, dt)?,
                &Self::candle_row(qdd, dt)?,
            )?;
            Self::candle_host(&d.inertial, &mut out.inertial)?;
            Self::candle_host(&d.coriolis, &mut out.coriolis)?;
            Self::candle_host(&d.gravity, &mut out.gravity)?;
            out.non_conservative_total
                .iter_mut()
                .for_each(|v| *v = T::ZERO);
            for (j, (_, t)) in d.non_conservative.iter().enumerate() {
                Self::candle_host(t, &mut out.parts[j])?;
                for i in 0..n {
                    out.non_conservative_total[i] += out.parts[j][i];
                }
            }
            return Ok(());
        }
        if !structural {
            let (mut g, mut c, mut m) = (
                std::mem::take(&mut self.s.t1),
                std::mem::take(&mut self.s.t2),
                std::mem::take(&mut self.s.t3),
            );
            let r = self.three_evaluations(q, qd, qdd, &mut g, &mut c, &mut m);
            if r.is_ok() {
                out.gravity.copy_from_slice(&g);
                for i in 0..n {
                    out.coriolis[i] = c[i] - g[i];
                    out.inertial[i] = m[i] - g[i];
                }
            }
            (self.s.t1, self.s.t2, self.s.t3) = (g, c, m);
            r?;
            if let Net::Delan(_) = &self.net {
                Self::load_state(&mut self.s, q, Some(qd), Some(qdd));
                self.delan_forces(true);
                self.write_parts(out);
            }
            return Ok(());
        }
        Self::load_state(&mut self.s, q, Some(qd), Some(qdd));
        self.delan_forces(true);
        let f = &self.s.forces;
        for i in 0..n {
            out.inertial[i] = T::from_f64(f.inertial[i]);
            out.coriolis[i] = T::from_f64(f.coriolis[i]);
            out.gravity[i] = T::from_f64(f.gravity[i]);
        }
        self.write_parts(out);
        Ok(())
    }

    /// The non-conservative parts of the last forces into `out`.
    fn write_parts(&self, out: &mut Components<T>) {
        let f = &self.s.forces;
        let n = self.n;
        if f.parts.is_empty() {
            return;
        }
        for i in 0..n {
            let mut total = 0.0;
            for (j, p) in f.parts.iter().enumerate() {
                out.parts[j][i] = T::from_f64(p[i]);
                total += p[i];
            }
            out.non_conservative_total[i] = T::from_f64(total);
        }
    }

    /// f(q,0,0), f(q,qd,0), f(q,0,qdd) into g, c, m (no allocation).
    fn three_evaluations(
        &mut self,
        q: &[T],
        qd: &[T],
        qdd: &[T],
        g: &mut [T],
        c: &mut [T],
        m: &mut [T],
    ) -> Result<()> {
        let z = std::mem::take(&mut self.s.zero_t);
        let r = self
            .inverse(q, &z, &z, g)
            .and_then(|_| self.inverse(q, qd, &z, c))
            .and_then(|_| self.inverse(q, &z, qdd, m));
        self.s.zero_t = z;
        r
    }

    fn require_lagrangian(&self) -> Result<()> {
        match &self.net {
            Net::Delan(_) | Net::Fallback(_) => Ok(()),
            Net::Baseline { model, .. } => Err(Error::NoDecomposition {
                kind: model.kind().to_string(),
                what: "mass matrix, forward model or energy",
            }),
            Net::Ffnn { .. } => Err(Error::Config(
                "the FF-NN has no mass matrix or forward model".into(),
            )),
        }
    }

    /// The mass matrix H at (q, qd = 0) into `h` (n x n, row-major).
    pub fn mass_matrix(&mut self, q: &[T], h: &mut [T]) -> Result<()> {
        self.require_lagrangian()?;
        let n = self.n;
        check("q", q, n)?;
        check_len("h", h.len(), n * n)?;
        if let Net::Fallback(m) = &self.net {
            let d = m.as_delan().expect("fallback is a DeLaN");
            let hh = d.mass_matrix(&Self::candle_row(q, m.params().dtype())?)?;
            return Self::candle_host(&hh, h);
        }
        Self::load_state(&mut self.s, q, None, None);
        self.fill_mass_matrix();
        for (d, s) in h.iter_mut().zip(&self.s.h) {
            *d = T::from_f64(*s);
        }
        Ok(())
    }

    /// H at the loaded state into `s.h` (heads and networks evaluated here).
    fn fill_mass_matrix(&mut self) {
        let Net::Delan(d) = &mut self.net else {
            unreachable!("delan only")
        };
        let s = &mut self.s;
        let q64 = std::mem::take(&mut s.q);
        Self::run_heads(d, s, self.kernel, &q64);
        s.q = q64;
        Self::run_networks(d, s, self.kernel, true);
        let mut h = std::mem::take(&mut s.h);
        with_views(d, s, |prior, x, _| prior.mass_matrix(&x, &mut h));
        s.h = h;
    }

    /// Forward dynamics qdd = (H + lambda I)^-1 (tau - c - g - tau_nc): two triangular
    /// solves with the Cholesky factor of H (the network's own L when the prior has it).
    pub fn forward(&mut self, q: &[T], qd: &[T], tau: &[T], qdd: &mut [T]) -> Result<()> {
        self.require_lagrangian()?;
        let n = self.n;
        check("q", q, n)?;
        check("qd", qd, n)?;
        check("tau", tau, n)?;
        check_len("qdd", qdd.len(), n)?;
        if let Net::Fallback(m) = &self.net {
            let d = m.as_delan().expect("fallback is a DeLaN");
            let dt = m.params().dtype();
            let out = d.forward(
                &Self::candle_row(q, dt)?,
                &Self::candle_row(qd, dt)?,
                &Self::candle_row(tau, dt)?,
            )?;
            return Self::candle_host(&out, qdd);
        }
        let props = match &self.net {
            Net::Delan(d) => d.props,
            _ => unreachable!("checked"),
        };
        if !props.affine_in_qdd {
            return Err(Error::Config(
                "the prior is not affine in qdd: forward dynamics would be an implicit equation"
                    .into(),
            ));
        }
        Self::load_state(&mut self.s, q, Some(qd), None);
        self.delan_forces(false);
        let f = &self.s.forces;
        for i in 0..n {
            let mut r = tau[i].to_f64() - f.coriolis[i] - f.gravity[i];
            for p in &f.parts {
                r -= p[i];
            }
            self.s.rhs[i] = r;
        }
        let Net::Delan(d) = &mut self.net else {
            unreachable!("checked")
        };
        let s = &mut self.s;
        let mut chol = std::mem::take(&mut s.chol);
        let mut h = std::mem::take(&mut s.h);
        let have_factor = props.forward_regularisation == 0.0
            && with_views(d, s, |prior, x, _| prior.mass_factor(&x, &mut chol));
        let result = if have_factor {
            Ok(())
        } else {
            with_views(d, s, |prior, x, _| prior.mass_matrix(&x, &mut h));
            for i in 0..n {
                h[i * n + i] += props.forward_regularisation;
            }
            linalg::cholesky(&h, &mut chol, n).map_err(|reason| Error::Numerical {
                what: "forward dynamics".into(),
                reason,
            })
        };
        if result.is_ok() {
            linalg::cholesky_solve(&chol, &mut s.rhs, n);
        }
        (s.chol, s.h) = (chol, h);
        result?;
        for i in 0..n {
            qdd[i] = T::from_f64(self.s.rhs[i]);
        }
        Ok(())
    }

    /// Kinetic energy T = 1/2 qd^T H qd and, where the prior has one, the potential V(q).
    pub fn energy(&mut self, q: &[T], qd: &[T]) -> Result<(T, Option<T>)> {
        self.require_lagrangian()?;
        let n = self.n;
        check("q", q, n)?;
        check("qd", qd, n)?;
        if let Net::Fallback(m) = &self.net {
            let d = m.as_delan().expect("fallback is a DeLaN");
            let dt = m.params().dtype();
            let (qt, qdt) = (Self::candle_row(q, dt)?, Self::candle_row(qd, dt)?);
            let t: Vec<f64> = d
                .kinetic_energy(&qt, &qdt)?
                .to_dtype(DType::F64)?
                .to_vec1()?;
            let v = d
                .potential_energy(&qt)?
                .map(|v| -> Result<f64> { Ok(v.to_dtype(DType::F64)?.to_vec1::<f64>()?[0]) })
                .transpose()?;
            return Ok((T::from_f64(t[0]), v.map(T::from_f64)));
        }
        Self::load_state(&mut self.s, q, Some(qd), None);
        self.fill_mass_matrix();
        let s = &self.s;
        let mut t = 0.0;
        for i in 0..n {
            let mut hq = 0.0;
            for j in 0..n {
                hq += s.h[i * n + j] * s.qd[j];
            }
            t += s.qd[i] * hq;
        }
        let Net::Delan(d) = &mut self.net else {
            unreachable!("checked")
        };
        let v = with_views(d, &mut self.s, |prior, x, _| prior.potential_energy(&x));
        Ok((T::from_f64(0.5 * t), v.map(T::from_f64)))
    }
}

/// Calls `f` with the compiled prior, the views of the head and network outputs at the
/// loaded state, and the forces buffer (views live on the stack: no allocation).
#[inline(always)]
fn with_views<T: Real, R>(
    d: &mut DelanNet<T>,
    s: &mut Scratch<T>,
    f: impl FnOnce(&mut dyn ScalarPrior, ScalarInput<'_>, &mut ScalarForces) -> R,
) -> R {
    let n = s.q.len();
    let empty = HeadView {
        data: &[],
        stride: 0,
        size: 0,
    };
    let mut heads = [empty; MAX_HEADS];
    let k = d.heads.len();
    for h in 0..k {
        let data: &[f64] = match T::as_f64(&s.heads[h]) {
            Some(v) => v,
            None => &s.heads64[h],
        };
        heads[h] = HeadView {
            data,
            stride: d.heads[h].stride,
            size: d.heads[h].outputs,
        };
    }
    let no_net = NetView {
        value: &[],
        jac: &[],
        hess: &[],
        stride: 0,
    };
    let mut nets = [no_net; MAX_NETWORKS];
    for (j, c) in d.networks.iter().enumerate() {
        let st = c.layers.last().map_or(0, |l| l.stride);
        let buf = &s.nets64[j];
        nets[j] = if c.second_order {
            let m = 2 * n;
            NetView {
                value: &buf[..st],
                jac: &buf[st..(1 + m) * st],
                hess: &buf[(1 + m) * st..],
                stride: st,
            }
        } else {
            NetView {
                value: &buf[..st],
                jac: &[],
                hess: &[],
                stride: st,
            }
        };
    }
    let x = ScalarInput {
        q: &s.q,
        qd: &s.qd,
        qdd: Some(&s.qdd),
        heads: &heads[..k],
        networks: &nets[..d.networks.len()],
    };
    f(d.prior.as_mut(), x, &mut s.forces)
}

impl<T: Real> Layer<T> {
    /// The second-order step of one layer of a network over x = (q, qd) with m = 2n
    /// directions and p = n Hessian row blocks: rows of X are [h; dh/dx_k (m);
    /// d2h/dqd_r dx_k (p * m)], each `w` wide. With a = W h + b:
    /// h' = g(a), dh'/dx_k = g'(a) da_k, d2h'/dqd_r dx_k = g''(a) da_{n+r} da_k + g'(a) d2a_rk.
    /// `rows` = 1 + m when the input Hessian is zero (`zero_hessian`, the first layer). Y
    /// has row stride `self.stride`.
    #[allow(clippy::too_many_arguments)]
    fn apply2(
        &self,
        x: &[T],
        x_stride: usize,
        rows: usize,
        zero_hessian: bool,
        n: usize,
        y: &mut [T],
        kernel: Kernel,
        (va, vd, vdd): (&mut Vec<f64>, &mut Vec<f64>, &mut Vec<f64>),
        ja: &mut [f64],
    ) {
        let m = 2 * n;
        let out = self.outputs;
        let w = self.stride;
        // Y = X W^T, row stride w; the Hessian rows of a zero input Hessian are not computed.
        kernel.affine_rows(x, x_stride, rows, self.inputs, &self.wt, w, y);
        for i in 0..out {
            va[i] = y[i].to_f64() + self.shift + self.b.as_ref().map_or(0.0, |b| b[i].to_f64());
        }
        for i in 0..out {
            let (g, d, dd) = self.act.eval2_scalar(va[i]);
            va[i] = g;
            vd[i] = d;
            vdd[i] = dd;
        }
        // Keep the pre-activation Jacobian rows: the Hessian update needs them unscaled.
        for k in 0..m {
            for i in 0..out {
                ja[k * w + i] = y[(1 + k) * w + i].to_f64();
            }
        }
        let base = 1 + m;
        for r in 0..n {
            for k in 0..m {
                let row = base + r * m + k;
                for i in 0..out {
                    let da_r = ja[(n + r) * w + i];
                    let da_k = ja[k * w + i];
                    let prev = if zero_hessian {
                        0.0
                    } else {
                        y[row * w + i].to_f64()
                    };
                    y[row * w + i] = T::from_f64(vdd[i] * da_r * da_k + vd[i] * prev);
                }
            }
        }
        for k in 0..m {
            for i in 0..out {
                y[(1 + k) * w + i] = T::from_f64(vd[i] * ja[k * w + i]);
            }
        }
        for i in 0..out {
            y[i] = T::from_f64(va[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::layer::LayerInit;
    use crate::nn::params::{Initializer, Params};

    /// A layer whose weights and bias hold subnormals (of f64, and of f32 only) reaches the
    /// predictor with exactly those set to zero in each precision, every other entry kept.
    #[test]
    fn subnormal_weights_are_flushed_to_zero_in_the_predictor_precision() {
        let (inputs, outputs) = (3, 4);
        let mut params = Params::new(DType::F64).unwrap();
        let mut init = Initializer::new(7);
        let layer = LagrangianLayer::new(
            &mut params,
            &mut init,
            "l",
            inputs,
            outputs,
            Activation::Relu,
            LayerInit {
                gain: 1.0,
                bias: Some(0.0),
            },
            0.0,
        )
        .unwrap();
        let f64_sub = f64::MIN_POSITIVE / 4.0; // subnormal in f64 (and zero in f32)
        let f32_sub = f32::MIN_POSITIVE as f64 / 4.0; // normal in f64, subnormal in f32
        let mut w: Vec<f64> = (0..inputs * outputs).map(|i| 0.1 + i as f64).collect();
        w[1] = f64_sub;
        w[5] = -f32_sub;
        w[7] = 1e-30; // normal in both
        let b = vec![f32_sub, 0.5, -f64_sub, 2.0];
        let dev = candle_core::Device::Cpu;
        let set = |name: &str, v: &[f64], shape: &[usize]| {
            let t = Tensor::from_vec(v.to_vec(), shape, &dev).unwrap();
            params.get(name).unwrap().set(&t).unwrap();
        };
        set("l.weight", &w, &[outputs, inputs]);
        set("l.bias", &b, &[outputs]);

        /// `min_normal`: the smallest normal of `T`, as f64.
        fn check<T: Real>(
            l: &Layer<T>,
            w: &[f64],
            b: &[f64],
            min_normal: f64,
            want: impl Fn(f64) -> f64,
        ) {
            for i in 0..l.outputs {
                for j in 0..l.inputs {
                    let got = l.wt[j * l.stride + i].to_f64();
                    assert_eq!(got, want(w[i * l.inputs + j]), "w[{i}, {j}]");
                    assert!(
                        got == 0.0 || got.abs() >= min_normal,
                        "w[{i}, {j}] subnormal"
                    );
                }
            }
            let lb = l.b.as_ref().unwrap();
            for (k, &v) in b.iter().enumerate() {
                assert_eq!(lb[k].to_f64(), want(v), "b[{k}]");
            }
        }
        let l64 = Layer::<f64>::from_candle(&layer).unwrap();
        check(&l64, &w, &b, f64::MIN_POSITIVE, |v| {
            if v.is_subnormal() {
                0.0
            } else {
                v
            }
        });
        let l32 = Layer::<f32>::from_candle(&layer).unwrap();
        check(&l32, &w, &b, f32::MIN_POSITIVE as f64, |v| {
            let x = v as f32;
            if x.is_subnormal() {
                0.0
            } else {
                x as f64
            }
        });
        // The cases above are what they claim to be.
        assert!(f64_sub.is_subnormal() && (f32_sub as f32).is_subnormal());
        assert_eq!(l64.wt[0], 0.1);
        assert_eq!(l64.wt[5 % inputs * l64.stride + 5 / inputs], -f32_sub);
        assert_eq!(l32.wt[5 % inputs * l32.stride + 5 / inputs], 0.0);
    }

    /// Every kernel this CPU runs (portable, AVX2, AVX-512) gives the naive X W^T to
    /// round-off, for row counts across the tile groups and column counts across the
    /// block tails.
    #[test]
    fn kernels_equal_the_naive_product() {
        let mut kernels = vec![Kernel::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                kernels.push(Kernel::Avx2);
            }
            if avx512::available() {
                kernels.push(Kernel::Avx512);
            }
        }
        let val = |i: usize, k: f64| ((i as f64 * 0.37 + k) * 1.7).sin();
        for rows in [1, 2, 3, 4, 5, 7, 8, 9, 13, 17] {
            for (inp, stride) in [(3, 8), (7, 24), (10, 40), (13, 64), (6, 136)] {
                let x_stride = inp + 2;
                let x: Vec<f64> = (0..rows * x_stride).map(|i| val(i, 0.1)).collect();
                let wt: Vec<f64> = (0..inp * stride).map(|i| val(i, 0.9)).collect();
                for &k in &kernels {
                    let mut y = vec![f64::NAN; rows * stride];
                    k.affine_rows(&x, x_stride, rows, inp, &wt, stride, &mut y);
                    for r in 0..rows {
                        for c in 0..stride {
                            let want: f64 = (0..inp)
                                .map(|j| x[r * x_stride + j] * wt[j * stride + c])
                                .sum();
                            let got = y[r * stride + c];
                            assert!(
                                (got - want).abs() <= 1e-14 * (1.0 + want.abs()),
                                "{k:?} rows {rows} inp {inp} stride {stride} ({r}, {c}): {got} vs {want}"
                            );
                        }
                    }
                }
            }
        }
    }
}
