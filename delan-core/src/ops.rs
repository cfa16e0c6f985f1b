//! Fused tensor ops candle lacks.
use crate::activation::Activation;
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use std::mem::MaybeUninit;

/// softplus(x) = log(1 + exp(x)) in one pass, with backward grad * sigmoid(x).
///
/// candle has no softplus; composing it from relu, abs, exp and log costs seven passes
/// over memory and seven autograd nodes per layer.
struct Softplus;

fn softplus_scalar(x: f64) -> f64 {
    x.max(0.0) + crate::activation::log1p((-x.abs()).exp())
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

/// softplus(x) = log(1 + exp(x)), differentiable.
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    x.apply_op1(Softplus)
}

/// The elementwise half of a Lagrangian layer over a stacked jet (thesis eq. 3.11):
/// for pre-activations `z` (1 + m, batch, width), z[0] = h W^T and z[k] = (dh/dx_k) W^T,
///
/// ```text
/// out[0] = g(a),  out[k] = g'(a) z[k]   (k = 1..m),   a = z[0] + bias + shift
/// ```
///
/// in one pass, with the backward
/// dz[0] = G[0] g'(a) + g''(a) sum_k G[k] z[k], dz[k] = G[k] g'(a), dbias = sum_batch dz[0].
///
/// Composed from candle ops this is a broadcast add, the activation and its derivative,
/// m copies of g'(a) and a multiply, each with its autograd node; here it is one node.
/// In f32 the SoftPlus and tanh come from the branch-free polynomial exp of
/// [`crate::fastmath`] (evaluated in f64, relative error below 1e-14 before rounding to
/// f32); f64 uses the same libm formulas as [`Activation::eval_scalar`].
struct JetActivation {
    activation: Activation,
    shift: f64,
}

/// Runs `$body` with `$f` bound to the closure a -> (g(a), g'(a), g''(a)) of `$act`: the
/// polynomial exp ([`crate::fastmath`]) for SoftPlus and tanh when `$fast` (f32), libm
/// otherwise; one match per call, not per element, so the element loops vectorise.
macro_rules! with_activation {
    ($act:expr, $fast:expr, $fma:literal, |$f:ident| $body:expr) => {
        match ($act, $fast) {
            (Activation::Tanh, true) => {
                let $f = |a: f64| {
                    let (t, d) = crate::fastmath::tanh_and_derivative::<$fma>(a);
                    (t, d, -2.0 * t * d)
                };
                $body
            }
            (Activation::Softplus { beta }, true) => {
                let $f = move |a: f64| {
                    let (sp, s) = crate::fastmath::softplus_and_sigmoid::<$fma>(beta, a);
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

/// Forward of block 0 (see [`JetActivation`]): `out0` = g(a), `d` = g'(a) with
/// a = z0 + c (c: bias + shift per column).
#[inline(always)]
fn fwd_rows<T: Real>(
    f: impl Fn(f64) -> (f64, f64, f64),
    z0: &[T],
    c: &[f64],
    out0: &mut [MaybeUninit<T>],
    d: &mut [MaybeUninit<f64>],
) {
    let w = c.len();
    for ((zr, or), dr) in z0
        .chunks_exact(w)
        .zip(out0.chunks_exact_mut(w))
        .zip(d.chunks_exact_mut(w))
    {
        for j in 0..w {
            let (g, dg, _) = f(zr[j].to64() + c[j]);
            or[j].write(T::of64(g));
            dr[j].write(dg);
        }
    }
}

/// Backward of block 0: `dz0` = G0 g'(a) + g''(a) acc, `d` = g'(a), `db` += dz0 per column.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn bwd_rows<T: Real>(
    f: impl Fn(f64) -> (f64, f64, f64),
    z0: &[T],
    c: &[f64],
    g0: &[T],
    acc: &[f64],
    dz0: &mut [MaybeUninit<T>],
    d: &mut [MaybeUninit<f64>],
    db: &mut [f64],
) {
    let w = c.len();
    for (r, (dzr, dr)) in dz0
        .chunks_exact_mut(w)
        .zip(d.chunks_exact_mut(w))
        .enumerate()
    {
        let o = r * w;
        for j in 0..w {
            let (_, dg, ddg) = f(z0[o + j].to64() + c[j]);
            dr[j].write(dg);
            let v = g0[o + j].to64() * dg + ddg * acc[o + j];
            dzr[j].write(T::of64(v));
            db[j] += v;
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
) {
    with_activation!(act, T::FAST, true, |f| fwd_rows(f, z0, c, out0, d))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn bwd_rows_avx2<T: Real>(
    act: Activation,
    z0: &[T],
    c: &[f64],
    g0: &[T],
    acc: &[f64],
    dz0: &mut [MaybeUninit<T>],
    d: &mut [MaybeUninit<f64>],
    db: &mut [f64],
) {
    with_activation!(act, T::FAST, true, |f| bwd_rows(
        f, z0, c, g0, acc, dz0, d, db
    ))
}

/// [`fwd_rows`] of `act`, with AVX2 and FMA where the CPU has them.
fn fwd_rows_dispatch<T: Real>(
    act: Activation,
    z0: &[T],
    c: &[f64],
    out0: &mut [MaybeUninit<T>],
    d: &mut [MaybeUninit<f64>],
) {
    #[cfg(target_arch = "x86_64")]
    if avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { fwd_rows_avx2(act, z0, c, out0, d) };
    }
    with_activation!(act, T::FAST, false, |f| fwd_rows(f, z0, c, out0, d))
}

/// [`bwd_rows`] of `act`, with AVX2 and FMA where the CPU has them.
#[allow(clippy::too_many_arguments)]
fn bwd_rows_dispatch<T: Real>(
    act: Activation,
    z0: &[T],
    c: &[f64],
    g0: &[T],
    acc: &[f64],
    dz0: &mut [MaybeUninit<T>],
    d: &mut [MaybeUninit<f64>],
    db: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    if avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { bwd_rows_avx2(act, z0, c, g0, acc, dz0, d, db) };
    }
    with_activation!(act, T::FAST, false, |f| bwd_rows(
        f, z0, c, g0, acc, dz0, d, db
    ))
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
fn slice<'a, T: Real>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [T]> {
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

    /// Block 0 gets g(a) and keeps g'(a), which multiplies the other blocks.
    fn forward<T: Real>(&self, z: &[T], bias: Option<&[T]>, width: usize, rows: usize) -> Vec<T> {
        let c = self.column_constants(bias, width);
        let len = z.len();
        let mut out = Vec::with_capacity(len);
        let (out0, rest) = out.spare_capacity_mut()[..len].split_at_mut(rows);
        let (z0, zr) = z.split_at(rows);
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
            let mut d = Vec::with_capacity(rows);
            fwd_rows_dispatch(
                self.activation,
                z0,
                &c,
                out0,
                &mut d.spare_capacity_mut()[..rows],
            );
            // SAFETY: fwd_rows wrote all `rows` elements (rows is a multiple of width).
            unsafe { d.set_len(rows) };
            for (o, zk) in rest.chunks_exact_mut(rows).zip(zr.chunks_exact(rows)) {
                for i in 0..rows {
                    o[i].write(T::of64(d[i] * zk[i].to64()));
                }
            }
        }
        // SAFETY: block 0 (rows elements) and the len - rows elements after it were
        // written above (len is a multiple of rows).
        unsafe { out.set_len(len) };
        out
    }

    /// (dz, dbias) from the output gradient `g` (see the type's doc).
    fn backward<T: Real>(
        &self,
        z: &[T],
        bias: Option<&[T]>,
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
        let c = self.column_constants(bias, width);
        let (z0, zr) = z.split_at(rows);
        let (g0, gr) = g.split_at(rows);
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
        let mut d = Vec::with_capacity(rows);
        bwd_rows_dispatch(
            self.activation,
            z0,
            &c,
            g0,
            &acc,
            dz0,
            &mut d.spare_capacity_mut()[..rows],
            &mut db,
        );
        // SAFETY: bwd_rows wrote all `rows` elements (rows is a multiple of width).
        unsafe { d.set_len(rows) };
        for (o, gk) in dzr.chunks_exact_mut(rows).zip(gr.chunks_exact(rows)) {
            for i in 0..rows {
                o[i].write(T::of64(d[i] * gk[i].to64()));
            }
        }
        // SAFETY: block 0 by bwd_rows, the other len - rows elements by the loop above.
        unsafe { dz.set_len(len) };
        (dz, db.into_iter().map(T::of64).collect())
    }

    fn fwd_storage(
        &self,
        z: &CpuStorage,
        lz: &Layout,
        bias: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape)> {
        let (_, b, w) = lz.shape().dims3()?;
        let rows = b * w;
        let out = match z {
            CpuStorage::F32(_) => {
                let bs = bias
                    .map(|(s, l)| slice::<f32>(s, l, "jet-activation"))
                    .transpose()?;
                CpuStorage::F32(self.forward(slice(z, lz, "jet-activation")?, bs, w, rows))
            }
            CpuStorage::F64(_) => {
                let bs = bias
                    .map(|(s, l)| slice::<f64>(s, l, "jet-activation"))
                    .transpose()?;
                CpuStorage::F64(self.forward(slice(z, lz, "jet-activation")?, bs, w, rows))
            }
            other => {
                return Err(candle_core::Error::UnsupportedDTypeForOp(
                    other.dtype(),
                    "jet-activation",
                ))
            }
        };
        Ok((out, lz.shape().clone()))
    }

    fn bwd_tensors(
        &self,
        z: &Tensor,
        bias: Option<&Tensor>,
        grad: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let (_, b, w) = z.dims3()?;
        let rows = b * w;
        let z = z.contiguous()?;
        let grad = grad.contiguous()?;
        let bias = bias.map(|t| t.contiguous()).transpose()?;
        let (zs, zl) = z.storage_and_layout();
        let (gs, gl) = grad.storage_and_layout();
        let bsl = bias.as_ref().map(|t| t.storage_and_layout());
        let (zs, gs) = match (&*zs, &*gs) {
            (candle_core::Storage::Cpu(a), candle_core::Storage::Cpu(b)) => (a, b),
            _ => candle_core::bail!("jet-activation: cpu tensors only"),
        };
        let bsl = match &bsl {
            Some((s, l)) => match &**s {
                candle_core::Storage::Cpu(s) => Some((s, *l)),
                _ => candle_core::bail!("jet-activation: cpu tensors only"),
            },
            None => None,
        };
        let dev = z.device();
        macro_rules! run {
            ($t:ty) => {{
                let bs = bsl
                    .map(|(s, l)| slice::<$t>(s, l, "jet-activation"))
                    .transpose()?;
                let (dz, db) = self.backward::<$t>(
                    slice(zs, zl, "jet-activation")?,
                    bs,
                    slice(gs, gl, "jet-activation")?,
                    w,
                    rows,
                );
                (
                    Tensor::from_vec(dz, z.shape(), dev)?,
                    Tensor::from_vec(db, w, dev)?,
                )
            }};
        }
        Ok(match zs {
            CpuStorage::F32(_) => run!(f32),
            CpuStorage::F64(_) => run!(f64),
            other => {
                return Err(candle_core::Error::UnsupportedDTypeForOp(
                    other.dtype(),
                    "jet-activation",
                ))
            }
        })
    }
}

impl CustomOp1 for JetActivation {
    fn name(&self) -> &'static str {
        "jet-activation"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        self.fwd_storage(s, l, None)
    }

    fn bwd(&self, z: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(self.bwd_tensors(z, None, grad)?.0))
    }
}

impl CustomOp2 for JetActivation {
    fn name(&self) -> &'static str {
        "jet-activation"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        if l2.shape().dims() != [l1.shape().dims3()?.2] {
            candle_core::bail!(
                "jet-activation: bias {:?} for pre-activations {:?}",
                l2.shape(),
                l1.shape()
            );
        }
        self.fwd_storage(s1, l1, Some((s2, l2)))
    }

    fn bwd(
        &self,
        z: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (dz, db) = self.bwd_tensors(z, Some(bias), grad)?;
        Ok((Some(dz), Some(db)))
    }
}

/// A Lagrangian layer's activation over a stacked jet of pre-activations `z`
/// (1 + m, batch, width): [g(a); g'(a) z[1..]] with a = z[0] + bias + shift, differentiable
/// in `z` and `bias` (see [`JetActivation`]). CPU only.
pub fn jet_activation(
    z: &Tensor,
    bias: Option<&Tensor>,
    activation: Activation,
    shift: f64,
) -> Result<Tensor> {
    let op = JetActivation { activation, shift };
    match bias {
        Some(b) => z.apply_op2(b, op),
        None => z.apply_op1(op),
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
/// for each of them; here the only such gradient is the input's. The pre-activations z are
/// kept (as candle's graph would keep them) for the backward.
struct LayerOp {
    act: JetActivation,
    z: std::sync::Mutex<Option<CpuStorage>>,
}

impl LayerOp {
    /// (1 + m, batch, inputs, outputs) of x (1 + m, batch, inputs) and W (outputs, inputs).
    fn dims(x: &Layout, w: &Layout, bias: Option<&Layout>) -> Result<(usize, usize, usize, usize)> {
        let (m, b, i) = x.shape().dims3()?;
        let (o, wi) = w.shape().dims2()?;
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
    ) -> (Vec<T>, Vec<T>) {
        let rows = m * b;
        let z = matmul_new(rows, o, i, x, (i, 1), w, (1, i));
        let out = self.act.forward(&z, bias, o, b * o);
        (z, out)
    }

    #[allow(clippy::type_complexity)]
    fn bwd_typed<T: Real>(
        &self,
        x: &[T],
        w: &[T],
        bias: Option<&[T]>,
        z: &[T],
        g: &[T],
        (m, b, i, o): (usize, usize, usize, usize),
    ) -> (Vec<T>, Vec<T>, Vec<T>) {
        let rows = m * b;
        let (dz, db) = self.act.backward(z, bias, g, o, b * o);
        let dx = matmul_new(rows, i, o, &dz, (o, 1), w, (i, 1));
        let dw = matmul_new(o, i, rows, &dz, (1, o), x, (i, 1));
        (dx, dw, db)
    }

    fn fwd_storage(
        &self,
        x: (&CpuStorage, &Layout),
        w: (&CpuStorage, &Layout),
        bias: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape)> {
        let dims = Self::dims(x.1, w.1, bias.map(|b| b.1))?;
        let name = "lagrangian-layer";
        macro_rules! run {
            ($t:ty, $v:ident) => {{
                let bs = bias.map(|(s, l)| slice::<$t>(s, l, name)).transpose()?;
                let (z, out) =
                    self.fwd_typed::<$t>(slice(x.0, x.1, name)?, slice(w.0, w.1, name)?, bs, dims);
                (CpuStorage::$v(z), CpuStorage::$v(out))
            }};
        }
        let (z, out) = match x.0 {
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
            .z
            .lock()
            .map_err(|_| candle_core::Error::Msg(format!("{name}: poisoned")))? = Some(z);
        Ok((out, Shape::from((dims.0, dims.1, dims.3))))
    }

    fn bwd_tensors(
        &self,
        x: &Tensor,
        w: &Tensor,
        bias: Option<&Tensor>,
        grad: &Tensor,
    ) -> Result<(Tensor, Tensor, Option<Tensor>)> {
        let name = "lagrangian-layer";
        let grad = grad.contiguous()?;
        let guard = self
            .z
            .lock()
            .map_err(|_| candle_core::Error::Msg(format!("{name}: poisoned")))?;
        let z = guard
            .as_ref()
            .ok_or_else(|| candle_core::Error::Msg(format!("{name}: backward before forward")))?;
        let (xs, xl) = x.storage_and_layout();
        let (ws, wl) = w.storage_and_layout();
        let (gs, gl) = grad.storage_and_layout();
        let bsl = bias.map(|t| t.storage_and_layout());
        use candle_core::Storage::Cpu;
        let (Cpu(xs), Cpu(ws), Cpu(gs)) = (&*xs, &*ws, &*gs) else {
            candle_core::bail!("{name}: cpu tensors only");
        };
        let bs = match &bsl {
            Some((s, l)) => match &**s {
                Cpu(s) => Some((s, *l)),
                _ => candle_core::bail!("{name}: cpu tensors only"),
            },
            None => None,
        };
        let dims = Self::dims(xl, wl, bs.map(|b| b.1))?;
        let dev = x.device();
        let zl = Layout::contiguous(Shape::from((dims.0, dims.1, dims.3)));
        macro_rules! run {
            ($t:ty) => {{
                let bsl = bs.map(|(s, l)| slice::<$t>(s, l, name)).transpose()?;
                let (dx, dw, db) = self.bwd_typed::<$t>(
                    slice(xs, xl, name)?,
                    slice(ws, wl, name)?,
                    bsl,
                    slice(z, &zl, name)?,
                    slice(gs, gl, name)?,
                    dims,
                );
                (
                    Tensor::from_vec(dx, x.shape(), dev)?,
                    Tensor::from_vec(dw, w.shape(), dev)?,
                    bias.map(|b| Tensor::from_vec(db, b.shape(), dev))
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
        let (dx, dw, _) = self.bwd_tensors(x, w, None, grad)?;
        Ok((Some(dx), Some(dw)))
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
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, db) = self.bwd_tensors(x, w, Some(bias), grad)?;
        Ok((Some(dx), Some(dw), db))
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
    let x = x.contiguous()?;
    let op = LayerOp {
        act: JetActivation { activation, shift },
        z: std::sync::Mutex::new(None),
    };
    match bias {
        Some(b) => x.apply_op3(weight, b, op),
        None => x.apply_op2(weight, op),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    /// The layer of candle ops the fused op replaces: z = x W^T, a = z[0] + b + shift,
    /// [g(a); g'(a) z[1..]].
    fn composed(x: &Tensor, w: &Tensor, b: &Tensor, act: Activation, shift: f64) -> Tensor {
        let (m, bt, i) = x.dims3().unwrap();
        let o = w.dim(0).unwrap();
        let z = x
            .reshape((m * bt, i))
            .unwrap()
            .matmul(&w.t().unwrap())
            .unwrap()
            .reshape((m, bt, o))
            .unwrap();
        let a = z
            .get(0)
            .unwrap()
            .broadcast_add(b)
            .unwrap()
            .affine(1.0, shift)
            .unwrap();
        let (g, d) = act.eval(&a).unwrap();
        let jac = match d {
            Some(d) => z
                .narrow(0, 1, m - 1)
                .unwrap()
                .broadcast_mul(&d.unsqueeze(0).unwrap())
                .unwrap(),
            None => z.narrow(0, 1, m - 1).unwrap(),
        };
        Tensor::cat(&[&g.unsqueeze(0).unwrap(), &jac], 0).unwrap()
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
                        composed(&x, &w, &bias, act, 0.3)
                    };
                    let loss = (&y * &weights).unwrap().sum_all().unwrap();
                    let g = loss.backward().unwrap();
                    let host = |t: &Tensor| -> Vec<f64> {
                        t.flatten_all()
                            .unwrap()
                            .to_dtype(DType::F64)
                            .unwrap()
                            .to_vec1()
                            .unwrap()
                    };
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
