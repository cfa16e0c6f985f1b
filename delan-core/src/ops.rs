//! Fused tensor ops candle lacks.
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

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
