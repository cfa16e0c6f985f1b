//! The Lagrangian layer (thesis section 3.3): a perceptron layer that also carries the
//! Jacobian of its output with respect to q through the forward pass.
use crate::error::Result;
use crate::nn::activation::Activation;
use crate::nn::jet::HessianRows;
use crate::nn::params::{Initializer, Params};
use candle_core::{Module, Tensor};

/// A value and its Jacobian with respect to q: `value` is (batch, width) and
/// `jac[k, b, j] = d value[b, j] / d q[b, k]` is (n_dof, batch, width).
///
/// Direction-major layout: each layer's Jacobian step is one 2-D gemm over n_dof * batch
/// rows, and g'(a) multiplies each direction's (batch, width) block elementwise, so autograd
/// never has to reduce over a broadcast middle dimension (candle's slow reduction path).
#[derive(Clone, Debug)]
pub struct Jet {
    pub value: Tensor,
    pub jac: Tensor,
}

impl Jet {
    /// [value; jac] stacked along the direction axis, (1 + n, batch, width): the layout of
    /// [`LagrangianLayer::forward_stacked`].
    pub fn stacked(&self) -> Result<Tensor> {
        Ok(Tensor::cat(&[&self.value.unsqueeze(0)?, &self.jac], 0)?)
    }

    /// The jet of a stacked (1 + n, batch, width) tensor (views, no copy).
    pub fn from_stacked(s: &Tensor) -> Result<Jet> {
        let m = s.dim(0)?;
        Ok(Jet {
            value: s.get(0)?,
            jac: s.narrow(0, 1, m - 1)?,
        })
    }
}

/// A value with its Jacobian and part of its Hessian with respect to the inputs, for
/// networks whose second derivatives enter the model (the black-box Lagrangian's
/// d2L/dqd2 and d2L/dqd dq).
///
/// `value` is (batch, width); `jac[k, b, j] = d value[b, j] / d x_k` is (m, batch, width)
/// over m input directions; `hess[r, c, b, j] = d2 value[b, j] / d x_{row0 + r} d x_{col0 + c}`
/// is (p, c, batch, width): the Hessian rows of the p directions row0..row0 + p (a contiguous
/// range, e.g. the qd half of x = (q, qd)) in the c columns col0..col0 + c (all m, or a few
/// directions carried for their Hessian-vector products).
#[derive(Clone, Debug)]
pub struct Jet2 {
    pub value: Tensor,
    pub jac: Tensor,
    pub hess: Tensor,
    /// First direction whose Hessian rows are carried.
    pub row0: usize,
    /// First direction whose Hessian column is carried.
    pub col0: usize,
}

impl Jet2 {
    /// The block structure of the stacked form.
    pub fn hessian_rows(&self) -> Result<HessianRows> {
        let (p, c, _, _) = self.hess.dims4()?;
        Ok(HessianRows {
            directions: self.jac.dim(0)?,
            rows: p,
            first: self.row0,
            cols: c,
            col_first: self.col0,
        })
    }

    /// [value; jac; hess] stacked along the block axis, (1 + m + p c, batch, width): the
    /// layout of [`LagrangianLayer::forward_stacked2`].
    pub fn stacked(&self) -> Result<Tensor> {
        let (p, c, b, w) = self.hess.dims4()?;
        Ok(Tensor::cat(
            &[
                &self.value.unsqueeze(0)?,
                &self.jac,
                &self.hess.reshape((p * c, b, w))?,
            ],
            0,
        )?)
    }

    /// The jet of a stacked tensor of `h`'s block structure (views, no copy).
    pub fn from_stacked(s: &Tensor, h: HessianRows) -> Result<Jet2> {
        let (_, b, w) = s.dims3()?;
        let m = h.directions;
        Ok(Jet2 {
            value: s.get(0)?,
            jac: s.narrow(0, 1, m)?,
            hess: s
                .narrow(0, 1 + m, h.rows * h.cols)?
                .reshape((h.rows, h.cols, b, w))?,
            row0: h.first,
            col0: h.col_first,
        })
    }
}

/// How a layer's weights are initialised (the public DeLaN code's scheme).
#[derive(Clone, Copy, Debug)]
pub struct LayerInit {
    /// Xavier-normal gain.
    pub gain: f64,
    /// Constant initial bias; `None` for a layer without bias.
    pub bias: Option<f64>,
}

/// Xavier gain of hidden layers and of the l_d, l_o heads in the public code: sqrt(2).
pub const HIDDEN_GAIN: f64 = std::f64::consts::SQRT_2;
/// Effective Xavier gain of scalar/linear output heads in the public code (0.125: the
/// configured 0.1 is never read there).
pub const OUTPUT_GAIN: f64 = 0.125;
/// Constant bias of hidden layers and heads in the public code.
pub const HIDDEN_BIAS: f64 = 1e-4;
/// Constant bias of the diagonal head l_d in the public code.
pub const DIAG_BIAS: f64 = 1e-3;

/// `a = W h + b + shift`, output `(g(a), diag(g'(a)) W dh/dq)` (thesis eq. 3.11).
///
/// `shift` is a constant added before the activation (the public JAX code's
/// `softplus(l_d + 2)`); it is zero everywhere else.
#[derive(Clone, Debug)]
pub struct LagrangianLayer {
    weight: Tensor,
    bias: Option<Tensor>,
    activation: Activation,
    shift: f64,
    inputs: usize,
    outputs: usize,
}

impl LagrangianLayer {
    /// Creates `name.weight` (outputs, inputs) and `name.bias` (outputs) in `params`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        params: &mut Params,
        init: &mut Initializer,
        name: &str,
        inputs: usize,
        outputs: usize,
        activation: Activation,
        layer_init: LayerInit,
        shift: f64,
    ) -> Result<Self> {
        let w = init.weights(outputs, inputs, layer_init.gain);
        let weight = params.add(&format!("{name}.weight"), w, &[outputs, inputs])?;
        let bias = layer_init
            .bias
            .map(|b| {
                let b = init.bias(b);
                params.add(&format!("{name}.bias"), vec![b; outputs], &[outputs])
            })
            .transpose()?;
        Ok(Self {
            weight,
            bias,
            activation,
            shift,
            inputs,
            outputs,
        })
    }

    /// Pre-activation a = h W^T + b + shift for a (batch, inputs) value.
    fn pre_activation(&self, h: &Tensor) -> Result<Tensor> {
        let mut a = h.matmul(&self.weight.t()?)?;
        if let Some(b) = &self.bias {
            a = a.broadcast_add(b)?;
        }
        Ok(if self.shift != 0.0 {
            a.affine(1.0, self.shift)?
        } else {
            a
        })
    }

    /// Propagates value and Jacobian: h' = g(a), J' = J W^T * g'(a) (per q direction).
    pub fn forward_jet(&self, x: &Jet) -> Result<Jet> {
        Jet::from_stacked(&self.forward_stacked(&x.stacked()?)?)
    }

    /// [`LagrangianLayer::forward_jet`] on a stacked jet ([`Jet::stacked`]),
    /// (1 + n, batch, inputs) -> (1 + n, batch, outputs): one gemm over all (1 + n) batch
    /// rows, [h; J] W^T, and the activation, as one autograd node
    /// (the fused layer op).
    pub fn forward_stacked(&self, x: &Tensor) -> Result<Tensor> {
        Ok(crate::nn::layer_op::lagrangian_layer(
            x,
            &self.weight,
            self.bias.as_ref(),
            self.activation,
            self.shift,
        )?)
    }

    /// Propagates value, Jacobian and Hessian rows (chain rule to second order):
    /// h' = g(a), dh'/dx_k = g'(a) da/dx_k,
    /// d2h'/dx_r dx_k = g''(a) (da/dx_r)(da/dx_k) + g'(a) d2a/dx_r dx_k, with a = W h + b;
    /// one fused op on the CPU ([`LagrangianLayer::forward_stacked2`]), candle ops
    /// elsewhere ([`LagrangianLayer::forward_jet2_composed`]).
    pub fn forward_jet2(&self, x: &Jet2) -> Result<Jet2> {
        let h = x.hessian_rows()?;
        Jet2::from_stacked(&self.forward_stacked2(&x.stacked()?, h)?, h)
    }

    /// [`LagrangianLayer::forward_jet2`] on a stacked second-order jet ([`Jet2::stacked`]):
    /// on the CPU one autograd node, one gemm over all (1 + m + p c) batch rows and the
    /// second-order activation (the fused layer op); elsewhere (or inside
    /// [`crate::device::composed_ops`]) [`LagrangianLayer::forward_jet2_composed`] on the
    /// unstacked jet.
    pub fn forward_stacked2(&self, x: &Tensor, h: HessianRows) -> Result<Tensor> {
        if !crate::cpu::ops::fused_on(x) {
            return self
                .forward_jet2_composed(&Jet2::from_stacked(x, h)?)?
                .stacked();
        }
        Ok(crate::nn::layer_op::lagrangian_layer2(
            x,
            &self.weight,
            self.bias.as_ref(),
            self.activation,
            self.shift,
            h,
        )?)
    }

    /// [`LagrangianLayer::forward_jet2`] composed of candle ops (a gemm per block kind and
    /// broadcast products): the path on devices without the fused CPU kernel, and its
    /// reference in the tests.
    pub fn forward_jet2_composed(&self, x: &Jet2) -> Result<Jet2> {
        let a = self.pre_activation(&x.value)?;
        let (g, d, dd) = self.activation.eval2(&a)?;
        let (m, b, w_in) = x.jac.dims3()?;
        let (p, cols, _, _) = x.hess.dims4()?;
        let wt = self.weight.t()?;
        let ja = x
            .jac
            .reshape((m * b, w_in))?
            .matmul(&wt)?
            .reshape((m, b, self.outputs))?;
        let ha = x
            .hess
            .reshape((p * cols * b, w_in))?
            .matmul(&wt)?
            .reshape((p, cols, b, self.outputs))?;
        let (jac, hess) = match d {
            None => (ja, ha),
            Some(d) => {
                let jac = ja.broadcast_mul(&d.unsqueeze(0)?)?;
                let mut hess = ha.broadcast_mul(&d.unsqueeze(0)?.unsqueeze(0)?)?;
                if let Some(dd) = dd {
                    let rows = ja.narrow(0, x.row0, p)?.unsqueeze(1)?; // (p, 1, b, w)
                    let cols = ja.narrow(0, x.col0, cols)?.unsqueeze(0)?; // (1, c, b, w)
                    let outer = rows.broadcast_mul(&cols)?; // (p, c, b, w)
                    hess = (hess + outer.broadcast_mul(&dd.unsqueeze(0)?.unsqueeze(0)?)?)?;
                }
                (jac, hess)
            }
        };
        Ok(Jet2 {
            value: g,
            jac,
            hess,
            row0: x.row0,
            col0: x.col0,
        })
    }

    /// Weight matrix W, (outputs, inputs).
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// Bias b, (outputs), if the layer has one.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// The layer's activation g.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// The constant added before the activation.
    pub fn shift(&self) -> f64 {
        self.shift
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.inputs
    }

    /// Output width.
    pub fn outputs(&self) -> usize {
        self.outputs
    }
}

impl Module for LagrangianLayer {
    /// The plain perceptron path g(W h + b), for networks that need no Jacobian (the FF-NN).
    fn forward(&self, h: &Tensor) -> candle_core::Result<Tensor> {
        let a = self
            .pre_activation(h)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let (g, _) = self
            .activation
            .eval(&a)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        Ok(g)
    }
}

/// A multilayer perceptron of [`LagrangianLayer`]s: `depth` hidden layers of `width` units
/// and an output layer, y = W_o g(... g(W_1 x + b_1) ...) + b_o.
#[derive(Clone, Debug)]
pub struct Mlp {
    layers: Vec<LagrangianLayer>,
}

impl Mlp {
    /// Creates `prefix.<i>` hidden layers and `prefix.out`, drawing weights from `init`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        params: &mut Params,
        init: &mut Initializer,
        prefix: &str,
        inputs: usize,
        width: usize,
        depth: usize,
        activation: Activation,
        hidden: LayerInit,
        output: LayerInit,
        outputs: usize,
    ) -> Result<Self> {
        let mut layers = Vec::with_capacity(depth + 1);
        let mut fan_in = inputs;
        for i in 0..depth {
            layers.push(LagrangianLayer::new(
                params,
                init,
                &format!("{prefix}.{i}"),
                fan_in,
                width,
                activation,
                hidden,
                0.0,
            )?);
            fan_in = width;
        }
        layers.push(LagrangianLayer::new(
            params,
            init,
            &format!("{prefix}.out"),
            fan_in,
            outputs,
            Activation::Linear,
            output,
            0.0,
        )?);
        Ok(Self { layers })
    }

    /// Layers, input first, the linear output layer last.
    pub fn layers(&self) -> &[LagrangianLayer] {
        &self.layers
    }

    /// y for a (batch, inputs) x.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for layer in &self.layers {
            h = layer.forward(&h)?;
        }
        Ok(h)
    }

    /// y with its Jacobian and Hessian rows with respect to the inputs: stacked once and
    /// run through the second-order layers ([`LagrangianLayer::forward_stacked2`]).
    pub fn forward_jet2(&self, x: &Jet2) -> Result<Jet2> {
        let rows = x.hessian_rows()?;
        let mut s = x.stacked()?;
        for layer in &self.layers {
            s = layer.forward_stacked2(&s, rows)?;
        }
        Jet2::from_stacked(&s, rows)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::layer_op::tests::host;
    use candle_core::{DType, Device};

    fn data(shape: &[usize], k: f64, dtype: DType) -> Tensor {
        let len = shape.iter().product();
        let v: Vec<f64> = (0..len)
            .map(|i| ((i as f64 * 0.61 + k) * 1.7).sin() * 1.3)
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu)
            .unwrap()
            .to_dtype(dtype)
            .unwrap()
    }

    /// The fused second-order layer equals the composed candle ops: its value, Jacobian and
    /// Hessian rows, and the gradients of a weighted sum of all three with respect to the
    /// input jet, the weight and the bias (the g''' terms), on a jet whose Hessian rows are
    /// not zero and start past direction 0 (f64 to round-off, f32 to its resolution).
    #[test]
    fn fused_second_order_layer_matches_composed_ops_and_their_gradients() {
        let (m, p, first, b, i, o) = (5, 3, 2, 4, 3, 6);
        // All m columns, and two columns from direction 3 on (the Hessian-vector form).
        for (cols, col0) in [(m, 0), (2, 3)] {
            for act in [
                Activation::Tanh,
                Activation::SOFTPLUS,
                Activation::Softplus { beta: 2.5 },
                Activation::Cos,
                Activation::Relu,
                Activation::Linear,
            ] {
                for dtype in [DType::F64, DType::F32] {
                    let mut params = Params::new(dtype).unwrap();
                    let mut init = Initializer::new(3);
                    let layer_init = LayerInit {
                        gain: 1.3,
                        bias: Some(0.2),
                    };
                    let layer = LagrangianLayer::new(
                        &mut params,
                        &mut init,
                        "l",
                        i,
                        o,
                        act,
                        layer_init,
                        0.3,
                    )
                    .unwrap();
                    let xs = [
                        candle_core::Var::from_tensor(&data(&[b, i], 0.1, dtype)).unwrap(),
                        candle_core::Var::from_tensor(&data(&[m, b, i], 0.4, dtype)).unwrap(),
                        candle_core::Var::from_tensor(&data(&[p, cols, b, i], 0.7, dtype)).unwrap(),
                    ];
                    let jet = Jet2 {
                        value: xs[0].as_tensor().clone(),
                        jac: xs[1].as_tensor().clone(),
                        hess: xs[2].as_tensor().clone(),
                        row0: first,
                        col0,
                    };
                    let ws = [
                        data(&[b, o], 2.0, dtype),
                        data(&[m, b, o], 2.5, dtype),
                        data(&[p, cols, b, o], 3.0, dtype),
                    ];
                    let run = |fused: bool| -> Vec<Vec<f64>> {
                        let y = if fused {
                            layer.forward_jet2(&jet).unwrap()
                        } else {
                            layer.forward_jet2_composed(&jet).unwrap()
                        };
                        let outs = [&y.value, &y.jac, &y.hess];
                        let loss = outs
                            .iter()
                            .zip(&ws)
                            .map(|(t, w)| (*t * w).unwrap().sum_all().unwrap())
                            .reduce(|a, c| (a + c).unwrap())
                            .unwrap();
                        let g = loss.backward().unwrap();
                        let mut v: Vec<Vec<f64>> = outs.iter().map(|t| host(t)).collect();
                        v.extend(xs.iter().map(|x| host(g.get(x).unwrap())));
                        v.push(host(g.get(layer.weight()).unwrap()));
                        v.push(host(g.get(layer.bias().unwrap()).unwrap()));
                        v
                    };
                    let (f, c) = (run(true), run(false));
                    let tol = if dtype == DType::F64 { 1e-12 } else { 2e-5 };
                    let names = [
                        "value", "jac", "hess", "dvalue", "djac", "dhess", "dW", "dbias",
                    ];
                    for (what, (a, e)) in names.iter().zip(f.iter().zip(&c)) {
                        assert_eq!(a.len(), e.len());
                        for (x, y) in a.iter().zip(e) {
                            assert!(
                                (x - y).abs() <= tol * (1.0 + y.abs()),
                                "{act} {dtype:?} {cols} cols {what}: fused {x} composed {y}"
                            );
                        }
                    }
                }
            }
        }
    }

    /// A jet whose block count does not match its Hessian rows is refused, not misread.
    #[test]
    fn a_stacked_jet_of_the_wrong_block_count_is_refused() {
        let mut params = Params::new(DType::F64).unwrap();
        let mut init = Initializer::new(0);
        let init_l = LayerInit {
            gain: 1.0,
            bias: None,
        };
        let layer = LagrangianLayer::new(
            &mut params,
            &mut init,
            "l",
            3,
            4,
            Activation::Tanh,
            init_l,
            0.0,
        )
        .unwrap();
        let h = HessianRows {
            directions: 2,
            rows: 2,
            first: 0,
            cols: 2,
            col_first: 0,
        };
        // 1 + 2 + 4 = 7 blocks expected; 6 given.
        let x = data(&[6, 5, 3], 0.0, DType::F64);
        let err = layer.forward_stacked2(&x, h).unwrap_err().to_string();
        assert!(err.contains("not a jet of"), "{err}");
    }
}
