//! The feed-forward baseline the DeLaN is compared with.
use super::config::NetworkConfig;
use super::dynamics::InverseDynamics;
use crate::error::Result;
use crate::nn::activation::Activation;
use crate::nn::layer::{LagrangianLayer, LayerInit, HIDDEN_BIAS, HIDDEN_GAIN, OUTPUT_GAIN};
use crate::nn::params::{Initializer, Params};
use candle_core::{DType, Module, Tensor};

/// The feed-forward baseline: an MLP from (q, qd, qdd) to tau with the same width, depth
/// and activation as the DeLaN it is compared with, and a linear output layer.
#[derive(Debug)]
pub struct Ffnn {
    pub(super) network: NetworkConfig,
    pub(super) layers: Vec<LagrangianLayer>,
    pub(super) params: Params,
    /// The net maps (q, qd, tau) to qdd (a forward model) instead of (q, qd, qdd) to tau.
    pub(super) forward_model: bool,
}

impl Ffnn {
    /// A seeded FF-NN, initialised like DeLaN's trunk (output layer with the output gain).
    pub fn new(network: NetworkConfig, dtype: DType, seed: u64) -> Result<Self> {
        Self::with_init(network, dtype, Initializer::new(seed))
    }

    /// An FF-NN whose weights come from `init`.
    pub fn with_init(network: NetworkConfig, dtype: DType, mut init: Initializer) -> Result<Self> {
        network.validate()?;
        let mut params = Params::new_on(dtype, init.device())?;
        let hidden = LayerInit {
            gain: HIDDEN_GAIN,
            bias: Some(HIDDEN_BIAS),
        };
        let mut layers = Vec::with_capacity(network.depth + 1);
        let mut inputs = 3 * network.n_dof;
        for i in 0..network.depth {
            layers.push(LagrangianLayer::new(
                &mut params,
                &mut init,
                &format!("layer.{i}"),
                inputs,
                network.width,
                network.activation,
                hidden,
                0.0,
            )?);
            inputs = network.width;
        }
        layers.push(LagrangianLayer::new(
            &mut params,
            &mut init,
            "output",
            inputs,
            network.n_dof,
            Activation::Linear,
            LayerInit {
                gain: OUTPUT_GAIN,
                bias: Some(HIDDEN_BIAS),
            },
            0.0,
        )?);
        Ok(Self {
            network,
            layers,
            params,
            forward_model: false,
        })
    }

    /// Network sizes.
    pub fn network(&self) -> &NetworkConfig {
        &self.network
    }

    /// Whether the net is a forward model, (q, qd, tau) to qdd.
    pub fn is_forward_model(&self) -> bool {
        self.forward_model
    }

    /// The MLP on [a, b, c].
    fn net(&self, a: &Tensor, b: &Tensor, c: &Tensor) -> Result<Tensor> {
        let mut h = Tensor::cat(&[a, b, c], 1)?;
        for layer in &self.layers {
            h = layer.forward(&h)?;
        }
        Ok(h)
    }

    /// Layers, input first, the linear output layer last.
    pub fn layers(&self) -> &[LagrangianLayer] {
        &self.layers
    }
}

impl InverseDynamics for Ffnn {
    fn n_dof(&self) -> usize {
        self.network.n_dof
    }

    /// tau = net(q, qd, qdd); an error for a forward FF-NN.
    fn inverse(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Tensor> {
        if self.forward_model {
            return Err(crate::Error::NoInverseModel {
                model: self.describe(),
            });
        }
        self.net(q, qd, qdd)
    }

    /// qdd = net(q, qd, tau) for a forward FF-NN; an error for an inverse one.
    fn forward(&self, q: &Tensor, qd: &Tensor, tau: &Tensor) -> Result<Tensor> {
        if !self.forward_model {
            return Err(crate::Error::NoForwardModel {
                model: self.describe(),
            });
        }
        self.net(q, qd, tau)
    }

    fn has_forward(&self) -> bool {
        self.forward_model
    }

    fn has_inverse(&self) -> bool {
        !self.forward_model
    }

    fn has_decomposition(&self) -> bool {
        !self.forward_model
    }

    fn describe(&self) -> String {
        if self.forward_model {
            "ffnn-forward"
        } else {
            "ffnn"
        }
        .into()
    }

    fn params(&self) -> &Params {
        &self.params
    }
}
