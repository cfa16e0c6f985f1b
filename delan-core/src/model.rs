//! The models: DeLaN (trunk of Lagrangian layers + prior heads) and the FF-NN baseline, both
//! answering [`InverseDynamics`].
use crate::activation::Activation;
use crate::error::{config_err, Error, Result};
use crate::features::Features;
use crate::layer::{Jet, LagrangianLayer, LayerInit, HIDDEN_BIAS, HIDDEN_GAIN, OUTPUT_GAIN};
use crate::params::{Initializer, Params};
use crate::prior::{Forces, Prior, PriorConfig};
use candle_core::{DType, Module, Tensor};
use serde::{Deserialize, Serialize};

/// Sizes shared by both model kinds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetworkConfig {
    pub n_dof: usize,
    /// Units per hidden layer.
    pub width: usize,
    /// Number of hidden layers.
    pub depth: usize,
    /// Hidden activation.
    pub activation: Activation,
}

impl NetworkConfig {
    /// Rejects sizes no network can have.
    pub fn validate(&self) -> Result<()> {
        if !(2..=64).contains(&self.n_dof) {
            return config_err(format!("n_dof must be in 2..=64, got {}", self.n_dof));
        }
        if !(1..=4096).contains(&self.width) {
            return config_err(format!("width must be in 1..=4096, got {}", self.width));
        }
        if !(1..=32).contains(&self.depth) {
            return config_err(format!("depth must be in 1..=32, got {}", self.depth));
        }
        Ok(())
    }
}

/// Everything needed to rebuild a model's structure (weights aside).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "lowercase")]
pub enum ModelConfig {
    Delan {
        network: NetworkConfig,
        features: Features,
        prior: PriorConfig,
    },
    Ffnn {
        network: NetworkConfig,
    },
}

impl ModelConfig {
    /// The shared sizes.
    pub fn network(&self) -> &NetworkConfig {
        match self {
            ModelConfig::Delan { network, .. } | ModelConfig::Ffnn { network } => network,
        }
    }

    /// `delan` or `ffnn`.
    pub fn kind(&self) -> &'static str {
        match self {
            ModelConfig::Delan { .. } => "delan",
            ModelConfig::Ffnn { .. } => "ffnn",
        }
    }

    /// The prior's name for DeLaN, `None` for the FF-NN.
    pub fn prior_name(&self) -> Option<&'static str> {
        match self {
            ModelConfig::Delan { prior, .. } => Some(prior.name()),
            ModelConfig::Ffnn { .. } => None,
        }
    }
}

/// The torque decomposition tau = inertial + coriolis + gravity, each (batch, n_dof).
#[derive(Clone, Debug)]
pub struct Decomposition {
    pub torque: Tensor,
    pub inertial: Tensor,
    pub coriolis: Tensor,
    pub gravity: Tensor,
}

/// The interface every model answers, so experiments swap models by name.
/// All inputs and outputs are (batch, n_dof) in the model's dtype.
pub trait InverseDynamics {
    /// Degrees of freedom.
    fn n_dof(&self) -> usize;

    /// tau = f^-1(q, qd, qdd).
    fn inverse(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Tensor>;

    /// The public code's decomposition of any inverse model: g = f(q, 0, 0),
    /// c = f(q, qd, 0) - g, H qdd = f(q, 0, qdd) - g.
    fn decompose(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Decomposition> {
        let zero = qd.zeros_like()?;
        let gravity = self.inverse(q, &zero, &zero)?;
        let coriolis = (self.inverse(q, qd, &zero)? - &gravity)?;
        let inertial = (self.inverse(q, &zero, qdd)? - &gravity)?;
        let torque = self.inverse(q, qd, qdd)?;
        Ok(Decomposition {
            torque,
            inertial,
            coriolis,
            gravity,
        })
    }

    /// The trainable parameters.
    fn params(&self) -> &Params;
}

/// Deep Lagrangian Network: a trunk of Lagrangian layers on features of q, one Lagrangian
/// head per [`Prior::heads`] entry, and the prior turning head jets into torques:
/// tau = H(q) qdd + c(q, qd) + g(q) (thesis eq. 3.7).
#[derive(Debug)]
pub struct Delan {
    network: NetworkConfig,
    features: Features,
    trunk: Vec<LagrangianLayer>,
    /// The second trunk of heads with `own_trunk`, if any.
    trunk2: Option<Vec<LagrangianLayer>>,
    heads: Vec<LagrangianLayer>,
    /// Per head: reads `trunk2`.
    own_trunk: Vec<bool>,
    prior: Box<dyn Prior>,
    params: Params,
}

impl Delan {
    /// A seeded DeLaN with a built-in prior.
    pub fn new(
        network: NetworkConfig,
        features: Features,
        prior: PriorConfig,
        dtype: DType,
        seed: u64,
    ) -> Result<Self> {
        Self::with_prior(network, features, prior.build()?, dtype, seed)
    }

    /// A seeded DeLaN with any prior, built-in or not.
    ///
    /// Initialisation as the public code: Xavier-normal weights (gain sqrt(2) in the trunk,
    /// the head's own gain in each head), constant biases.
    pub fn with_prior(
        network: NetworkConfig,
        features: Features,
        prior: Box<dyn Prior>,
        dtype: DType,
        seed: u64,
    ) -> Result<Self> {
        Self::with_init(network, features, prior, dtype, Initializer::new(seed))
    }

    /// A DeLaN with any prior whose weights come from `init`.
    pub fn with_init(
        network: NetworkConfig,
        features: Features,
        prior: Box<dyn Prior>,
        dtype: DType,
        mut init: Initializer,
    ) -> Result<Self> {
        network.validate()?;
        let mut params = Params::new(dtype)?;
        let hidden = LayerInit {
            gain: HIDDEN_GAIN,
            bias: Some(HIDDEN_BIAS),
        };
        let specs = prior.heads(network.n_dof);
        let mut build_trunk = |prefix: &str, params: &mut Params| -> Result<Vec<LagrangianLayer>> {
            let mut inputs = features.width(network.n_dof);
            (0..network.depth)
                .map(|i| {
                    let l = LagrangianLayer::new(
                        params,
                        &mut init,
                        &format!("{prefix}.{i}"),
                        inputs,
                        network.width,
                        network.activation,
                        hidden,
                        0.0,
                    );
                    inputs = network.width;
                    l
                })
                .collect()
        };
        let trunk = build_trunk("trunk", &mut params)?;
        let trunk2 = if specs.iter().any(|h| h.own_trunk) {
            Some(build_trunk("trunk_g", &mut params)?)
        } else {
            None
        };
        let mut heads = Vec::new();
        for spec in &specs {
            if spec.size == 0 {
                return config_err(format!("prior head '{}' has no outputs", spec.name));
            }
            heads.push(LagrangianLayer::new(
                &mut params,
                &mut init,
                &format!("head.{}", spec.name),
                network.width,
                spec.size,
                spec.activation,
                spec.init,
                spec.shift,
            )?);
        }
        Ok(Self {
            network,
            features,
            trunk,
            trunk2,
            heads,
            own_trunk: specs.iter().map(|h| h.own_trunk).collect(),
            prior,
            params,
        })
    }

    /// The head jets for a (batch, n_dof) q, in [`Prior::heads`] order.
    pub fn heads(&self, q: &Tensor) -> Result<Vec<Jet>> {
        let input = self.features.jet(q)?;
        let run = |layers: &[LagrangianLayer]| -> Result<Jet> {
            let mut x = input.clone();
            for layer in layers {
                x = layer.forward_jet(&x)?;
            }
            Ok(x)
        };
        let shared = run(&self.trunk)?;
        let own = self.trunk2.as_deref().map(run).transpose()?;
        self.heads
            .iter()
            .zip(&self.own_trunk)
            .map(|(h, &o)| {
                h.forward_jet(if o {
                    own.as_ref().unwrap_or(&shared)
                } else {
                    &shared
                })
            })
            .collect()
    }

    /// The prior's torque components.
    pub fn forces(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Forces> {
        let heads = self.heads(q)?;
        self.prior.forces(&heads, qd, qdd)
    }

    /// H(q), (batch, n_dof, n_dof), symmetric positive definite by construction.
    pub fn mass_matrix(&self, q: &Tensor) -> Result<Tensor> {
        self.prior.mass_matrix(&self.heads(q)?)
    }

    /// Kinetic energy T = 1/2 qd^T H qd, (batch,).
    pub fn kinetic_energy(&self, q: &Tensor, qd: &Tensor) -> Result<Tensor> {
        let h = self.mass_matrix(q)?;
        let hqd = h.broadcast_mul(&qd.unsqueeze(1)?)?.sum(2)?;
        Ok((hqd * qd)?.sum(1)?.affine(0.5, 0.0)?)
    }

    /// Potential energy V(q), (batch,), where the prior has one.
    pub fn potential_energy(&self, q: &Tensor) -> Result<Option<Tensor>> {
        let heads = self.heads(q)?;
        Ok(self
            .prior
            .potential_energy(&heads)?
            .map(|v| v.squeeze(1))
            .transpose()?)
    }

    /// Power dE/dt = qd^T (H qdd + c + g) = dT/dt + dV/dt, (batch,). For a Lagrangian model
    /// this equals qd^T tau of the rigid-body terms, since qd^T (dH/dt - 2C) qd = 0.
    pub fn power(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Tensor> {
        let f = self.forces(q, qd, qdd)?;
        let rigid = ((&f.inertial + &f.coriolis)? + &f.gravity)?;
        Ok((rigid * qd)?.sum(1)?)
    }

    /// Forward dynamics qdd = H^-1 (tau - c - g - extra), by a Cholesky factorisation of H
    /// and two triangular solves per sample (no inverse). With eps = 0 the factor is the
    /// network's own L; with eps > 0, H = L L^T + eps I is factored afresh.
    pub fn forward(&self, q: &Tensor, qd: &Tensor, tau: &Tensor) -> Result<Tensor> {
        let heads = self.heads(q)?;
        let zero = qd.zeros_like()?;
        let f = self.prior.forces(&heads, qd, &zero)?;
        let mut rhs = ((tau - &f.coriolis)? - &f.gravity)?;
        if let Some(e) = &f.extra {
            rhs = (rhs - e)?;
        }
        let h = self.prior.mass_matrix(&heads)?;
        let (b, n) = rhs.dims2()?;
        let h: Vec<f64> = h.flatten_all()?.to_dtype(DType::F64)?.to_vec1()?;
        let mut x: Vec<f64> = rhs.flatten_all()?.to_dtype(DType::F64)?.to_vec1()?;
        let mut l = vec![0.0; n * n];
        for s in 0..b {
            crate::linalg::cholesky(&h[s * n * n..(s + 1) * n * n], &mut l, n)
                .map_err(Error::Config)?;
            crate::linalg::cholesky_solve(&l, &mut x[s * n..(s + 1) * n], n);
        }
        Ok(Tensor::from_vec(x, (b, n), q.device())?.to_dtype(q.dtype())?)
    }

    /// Network sizes.
    pub fn network(&self) -> &NetworkConfig {
        &self.network
    }

    /// Input features.
    pub fn features(&self) -> Features {
        self.features
    }

    /// The prior.
    pub fn prior(&self) -> &dyn Prior {
        self.prior.as_ref()
    }

    /// Trunk layers, input first.
    pub fn trunk(&self) -> &[LagrangianLayer] {
        &self.trunk
    }

    /// Head layers in [`Prior::heads`] order.
    pub fn head_layers(&self) -> &[LagrangianLayer] {
        &self.heads
    }

    /// The second trunk, read by the heads with [`crate::prior::HeadSpec::own_trunk`].
    pub fn own_trunk(&self) -> Option<&[LagrangianLayer]> {
        self.trunk2.as_deref()
    }

    /// Per head (in order): whether it reads [`Delan::own_trunk`].
    pub fn head_reads_own_trunk(&self) -> &[bool] {
        &self.own_trunk
    }
}

impl InverseDynamics for Delan {
    fn n_dof(&self) -> usize {
        self.network.n_dof
    }

    fn inverse(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Tensor> {
        self.forces(q, qd, qdd)?.total()
    }

    /// The structural decomposition; equal to the public code's three-evaluation definition,
    /// since c(q, 0) = 0 and H 0 = 0, at a third of the cost.
    fn decompose(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Decomposition> {
        let f = self.forces(q, qd, qdd)?;
        Ok(Decomposition {
            torque: f.total()?,
            inertial: f.inertial,
            coriolis: f.coriolis,
            gravity: f.gravity,
        })
    }

    fn params(&self) -> &Params {
        &self.params
    }
}

/// The feed-forward baseline: an MLP from (q, qd, qdd) to tau with the same width, depth
/// and activation as the DeLaN it is compared with, and a linear output layer.
#[derive(Debug)]
pub struct Ffnn {
    network: NetworkConfig,
    layers: Vec<LagrangianLayer>,
    params: Params,
}

impl Ffnn {
    /// A seeded FF-NN, initialised like DeLaN's trunk (output layer with the output gain).
    pub fn new(network: NetworkConfig, dtype: DType, seed: u64) -> Result<Self> {
        Self::with_init(network, dtype, Initializer::new(seed))
    }

    /// An FF-NN whose weights come from `init`.
    pub fn with_init(network: NetworkConfig, dtype: DType, mut init: Initializer) -> Result<Self> {
        network.validate()?;
        let mut params = Params::new(dtype)?;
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
        })
    }

    /// Network sizes.
    pub fn network(&self) -> &NetworkConfig {
        &self.network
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

    fn inverse(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Tensor> {
        let mut h = Tensor::cat(&[q, qd, qdd], 1)?;
        for layer in &self.layers {
            h = layer.forward(&h)?;
        }
        Ok(h)
    }

    fn params(&self) -> &Params {
        &self.params
    }
}

/// Either model, built from a [`ModelConfig`].
#[derive(Debug)]
pub enum Model {
    Delan(Delan),
    Ffnn(Ffnn),
}

impl Model {
    /// A seeded model of the configured kind (public PyTorch initialisation).
    pub fn new(config: &ModelConfig, dtype: DType, seed: u64) -> Result<Self> {
        Self::with_init(config, dtype, Initializer::new(seed))
    }

    /// A model of the configured kind whose weights come from `init`.
    pub fn with_init(config: &ModelConfig, dtype: DType, init: Initializer) -> Result<Self> {
        Ok(match *config {
            ModelConfig::Delan {
                network,
                features,
                prior,
            } => Model::Delan(Delan::with_init(
                network,
                features,
                prior.build()?,
                dtype,
                init,
            )?),
            ModelConfig::Ffnn { network } => Model::Ffnn(Ffnn::with_init(network, dtype, init)?),
        })
    }

    /// The configuration that rebuilds this model's structure; `None` for a DeLaN with a
    /// prior that is not built in.
    pub fn config(&self) -> Option<ModelConfig> {
        Some(match self {
            Model::Delan(d) => ModelConfig::Delan {
                network: d.network,
                features: d.features,
                prior: d.prior.config()?,
            },
            Model::Ffnn(f) => ModelConfig::Ffnn { network: f.network },
        })
    }

    /// The model as the common interface.
    pub fn as_dyn(&self) -> &dyn InverseDynamics {
        match self {
            Model::Delan(d) => d,
            Model::Ffnn(f) => f,
        }
    }

    /// The DeLaN inside, if it is one.
    pub fn as_delan(&self) -> Option<&Delan> {
        match self {
            Model::Delan(d) => Some(d),
            Model::Ffnn(_) => None,
        }
    }
}

impl InverseDynamics for Model {
    fn n_dof(&self) -> usize {
        self.as_dyn().n_dof()
    }
    fn inverse(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Tensor> {
        self.as_dyn().inverse(q, qd, qdd)
    }
    fn decompose(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Decomposition> {
        self.as_dyn().decompose(q, qd, qdd)
    }
    fn params(&self) -> &Params {
        self.as_dyn().params()
    }
}
