//! Fused tensor ops candle lacks that are not a layer's (SoftPlus), and the switch between
//! the fused CPU kernels and their candle-op compositions ([`composed_ops`], [`fused_on`])
//! that every fused op of the crate consults.
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

/// softplus(x) = log(1 + exp(x)) in one pass, with backward grad * sigmoid(x).
///
/// candle has no softplus; composing it from relu, abs, exp and log costs seven passes
/// over memory and seven autograd nodes per layer.
struct Softplus;

fn softplus_scalar(x: f64) -> f64 {
    x.max(0.0) + crate::cpu::fastmath::log1p((-x.abs()).exp())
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
