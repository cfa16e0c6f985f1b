//! A whole Lagrangian layer over a stacked jet as one candle op (first and second order):
//! the gemm and the fused activation of [`super::jet`], with their backward; candle ops on
//! other devices and inside [`crate::device::composed_ops`].
use super::jet::{HessianRows, JetActivation};
use crate::cpu::ops::{fused_on, slice};
use crate::cpu::real::Real;
use crate::nn::activation::Activation;
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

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
            T::from_f64(0.0),
            T::from_f64(1.0),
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
    use crate::cpu::ops::composed_ops;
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
