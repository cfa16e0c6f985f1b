//! The elementwise half of a Lagrangian layer over a stacked jet, fused: the activation,
//! its derivatives times the Jacobian (and Hessian) rows, and their backward, in one pass
//! each (the f32 path on the polynomial exp of [`crate::cpu::fastmath`]).
use crate::cpu::real::Real;
#[cfg(target_arch = "x86_64")]
use crate::cpu::simd::has_avx2_fma;
use crate::nn::activation::Activation;
use std::mem::MaybeUninit;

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
pub(crate) struct JetActivation {
    pub(crate) activation: Activation,
    pub(crate) shift: f64,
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
            let (g, dg, ddg) = f(zr[j].to_f64() + c[j]);
            or[j].write(T::from_f64(g));
            dr[j].write(dg);
            ddr[j].write(ddg);
        }
    }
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
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { fwd_rows_avx2(act, z0, c, out0, d, dd) };
    }
    with_activation!(act, T::FAST, false, |f| fwd_rows(f, z0, c, out0, d, dd))
}

impl JetActivation {
    /// bias + shift per column.
    fn column_constants<T: Real>(&self, bias: Option<&[T]>, width: usize) -> Vec<f64> {
        match bias {
            Some(b) => b.iter().map(|&x| x.to_f64() + self.shift).collect(),
            None => vec![self.shift; width],
        }
    }

    /// (out, g'(a), g''(a)): block 0 gets g(a), g'(a) multiplies the other blocks; the
    /// derivatives are empty for the linear activation. With AVX2 and FMA where the CPU
    /// has them (the f32 <-> f64 conversions and multiplies vectorise 4 wide).
    pub(crate) fn forward<T: Real>(
        &self,
        z: &[T],
        bias: Option<&[T]>,
        width: usize,
        rows: usize,
    ) -> (Vec<T>, Vec<f64>, Vec<f64>) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2_fma() {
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
    pub(crate) fn backward<T: Real>(
        &self,
        z: &[T],
        derivs: (&[f64], &[f64]),
        g: &[T],
        width: usize,
        rows: usize,
    ) -> (Vec<T>, Vec<T>) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2_fma() {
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
                    o[j].write(T::from_f64(zrow[j].to_f64() + c[j]));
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
                    o[i].write(T::from_f64(d[i] * zk[i].to_f64()));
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
                    db[j] += gr[j].to_f64();
                }
            }
            return (g.to_vec(), db.into_iter().map(T::from_f64).collect());
        }
        let (zr, g0, gr) = (&z[rows..], &g[..rows], &g[rows..]);
        // acc = sum_k G[k] z[k] over the derivative blocks.
        let mut blocks = gr.chunks_exact(rows).zip(zr.chunks_exact(rows));
        let mut acc: Vec<f64> = match blocks.next() {
            Some((gk, zk)) => gk
                .iter()
                .zip(zk)
                .map(|(a, b)| a.to_f64() * b.to_f64())
                .collect(),
            None => vec![0.0; rows],
        };
        for (gk, zk) in blocks {
            for i in 0..rows {
                acc[i] += gk[i].to_f64() * zk[i].to_f64();
            }
        }
        let len = z.len();
        let mut dz = Vec::with_capacity(len);
        let (dz0, dzr) = dz.spare_capacity_mut()[..len].split_at_mut(rows);
        for (r, dzrow) in dz0.chunks_exact_mut(width).enumerate() {
            let o = r * width;
            for j in 0..width {
                let v = g0[o + j].to_f64() * d[o + j] + dd[o + j] * acc[o + j];
                dzrow[j].write(T::from_f64(v));
                db[j] += v;
            }
        }
        for (o, gk) in dzr.chunks_exact_mut(rows).zip(gr.chunks_exact(rows)) {
            for i in 0..rows {
                o[i].write(T::from_f64(d[i] * gk[i].to_f64()));
            }
        }
        // SAFETY: block 0 by the row loop, the other len - rows elements by the loop above.
        unsafe { dz.set_len(len) };
        (dz, db.into_iter().map(T::from_f64).collect())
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
    pub(crate) fn forward2<T: Real>(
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
                    o[i] = T::from_f64(o[i].to_f64() + zr[i].to_f64() * zk[i].to_f64() * dd[i]);
                }
            }
        }
        let ddd = (0..rows)
            .map(|i| third_derivative(self.activation, out[i].to_f64(), d[i], dd[i]))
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
    pub(crate) fn backward2<T: Real>(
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
                acc1[i] += gj[i].to_f64() * zj[i].to_f64();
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
                    s[i] += gj[i].to_f64() * zk[i].to_f64();
                    ja[i] += gj[i].to_f64() * zr[i].to_f64();
                }
            }
            let ja = &mut jacc[(h.first + r) * rows..(h.first + r + 1) * rows];
            for i in 0..rows {
                acc2[i] += s[i] * zr[i].to_f64();
                ja[i] += s[i];
            }
        }
        let mut db = vec![0.0f64; width];
        let mut dz = Vec::with_capacity(z.len());
        let g0 = gb(0);
        for i in 0..rows {
            let v = g0[i].to_f64() * d[i] + dd[i] * acc1[i] + ddd[i] * acc2[i];
            db[i % width] += v;
            dz.push(T::from_f64(v));
        }
        for k in 0..m {
            let (gk, ja) = (gb(1 + k), &jacc[k * rows..(k + 1) * rows]);
            dz.extend((0..rows).map(|i| T::from_f64(gk[i].to_f64() * d[i] + dd[i] * ja[i])));
        }
        for j in 1 + m..blocks {
            let gj = gb(j);
            dz.extend((0..rows).map(|i| T::from_f64(gj[i].to_f64() * d[i])));
        }
        (dz, db.into_iter().map(T::from_f64).collect())
    }
}
