//! Deep Lagrangian Networks (DeLaN) on candle.
//!
//! A DeLaN learns inverse dynamics tau = H(q) qdd + c(q, qd) + g(q) with the Euler-Lagrange
//! structure built in: H = L L^T + eps I from a network's Cholesky-like factor L(q), the
//! Coriolis term from dL/dq, which [`layer::LagrangianLayer`]s carry through the forward
//! pass. Priors ([`prior::Prior`]) decide how head outputs become torques; the FF-NN
//! baseline ([`model::Ffnn`]) answers the same interface ([`model::InverseDynamics`]).
pub mod activation;
pub mod baselines;
pub mod checkpoint;
pub mod dataset;
pub mod error;
pub mod fastmath;
pub mod features;
pub mod layer;
pub mod linalg;
pub mod metrics;
pub mod model;
pub mod ops;
pub mod optim;
pub mod params;
pub mod predictor;
pub mod prior;
pub mod train;

pub use activation::Activation;
pub use dataset::{Samples, Trajectory, TrajectoryDataset};
pub use error::{Error, Result};
pub use features::Features;
pub use model::{Decomposition, Delan, Ffnn, InverseDynamics, Model, ModelConfig, NetworkConfig};
pub use prior::{EnergyPrior, MassMatrixConfig, Prior, PriorConfig, ThesisPrior};
pub use train::{train, LossKind, TrainConfig, TrainReport, Trainer};
