//! One layer of a compiled network: its weights as flat W^T, the product with the
//! value and Jacobian rows, and the activation with its derivatives (thesis eq. 3.11).
// Index loops over several equally long arrays read more plainly than zipped iterators here.
#![allow(clippy::needless_range_loop)]

use crate::cpu::real::Real;
use crate::cpu::simd::{padded, Kernel};
use crate::error::{Error, Result};
use crate::nn::activation::Activation;
use crate::nn::layer::LagrangianLayer;
use candle_core::DType;
use std::sync::Arc;

/// One layer's weights, shared between clones.
#[derive(Clone, Debug)]
pub(super) struct Layer<T> {
    /// W^T, (inputs, stride) row-major, columns past `outputs` zero.
    pub(super) wt: Arc<[T]>,
    pub(super) b: Option<Arc<[T]>>,
    pub(super) act: Activation,
    pub(super) shift: f64,
    pub(super) inputs: usize,
    pub(super) outputs: usize,
    /// Row stride of the layer's output buffer: `outputs` padded to LANES.
    pub(super) stride: usize,
}

impl<T: Real> Layer<T> {
    pub(super) fn from_candle(l: &LagrangianLayer) -> Result<Self> {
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
    pub(super) fn apply(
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
    pub(super) fn finish(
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
            // libm's scalar tanh was most of a tanh network's forward call.
            Activation::Tanh => kernel.tanh(va, vd),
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
pub(super) struct FusedHeads<T> {
    /// Concatenated W^T, (inputs, stride).
    pub(super) wt: Arc<[T]>,
    pub(super) inputs: usize,
    pub(super) stride: usize,
    /// (head index, first column) of each fused head.
    pub(super) parts: Vec<(usize, usize)>,
}

impl<T: Real> FusedHeads<T> {
    pub(super) fn new(heads: &[Layer<T>], which: &[usize]) -> Option<Self> {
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

/// The layers of a candle network, compiled.
pub(super) fn layers<T: Real>(ls: &[LagrangianLayer]) -> Result<Vec<Layer<T>>> {
    ls.iter().map(Layer::from_candle).collect()
}

impl<T: Real> Layer<T> {
    /// The second-order step of one layer of a network over x = (q, qd): rows of X are
    /// [h; dh/dd_k for `jac_rows` directions d_k; d2h/dqd_r dd_k for r < n and the
    /// `second.1` directions k from `second.0`], each `w` wide. The first 2n directions are
    /// the basis (q, then qd); a pass of Hessian-vector products appends two more
    /// ((0, qdd) and (qd, 0)) and takes only those as second directions. With a = W h + b:
    /// h' = g(a), dh'/dd_k = g'(a) da_k, d2h'/dqd_r dd_k = g''(a) da_{n+r} da_k + g'(a) d2a_rk.
    /// `rows` = 1 + `jac_rows` when the input Hessian is zero (`zero_hessian`, the first
    /// layer). Y has row stride `self.stride`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn apply2(
        &self,
        x: &[T],
        x_stride: usize,
        rows: usize,
        zero_hessian: bool,
        n: usize,
        (jac_rows, second): (usize, (usize, usize)),
        y: &mut [T],
        kernel: Kernel,
        (va, vd, vdd): (&mut Vec<f64>, &mut Vec<f64>, &mut Vec<f64>),
        ja: &mut [f64],
    ) {
        let m = jac_rows;
        let (first_second, seconds) = second;
        let out = self.outputs;
        let w = self.stride;
        // Y = X W^T, row stride w; the Hessian rows of a zero input Hessian are not computed.
        kernel.affine_rows(x, x_stride, rows, self.inputs, &self.wt, w, y);
        for i in 0..out {
            va[i] = y[i].to_f64() + self.shift + self.b.as_ref().map_or(0.0, |b| b[i].to_f64());
        }
        if let Activation::Tanh = self.act {
            // The vectorised tanh of `finish`; g'' = -2 g g'.
            kernel.tanh(&mut va[..out], &mut vd[..out]);
            for i in 0..out {
                vdd[i] = -2.0 * va[i] * vd[i];
            }
        } else {
            for i in 0..out {
                let (g, d, dd) = self.act.eval2_scalar(va[i]);
                va[i] = g;
                vd[i] = d;
                vdd[i] = dd;
            }
        }
        // Keep the pre-activation Jacobian rows: the Hessian update needs them unscaled.
        for k in 0..m {
            for i in 0..out {
                ja[k * w + i] = y[(1 + k) * w + i].to_f64();
            }
        }
        let base = 1 + m;
        // Rows as slices of the layer's width, so the inner loops carry no index checks
        // and vectorise.
        let (vd, vdd) = (&vd[..out], &vdd[..out]);
        for r in 0..n {
            let da_r = &ja[(n + r) * w..(n + r) * w + out];
            for kk in 0..seconds {
                let (row, k) = (base + r * seconds + kk, first_second + kk);
                let da_k = &ja[k * w..k * w + out];
                let y_row = &mut y[row * w..row * w + out];
                if zero_hessian {
                    for i in 0..out {
                        y_row[i] = T::from_f64(vdd[i] * da_r[i] * da_k[i]);
                    }
                } else {
                    for i in 0..out {
                        let prev = y_row[i].to_f64();
                        y_row[i] = T::from_f64(vdd[i] * da_r[i] * da_k[i] + vd[i] * prev);
                    }
                }
            }
        }
        for k in 0..m {
            let (da_k, y_row) = (
                &ja[k * w..k * w + out],
                &mut y[(1 + k) * w..(1 + k) * w + out],
            );
            for i in 0..out {
                y_row[i] = T::from_f64(vd[i] * da_k[i]);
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
    use candle_core::{DType, Tensor};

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
}
