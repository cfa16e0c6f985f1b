//! What a prior of your own or a training run needs, in one import:
//!
//! ```
//! use delan_core::prelude::*;
//! let mass: MassMatrixConfig = parse_config("energy", &to_config(&MassMatrixConfig::default()))?;
//! let prior = EnergyPrior { mass };
//! assert_eq!(prior.name(), "energy");
//! # Ok::<(), delan_core::Error>(())
//! ```
//!
//! The prior interface ([`Prior`], its inputs and outputs, the compiled real-time path
//! [`ScalarPrior`], a registry entry and the settings helpers), the building blocks a prior
//! draws on (the energy prior and the mass-matrix configuration to wrap, the head and layer
//! settings, the parameter store with positive parameters), the models and their
//! configuration, data, training, evaluation, checkpoints and the real-time predictor, and
//! candle's [`Tensor`] and [`DType`].
//!
//! [`Error`](crate::Error) and [`Result`](crate::Result) are not in it: a glob import of them
//! would shadow the standard library's `Result`; write `delan_core::Result`.
pub use crate::dataset::{Samples, Trajectory, TrajectoryDataset};
pub use crate::io::checkpoint;
pub use crate::model::{Decomposition, InverseDynamics, Model, ModelConfig, NetworkConfig};
pub use crate::nn::activation::Activation;
pub use crate::nn::features::Features;
pub use crate::nn::layer::LayerInit;
pub use crate::nn::params::{Initializer, ParamOptions};
pub use crate::predictor::Predictor;
pub use crate::prior::positive::{inverse_softplus, softplus, softplus_host};
pub use crate::prior::{
    check, parse_config, to_config, CheckOptions, EnergyPrior, Forces, HeadSpec, MassMatrixConfig,
    ParamStore, Prior, PriorConfig, PriorEntry, PriorInput, Registry, ScalarForces, ScalarInput,
    ScalarPrior,
};
pub use crate::train::metrics::evaluate;
pub use crate::train::{train, TrainConfig};
// Shown as candle's, not copied into these docs.
#[doc(no_inline)]
pub use candle_core::{DType, Tensor};
