//! Fused tensor ops candle lacks.
use crate::nn::activation::Activation;
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use std::mem::MaybeUninit;

/// softplus(x) = log(1 + exp(x)) in one pass, with backward grad * sigmoid(x).
///
/// candle has no softplus; composing it from relu, abs, exp and log costs seven passes
/// over memory and seven autograd nodes per layer.
struct Softplus;

fn softplus_scalar(x: f64) -> f64 {
    x.max(0.0) + crate::nn::activation::log1p((-x.abs()).exp())
}

impl CustomOp1 for Softplus {
    fn name(&self) -> &'static str {
        "softplus"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let out = match storage {
            CpuStorage::F32(s) => CpuStorage::F32(candle_core::cpu_backend::unary_map(
                s,
                layout,
                // libm's log1pf is ~6x slower than logf here; the lost bits of
                // log(1 + e) for tiny e are below f32 resolution of the sum.
                |x: f32| x.max(0.0) + (1.0 + (-x.abs()).exp()).ln(),
            )),
            CpuStorage::F64(s) => CpuStorage::F64(candle_core::cpu_backend::unary_map(
                s,
                layout,
                softplus_scalar,
            )),
            other => {
                return Err(candle_core::Error::UnsupportedDTypeForOp(
                    other.dtype(),
                    "softplus",
                ))
            }
        };
        Ok((out, layout.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.mul(&candle_nn::ops::sigmoid(arg)?)?))
    }
}

/// softplus(x) = log(1 + exp(x)), differentiable: one fused op on the CPU, candle ops
/// max(x, 0) + log(1 + exp(-|x|)) elsewhere ([`composed_ops`]).
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    if fused_on(x) {
        x.apply_op1(Softplus)
    } else {
        x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
    }
}

thread_local! {
    /// Set inside [`composed_ops`].
    static COMPOSED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with the candle-op compositions that devices without the fused CPU kernels
/// (CUDA, Metal: [`crate::device`]) run, here on any device and on this thread: the path a
/// GPU takes, computed on the CPU, to test it against the fused kernels.
pub fn composed_ops<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            COMPOSED.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(COMPOSED.with(|c| c.replace(true)));
    f()
}

/// Whether an op on `t` runs the fused CPU kernel: `t` is on the CPU, outside
/// [`composed_ops`].
pub(crate) fn fused_on(t: &Tensor) -> bool {
    t.device().is_cpu() && !COMPOSED.with(|c| c.get())
}

/// The elementwise half of a Lagrangian layer over a stacked jet (thesis eq. 3.11):
/// for pre-activations `z` (1 + m, batch, width), z[0] = h W^T and z[k] = (dh/dx_k) W^T,
///
/// ```text
/// out[0] = g(a),  out[k] = g'(a) z[k]   (k = 1..m),   a = z[0] + bias + shift
/// ```
///
/// in one pass, keeping g'(a) and g''(a) for the backward
/// dz[0] = G[0] g'(a) + g''(a) sum_k G[k] z[k], dz[k] = G[k] g'(a), dbias = sum_batch dz[0],
/// which then evaluates no activation.
///
/// In f32 the SoftPlus and tanh come from the branch-free polynomial series of
/// [`crate::cpu::fastmath`], cut for single precision (evaluated in f64, relative error below
/// 3e-8 before rounding to f32, whose resolution is 6e-8); f64 uses the same libm formulas
/// as [`Activation::eval_scalar`].
struct JetActivation {
    activation: Activation,
    shift: f64,
}

/// Runs `$body` with `$f` bound to the closure a -> (g(a), g'(a), g''(a)) of `$act`: the
/// polynomial exp ([`crate::cpu::fastmath`]) for SoftPlus and tanh when `$fast` (f32), libm
/// otherwise; one match per call, not per element, so the element loops vectorise.
macro_rules! with_activation {
    ($act:expr, $fast:expr, $fma:literal, |$f:ident| $body:expr) => {
        match ($act, $fast) {
            (Activation::Tanh, true) => {
                let $f = |a: f64| {
                    let (t, d) = crate::cpu::fastmath::tanh_and_derivative::<$fma, true>(a);
                    (t, d, -2.0 * t * d)
                };
                $body
            }
            (Activation::Softplus { beta }, true) => {
                let $f = move |a: f64| {
                    let (sp, s) = crate::cpu::fastmath::softplus_and_sigmoid::<$fma, true>(beta, a);
                    (sp, s, beta * s * (1.0 - s))
                };
                $body
            }
            (act, _) => {
                let $f = move |a: f64| act.eval2_scalar(a);
                $body
            }
        }
    };
}

/// Forward of block 0 (see [`JetActivation`]): `out0` = g(a), `d` = g'(a), `dd` = g''(a)
/// with a = z0 + c (c: bias + shift per column).
#[inline(always)]
fn fwd_rows<T: Real>(
    f: impl Fn(f64) -> (f64, f64, f64),
    z0: &[T],
    c: &[f64],
    out0: &mut [MaybeUninit<T>],
    d: &mut [MaybeUninit<f64>],
    dd: &mut [MaybeUninit<f64>],
) {
    let w = c.len();
    for (((zr, or), dr), ddr) in z0
        .chunks_exact(w)
        .zip(out0.chunks_exact_mut(w))
        .zip(d.chunks_exact_mut(w))
        .zip(dd.chunks_exact_mut(w))
    {
        for j in 0..w {
            let (g, dg, ddg) = f(zr[j].to64() + c[j]);
            or[j].write(T::of64(g));
            dr[j].write(dg);
            ddr[j].write(ddg);
        }
    }
}

#[cfg(target_arch = "x86_64")]
fn avx2_fma() -> bool {
    static DETECTED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DETECTED.get_or_init(|| {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    })
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fwd_rows_avx2<T: Real>(
    act: Activation,
    z0: &[T],
    c: &[f64],
    out0: &mut [MaybeUninit<T>],
    d: &mut [MaybeUninit<f64>],
    dd: &mut [MaybeUninit<f64>],
) {
    with_activation!(act, T::FAST, true, |f| fwd_rows(f, z0, c, out0, d, dd))
}

/// [`fwd_rows`] of `act`, with AVX2 and FMA where the CPU has them.
fn fwd_rows_dispatch<T: Real>(
    act: Activation,
    z0: &[T],
    c: &[f64],
    out0: &mut [MaybeUninit<T>],
    d: &mut [MaybeUninit<f64>],
    dd: &mut [MaybeUninit<f64>],
) {
    #[cfg(target_arch = "x86_64")]
    if avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { fwd_rows_avx2(act, z0, c, out0, d, dd) };
    }
    with_activation!(act, T::FAST, false, |f| fwd_rows(f, z0, c, out0, d, dd))
}

/// A float type the fused kernels read and write, computing in f64.
trait Real: Copy + Default + candle_core::WithDType {
    const FAST: bool;
    fn to64(self) -> f64;
    fn of64(x: f64) -> Self;
}

impl Real for f32 {
    const FAST: bool = true;
    #[inline(always)]
    fn to64(self) -> f64 {
        f64::from(self)
    }
    #[inline(always)]
    fn of64(x: f64) -> Self {
        x as f32
    }
}

impl Real for f64 {
    const FAST: bool = false;
    #[inline(always)]
    fn to64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn of64(x: f64) -> Self {
        x
    }
}

/// A contiguous slice of `storage` as `T`, or an error naming the op.
pub(crate) fn slice<'a, T: candle_core::WithDType>(
    s: &'a CpuStorage,
    l: &Layout,
    op: &str,
) -> Result<&'a [T]> {
    let (a, b) = l
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{op}: non-contiguous input")))?;
    Ok(&s.as_slice::<T>()?[a..b])
}

impl JetActivation {
    /// bias + shift per column.
    fn column_constants<T: Real>(&self, bias: Option<&[T]>, width: usize) -> Vec<f64> {
        match bias {
            Some(b) => b.iter().map(|&x| x.to64() + self.shift).collect(),
            None => vec![self.shift; width],
        }
    }

    /// (out, g'(a), g''(a)): block 0 gets g(a), g'(a) multiplies the other blocks; the
    /// derivatives are empty for the linear activation. With AVX2 and FMA where the CPU
    /// has them (the f32 <-> f64 conversions and multiplies vectorise 4 wide).
    fn forward<T: Real>(
        &self,
        z: &[T],
        bias: Option<&[T]>,
        width: usize,
        rows: usize,
    ) -> (Vec<T>, Vec<f64>, Vec<f64>) {
        #[cfg(target_arch = "x86_64")]
        if avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            return unsafe { self.forward_avx2(z, bias, width, rows) };
        }
        self.forward_impl(z, bias, width, rows)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn forward_avx2<T: Real>(
        &self,
        z: &[T],
        bias: Option<&[T]>,
        width: usize,
        rows: usize,
    ) -> (Vec<T>, Vec<f64>, Vec<f64>) {
        self.forward_impl(z, bias, width, rows)
    }

    /// (dz, dbias), see [`JetActivation::backward_impl`]; with AVX2 and FMA where the CPU
    /// has them.
    fn backward<T: Real>(
        &self,
        z: &[T],
        derivs: (&[f64], &[f64]),
        g: &[T],
        width: usize,
        rows: usize,
    ) -> (Vec<T>, Vec<T>) {
        #[cfg(target_arch = "x86_64")]
        if avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            return unsafe { self.backward_avx2(z, derivs, g, width, rows) };
        }
        self.backward_impl(z, derivs, g, width, rows)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn backward_avx2<T: Real>(
        &self,
        z: &[T],
        derivs: (&[f64], &[f64]),
        g: &[T],
        width: usize,
        rows: usize,
    ) -> (Vec<T>, Vec<T>) {
        self.backward_impl(z, derivs, g, width, rows)
    }

    /// The body of [`JetActivation::forward`].
    #[inline(always)]
    fn forward_impl<T: Real>(
        &self,
        z: &[T],
        bias: Option<&[T]>,
        width: usize,
        rows: usize,
    ) -> (Vec<T>, Vec<f64>, Vec<f64>) {
        let c = self.column_constants(bias, width);
        let len = z.len();
        let mut out = Vec::with_capacity(len);
        let (out0, rest) = out.spare_capacity_mut()[..len].split_at_mut(rows);
        let (z0, zr) = z.split_at(rows);
        let (mut d, mut dd) = (Vec::new(), Vec::new());
        if self.activation == Activation::Linear {
            for (o, zrow) in out0.chunks_exact_mut(width).zip(z0.chunks_exact(width)) {
                for j in 0..width {
                    o[j].write(T::of64(zrow[j].to64() + c[j]));
                }
            }
            for (o, &zi) in rest.iter_mut().zip(zr) {
                o.write(zi);
            }
        } else {
            d.reserve_exact(rows);
            dd.reserve_exact(rows);
            fwd_rows_dispatch(
                self.activation,
                z0,
                &c,
                out0,
                &mut d.spare_capacity_mut()[..rows],
                &mut dd.spare_capacity_mut()[..rows],
            );
            // SAFETY: fwd_rows wrote all `rows` elements of both (rows is a multiple of
            // width).
            unsafe {
                d.set_len(rows);
                dd.set_len(rows);
            }
            for (o, zk) in rest.chunks_exact_mut(rows).zip(zr.chunks_exact(rows)) {
                for i in 0..rows {
                    o[i].write(T::of64(d[i] * zk[i].to64()));
                }
            }
        }
        // SAFETY: block 0 (rows elements) and the len - rows elements after it were
        // written above (len is a multiple of rows).
        unsafe { out.set_len(len) };
        (out, d, dd)
    }

    /// (dz, dbias) from the output gradient `g` and the forward's g'(a), g''(a) (see the
    /// type's doc).
    #[inline(always)]
    fn backward_impl<T: Real>(
        &self,
        z: &[T],
        (d, dd): (&[f64], &[f64]),
        g: &[T],
        width: usize,
        rows: usize,
    ) -> (Vec<T>, Vec<T>) {
        let mut db = vec![0.0f64; width];
        if self.activation == Activation::Linear {
            for gr in g[..rows].chunks_exact(width) {
                for j in 0..width {
                    db[j] += gr[j].to64();
                }
            }
            return (g.to_vec(), db.into_iter().map(T::of64).collect());
        }
        let (zr, g0, gr) = (&z[rows..], &g[..rows], &g[rows..]);
        // acc = sum_k G[k] z[k] over the derivative blocks.
        let mut blocks = gr.chunks_exact(rows).zip(zr.chunks_exact(rows));
        let mut acc: Vec<f64> = match blocks.next() {
            Some((gk, zk)) => gk
                .iter()
                .zip(zk)
                .map(|(a, b)| a.to64() * b.to64())
                .collect(),
            None => vec![0.0; rows],
        };
        for (gk, zk) in blocks {
            for i in 0..rows {
                acc[i] += gk[i].to64() * zk[i].to64();
            }
        }
        let len = z.len();
        let mut dz = Vec::with_capacity(len);
        let (dz0, dzr) = dz.spare_capacity_mut()[..len].split_at_mut(rows);
        for (r, dzrow) in dz0.chunks_exact_mut(width).enumerate() {
            let o = r * width;
            for j in 0..width {
                let v = g0[o + j].to64() * d[o + j] + dd[o + j] * acc[o + j];
                dzrow[j].write(T::of64(v));
                db[j] += v;
            }
        }
        for (o, gk) in dzr.chunks_exact_mut(rows).zip(gr.chunks_exact(rows)) {
            for i in 0..rows {
                o[i].write(T::of64(d[i] * gk[i].to64()));
            }
        }
        // SAFETY: block 0 by the row loop, the other len - rows elements by the loop above.
        unsafe { dz.set_len(len) };
        (dz, db.into_iter().map(T::of64).collect())
    }
}

/// The block structure of a second-order stacked jet, (1 + m + p c, batch, width): the
/// value, its m first derivatives d/dx_k, and p c Hessian entries, block 1 + m + r c + j
/// holding d2 / dx_{first + r} dx_{col_first + j}: the rows of a contiguous range of
/// directions (the qd half of x = (q, qd) for the black-box Lagrangian) and either all
/// columns or a few directions of interest (Hessian-vector products along directions
/// carried as extra first-order blocks).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HessianRows {
    /// m: input directions.
    pub directions: usize,
    /// p: Hessian rows carried.
    pub rows: usize,
    /// The direction of the first carried row.
    pub first: usize,
    /// c: Hessian columns carried.
    pub cols: usize,
    /// The direction of the first carried column.
    pub col_first: usize,
}

impl HessianRows {
    /// 1 + m + p c.
    pub fn blocks(&self) -> usize {
        1 + self.directions + self.rows * self.cols
    }

    /// True when the rows and columns lie inside the directions.
    pub fn is_valid(&self) -> bool {
        self.first + self.rows <= self.directions && self.col_first + self.cols <= self.directions
    }
}

/// g'''(a) from g(a), g'(a) and g''(a), in closed form per activation (SoftPlus:
/// beta^2 s (1 - s)(1 - 2 s) = g'' beta (1 - 2 g'); tanh: g' (6 g^2 - 2); cos: -g').
#[inline(always)]
fn third_derivative(act: Activation, g: f64, d: f64, dd: f64) -> f64 {
    match act {
        Activation::Softplus { beta } => dd * beta * (1.0 - 2.0 * d),
        Activation::Tanh => d * (6.0 * g * g - 2.0),
        Activation::Cos => -d,
        Activation::Relu | Activation::Linear => 0.0,
    }
}

impl JetActivation {
    /// The second-order forward ([`lagrangian_layer2`]): the first-order forward (block 0
    /// g(a), every other block g'(a) z) plus g''(a) z[first + r] z[col_first + j] on the
    /// Hessian blocks;
    /// returns (out, [g', g'', g''']), the derivatives empty for the linear activation.
    fn forward2<T: Real>(
        &self,
        z: &[T],
        bias: Option<&[T]>,
        width: usize,
        rows: usize,
        h: HessianRows,
    ) -> (Vec<T>, [Vec<f64>; 3]) {
        let (mut out, d, dd) = self.forward(z, bias, width, rows);
        if d.is_empty() {
            return (out, [d, dd, Vec::new()]);
        }
        let zb = |j: usize| &z[j * rows..(j + 1) * rows];
        for r in 0..h.rows {
            let zr = zb(1 + h.first + r);
            for c in 0..h.cols {
                let zk = zb(1 + h.col_first + c);
                let j = 1 + h.directions + r * h.cols + c;
                let o = &mut out[j * rows..(j + 1) * rows];
                for i in 0..rows {
                    o[i] = T::of64(o[i].to64() + zr[i].to64() * zk[i].to64() * dd[i]);
                }
            }
        }
        let ddd = (0..rows)
            .map(|i| third_derivative(self.activation, out[i].to64(), d[i], dd[i]))
            .collect();
        (out, [d, dd, ddd])
    }

    /// (dz, dbias) of [`JetActivation::forward2`] from the output gradient `g` (blocks G
    /// as z's):
    ///
    /// ```text
    /// dz[0]    = G[0] g' + g'' sum_{blocks b >= 1} G[b] z[b] + g''' sum_r s_r z[first + r],
    ///            s_r = sum_j G[r, j] z[col_first + j]
    /// dz[k]    = G[k] g' + g'' (sum_r G[r, k - col_first] z[first + r] + [k = first + r] s_r)
    /// dz[r, j] = G[r, j] g'
    /// ```
    fn backward2<T: Real>(
        &self,
        z: &[T],
        [d, dd, ddd]: [&[f64]; 3],
        g: &[T],
        width: usize,
        rows: usize,
        h: HessianRows,
    ) -> (Vec<T>, Vec<T>) {
        if d.is_empty() {
            return self.backward(z, (d, dd), g, width, rows);
        }
        let (m, blocks) = (h.directions, h.blocks());
        let zb = |j: usize| &z[j * rows..(j + 1) * rows];
        let gb = |j: usize| &g[j * rows..(j + 1) * rows];
        let (mut acc1, mut acc2) = (vec![0.0f64; rows], vec![0.0f64; rows]);
        // jacc[k]: the g'' factor of dz[k].
        let mut jacc = vec![0.0f64; m * rows];
        let mut s = vec![0.0f64; rows];
        for j in 1..blocks {
            let (gj, zj) = (gb(j), zb(j));
            for i in 0..rows {
                acc1[i] += gj[i].to64() * zj[i].to64();
            }
        }
        for r in 0..h.rows {
            let zr = zb(1 + h.first + r);
            s.fill(0.0);
            for c in 0..h.cols {
                let k = h.col_first + c;
                let (gj, zk) = (gb(1 + m + r * h.cols + c), zb(1 + k));
                let ja = &mut jacc[k * rows..(k + 1) * rows];
                for i in 0..rows {
                    s[i] += gj[i].to64() * zk[i].to64();
                    ja[i] += gj[i].to64() * zr[i].to64();
                }
            }
            let ja = &mut jacc[(h.first + r) * rows..(h.first + r + 1) * rows];
            for i in 0..rows {
                acc2[i] += s[i] * zr[i].to64();
                ja[i] += s[i];
            }
        }
        let mut db = vec![0.0f64; width];
        let mut dz = Vec::with_capacity(z.len());
        let g0 = gb(0);
        for i in 0..rows {
            let v = g0[i].to64() * d[i] + dd[i] * acc1[i] + ddd[i] * acc2[i];
            db[i % width] += v;
            dz.push(T::of64(v));
        }
        for k in 0..m {
            let (gk, ja) = (gb(1 + k), &jacc[k * rows..(k + 1) * rows]);
            dz.extend((0..rows).map(|i| T::of64(gk[i].to64() * d[i] + dd[i] * ja[i])));
        }
        for j in 1 + m..blocks {
            let gj = gb(j);
            dz.extend((0..rows).map(|i| T::of64(gj[i].to64() * d[i])));
        }
        (dz, db.into_iter().map(T::of64).collect())
    }
}

/// lhs (m x k) rhs (k x n) as a new row-major m x n matrix, each operand given with its
/// element strides (row, column), so transposes cost nothing: the gemm candle's matmul
/// calls, without candle's autograd node around it or the zeroing of the destination.
fn matmul_new<T: Real>(
    m: usize,
    n: usize,
    k: usize,
    lhs: &[T],
    (lrs, lcs): (usize, usize),
    rhs: &[T],
    (rrs, rcs): (usize, usize),
) -> Vec<T> {
    assert!(m > 0 && n > 0 && k > 0, "empty matmul {m}x{k} by {k}x{n}");
    assert!(
        (m - 1) * lrs + (k - 1) * lcs < lhs.len(),
        "matmul lhs too short"
    );
    assert!(
        (k - 1) * rrs + (n - 1) * rcs < rhs.len(),
        "matmul rhs too short"
    );
    let threads = candle_core::utils::get_num_threads();
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    let mut dst: Vec<T> = Vec::with_capacity(m * n);
    // SAFETY: the asserts above keep every element gemm reads (lhs, rhs) inside the
    // slices, and it writes the m x n contiguous rows of dst's capacity; read_dst is false,
    // so gemm never reads dst (its uninitialised values are not used), and it writes every
    // element, so dst holds m * n initialised values afterwards.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs.as_ptr(),
            lcs as isize,
            lrs as isize,
            rhs.as_ptr(),
            rcs as isize,
            rrs as isize,
            T::of64(0.0),
            T::of64(1.0),
            false,
            false,
            false,
            parallelism,
        );
        dst.set_len(m * n);
    }
    dst
}

/// A whole Lagrangian layer over a stacked jet as one autograd node:
/// out = [g(a); g'(a) z[1..]] with z = x W^T (one gemm over all (1 + m) batch rows),
/// a = z[0] + bias + shift ([`JetActivation`]); backward dz from [`JetActivation`], then
/// dx = dz W, dW = dz^T x, dbias = sum_batch dz[0].
///
/// Composed from candle ops the same layer is a reshape, a transpose, a matmul, a reshape
/// and the activation, and candle's backward allocates a zeroed gradient and adds into it
/// for each of them; here the only such gradient is the input's. The pre-activations z
/// (as candle's graph would keep them) and g'(a), g''(a) are kept for the backward.
struct LayerOp {
    act: JetActivation,
    /// `Some` for a second-order jet ([`HessianRows`]).
    hessian: Option<HessianRows>,
    saved: std::sync::Mutex<Option<Saved>>,
}

/// What [`LayerOp`]'s forward keeps for its backward.
struct Saved {
    z: CpuStorage,
    d: Vec<f64>,
    dd: Vec<f64>,
    /// g'''(a), for a second-order jet only.
    ddd: Vec<f64>,
}

impl LayerOp {
    /// (1 + m, batch, inputs, outputs) of x (1 + m, batch, inputs) and W (outputs, inputs).
    fn dims(
        &self,
        x: &Layout,
        w: &Layout,
        bias: Option<&Layout>,
    ) -> Result<(usize, usize, usize, usize)> {
        let (m, b, i) = x.shape().dims3()?;
        let (o, wi) = w.shape().dims2()?;
        if let Some(h) = self.hessian {
            if h.blocks() != m || !h.is_valid() {
                candle_core::bail!(
                    "lagrangian-layer: input {:?} is not a jet of {h:?}",
                    x.shape()
                );
            }
        }
        if wi != i || bias.is_some_and(|l| l.shape().dims() != [o]) {
            candle_core::bail!(
                "lagrangian-layer: input {:?}, weight {:?}, bias {:?}",
                x.shape(),
                w.shape(),
                bias.map(|l| l.shape())
            );
        }
        Ok((m, b, i, o))
    }

    fn fwd_typed<T: Real>(
        &self,
        x: &[T],
        w: &[T],
        bias: Option<&[T]>,
        (m, b, i, o): (usize, usize, usize, usize),
    ) -> (Vec<T>, Vec<T>, [Vec<f64>; 3]) {
        let rows = m * b;
        let z = matmul_new(rows, o, i, x, (i, 1), w, (1, i));
        let (out, derivs) = match self.hessian {
            None => {
                let (out, d, dd) = self.act.forward(&z, bias, o, b * o);
                (out, [d, dd, Vec::new()])
            }
            Some(h) => self.act.forward2(&z, bias, o, b * o, h),
        };
        (z, out, derivs)
    }

    #[allow(clippy::type_complexity)]
    #[allow(clippy::too_many_arguments)]
    fn bwd_typed<T: Real>(
        &self,
        x: &[T],
        w: &[T],
        z: &[T],
        derivs: [&[f64]; 3],
        g: &[T],
        (m, b, i, o): (usize, usize, usize, usize),
        need_dx: bool,
    ) -> (Option<Vec<T>>, Vec<T>, Vec<T>) {
        let rows = m * b;
        let (dz, db) = match self.hessian {
            None => self.act.backward(z, (derivs[0], derivs[1]), g, o, b * o),
            Some(h) => self.act.backward2(z, derivs, g, o, b * o, h),
        };
        let dx = need_dx.then(|| matmul_new(rows, i, o, &dz, (o, 1), w, (i, 1)));
        let dw = matmul_new(o, i, rows, &dz, (1, o), x, (i, 1));
        (dx, dw, db)
    }

    fn fwd_storage(
        &self,
        x: (&CpuStorage, &Layout),
        w: (&CpuStorage, &Layout),
        bias: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape)> {
        let dims = self.dims(x.1, w.1, bias.map(|b| b.1))?;
        let name = "lagrangian-layer";
        macro_rules! run {
            ($t:ty, $v:ident) => {{
                let bs = bias.map(|(s, l)| slice::<$t>(s, l, name)).transpose()?;
                let (z, out, derivs) =
                    self.fwd_typed::<$t>(slice(x.0, x.1, name)?, slice(w.0, w.1, name)?, bs, dims);
                (CpuStorage::$v(z), CpuStorage::$v(out), derivs)
            }};
        }
        let (z, out, [d, dd, ddd]) = match x.0 {
            CpuStorage::F32(_) => run!(f32, F32),
            CpuStorage::F64(_) => run!(f64, F64),
            other => {
                return Err(candle_core::Error::UnsupportedDTypeForOp(
                    other.dtype(),
                    name,
                ))
            }
        };
        *self
            .saved
            .lock()
            .map_err(|_| candle_core::Error::Msg(format!("{name}: poisoned")))? =
            Some(Saved { z, d, dd, ddd });
        Ok((out, Shape::from((dims.0, dims.1, dims.3))))
    }

    fn bwd_tensors(
        &self,
        x: &Tensor,
        w: &Tensor,
        has_bias: bool,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Tensor, Option<Tensor>)> {
        let name = "lagrangian-layer";
        let grad = grad.contiguous()?;
        let guard = self
            .saved
            .lock()
            .map_err(|_| candle_core::Error::Msg(format!("{name}: poisoned")))?;
        let saved = guard
            .as_ref()
            .ok_or_else(|| candle_core::Error::Msg(format!("{name}: backward before forward")))?;
        let (xs, xl) = x.storage_and_layout();
        let (ws, wl) = w.storage_and_layout();
        let (gs, gl) = grad.storage_and_layout();
        use candle_core::Storage::Cpu;
        let (Cpu(xs), Cpu(ws), Cpu(gs)) = (&*xs, &*ws, &*gs) else {
            candle_core::bail!("{name}: cpu tensors only");
        };
        let dims = self.dims(xl, wl, None)?;
        let dev = x.device();
        let zl = Layout::contiguous(Shape::from((dims.0, dims.1, dims.3)));
        macro_rules! run {
            ($t:ty) => {{
                let (dx, dw, db) = self.bwd_typed::<$t>(
                    slice(xs, xl, name)?,
                    slice(ws, wl, name)?,
                    slice(&saved.z, &zl, name)?,
                    [&saved.d, &saved.dd, &saved.ddd],
                    slice(gs, gl, name)?,
                    dims,
                    // The first layer's input (features of q) needs no gradient: skip its
                    // gemm and candle's accumulation of it.
                    x.track_op(),
                );
                (
                    dx.map(|dx| Tensor::from_vec(dx, x.shape(), dev))
                        .transpose()?,
                    Tensor::from_vec(dw, w.shape(), dev)?,
                    has_bias
                        .then(|| Tensor::from_vec(db, dims.3, dev))
                        .transpose()?,
                )
            }};
        }
        Ok(match xs {
            CpuStorage::F32(_) => run!(f32),
            CpuStorage::F64(_) => run!(f64),
            other => {
                return Err(candle_core::Error::UnsupportedDTypeForOp(
                    other.dtype(),
                    name,
                ))
            }
        })
    }
}

impl CustomOp2 for LayerOp {
    fn name(&self) -> &'static str {
        "lagrangian-layer"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.fwd_storage((s1, l1), (s2, l2), None)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, _) = self.bwd_tensors(x, w, false, grad)?;
        Ok((dx, Some(dw)))
    }
}

impl CustomOp3 for LayerOp {
    fn name(&self) -> &'static str {
        "lagrangian-layer"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.fwd_storage((s1, l1), (s2, l2), Some((s3, l3)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, db) = self.bwd_tensors(x, w, true, grad)?;
        Ok((dx, Some(dw), db))
    }
}

/// A Lagrangian layer on a stacked jet `x` (1 + m, batch, inputs) as one differentiable
/// op ([`LayerOp`]): [g(a); g'(a) (dx/dq W^T)] with a = x[0] W^T + bias + shift, for a
/// weight (outputs, inputs). CPU, f32 or f64.
pub fn lagrangian_layer(
    x: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    activation: Activation,
    shift: f64,
) -> Result<Tensor> {
    if !fused_on(x) {
        return layer_composed(x, weight, bias, activation, shift);
    }
    layer_op(x, weight, bias, activation, shift, None)
}

/// [`lagrangian_layer`] composed of candle ops, for devices without the fused kernel:
/// z = x W^T over all (1 + m) batch rows, a = z[0] + bias + shift, [g(a); g'(a) z[1..]].
fn layer_composed(
    x: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    activation: Activation,
    shift: f64,
) -> Result<Tensor> {
    let (m, b, i) = x.dims3()?;
    let o = weight.dim(0)?;
    let z = x
        .reshape((m * b, i))?
        .matmul(&weight.t()?)?
        .reshape((m, b, o))?;
    let mut a = z.get(0)?;
    if let Some(bias) = bias {
        a = a.broadcast_add(bias)?;
    }
    if shift != 0.0 {
        a = a.affine(1.0, shift)?;
    }
    let (g, d) = activation
        .eval(&a)
        .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    let jac = z.narrow(0, 1, m - 1)?;
    let jac = match d {
        Some(d) => jac.broadcast_mul(&d.unsqueeze(0)?)?,
        None => jac,
    };
    Tensor::cat(&[&g.unsqueeze(0)?, &jac], 0)
}

/// A Lagrangian layer on a second-order stacked jet `x` (1 + m + p c, batch, inputs)
/// ([`HessianRows`]) as one differentiable op: with z = x W^T and a = z[0] + bias + shift,
///
/// ```text
/// out[0] = g(a),  out[k] = g'(a) z[k],
/// out[r, j] = g'(a) z[r, j] + g''(a) z[first + r] z[col_first + j]
/// ```
///
/// (the chain rule to second order); the backward needs g'''(a) as well. CPU, f32 or f64.
pub fn lagrangian_layer2(
    x: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    activation: Activation,
    shift: f64,
    hessian: HessianRows,
) -> Result<Tensor> {
    layer_op(x, weight, bias, activation, shift, Some(hessian))
}

fn layer_op(
    x: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    activation: Activation,
    shift: f64,
    hessian: Option<HessianRows>,
) -> Result<Tensor> {
    let x = x.contiguous()?;
    let op = LayerOp {
        act: JetActivation { activation, shift },
        hessian,
        saved: std::sync::Mutex::new(None),
    };
    match bias {
        Some(b) => x.apply_op3(weight, b, op),
        None => x.apply_op2(weight, op),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    /// Any tensor's values as f64, flattened.
    pub(crate) fn host(t: &Tensor) -> Vec<f64> {
        t.flatten_all()
            .unwrap()
            .to_dtype(DType::F64)
            .unwrap()
            .to_vec1()
            .unwrap()
    }

    /// The strided gemm call for every shape kind the layers use (small inner or outer
    /// dimensions: a 2-dof network's first layer and heads), with either operand
    /// transposed, against the plain triple loop.
    #[test]
    fn matmul_matches_the_triple_loop_for_every_shape_and_layout() {
        let shapes = [
            (1536, 64, 2),
            (1536, 2, 64),
            (2, 64, 1536),
            (64, 4, 1536),
            (3, 3, 3),
            (1, 7, 1),
            (40, 33, 17),
        ];
        for (m, n, k) in shapes {
            for (lt, rt) in [(false, false), (true, false), (false, true), (true, true)] {
                let a = data(m * k, 0.3);
                let b = data(k * n, 0.8);
                // Element (i, p) of lhs at i * lrs + p * lcs, stored row- or column-major.
                let ls = if lt { (1, m) } else { (k, 1) };
                let rs = if rt { (1, k) } else { (n, 1) };
                let want: Vec<f64> = (0..m * n)
                    .map(|t| {
                        let (i, j) = (t / n, t % n);
                        (0..k)
                            .map(|p| a[i * ls.0 + p * ls.1] * b[p * rs.0 + j * rs.1])
                            .sum()
                    })
                    .collect();
                let got = matmul_new(m, n, k, &a, ls, &b, rs);
                for (x, y) in got.iter().zip(&want) {
                    assert!(
                        (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                        "{m}x{n}x{k} {lt} {rt}: {x} vs {y}"
                    );
                }
                let (a32, b32): (Vec<f32>, Vec<f32>) = (
                    a.iter().map(|&v| v as f32).collect(),
                    b.iter().map(|&v| v as f32).collect(),
                );
                let got = matmul_new(m, n, k, &a32, ls, &b32, rs);
                for (x, y) in got.iter().zip(&want) {
                    let x = f64::from(*x);
                    assert!(
                        (x - y).abs() <= 1e-5 * (k as f64).sqrt() * (1.0 + y.abs()),
                        "f32 {m}x{n}x{k} {lt} {rt}: {x} vs {y}"
                    );
                }
            }
        }
    }

    fn data(len: usize, k: f64) -> Vec<f64> {
        (0..len)
            .map(|i| ((i as f64 * 0.77 + k) * 1.3).sin() * 1.7)
            .collect()
    }

    /// Value and the gradients of a weighted sum of the output with respect to input,
    /// weight and bias equal the composed candle ops': to round-off in f64, and in f32 (the
    /// polynomial SoftPlus and tanh) to f32 resolution.
    #[test]
    fn fused_layer_matches_composed_ops_and_their_gradients() {
        let (m, b, i, o) = (4, 5, 3, 6);
        for act in [
            Activation::Tanh,
            Activation::SOFTPLUS,
            Activation::Softplus { beta: 2.5 },
            Activation::Cos,
            Activation::Linear,
        ] {
            for dtype in [DType::F64, DType::F32] {
                let mk = |v: Vec<f64>, shape: &[usize]| {
                    Var::from_tensor(
                        &Tensor::from_vec(v, shape, &Device::Cpu)
                            .unwrap()
                            .to_dtype(dtype)
                            .unwrap(),
                    )
                    .unwrap()
                };
                let x = mk(data(m * b * i, 0.1), &[m, b, i]);
                let w = mk(data(o * i, 0.5), &[o, i]);
                let bias = mk(data(o, 0.9), &[o]);
                let weights = Tensor::from_vec(data(m * b * o, 2.0), (m, b, o), &Device::Cpu)
                    .unwrap()
                    .to_dtype(dtype)
                    .unwrap();
                let run = |fused: bool| {
                    let y = if fused {
                        lagrangian_layer(&x, &w, Some(&bias), act, 0.3).unwrap()
                    } else {
                        // The candle ops of other devices ([`layer_composed`]).
                        composed_ops(|| lagrangian_layer(&x, &w, Some(&bias), act, 0.3).unwrap())
                    };
                    let loss = (&y * &weights).unwrap().sum_all().unwrap();
                    let g = loss.backward().unwrap();
                    [
                        host(&y),
                        host(g.get(&x).unwrap()),
                        host(g.get(&w).unwrap()),
                        host(g.get(&bias).unwrap()),
                    ]
                };
                let (f, c) = (run(true), run(false));
                let tol = if dtype == DType::F64 { 1e-13 } else { 1e-5 };
                for (what, (a, b)) in ["value", "dx", "dW", "dbias"].iter().zip(f.iter().zip(&c)) {
                    for (p, q) in a.iter().zip(b) {
                        assert!(
                            (p - q).abs() <= tol * (1.0 + q.abs()),
                            "{act} {dtype:?} {what}: fused {p} composed {q}"
                        );
                    }
                }
            }
        }
    }
}
