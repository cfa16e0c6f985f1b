//! Deep Lagrangian Networks (DeLaN) on candle.
//!
//! A DeLaN learns inverse dynamics tau = H(q) qdd + c(q, qd) + g(q) + tau_nc with the
//! Euler-Lagrange structure built in: H = L L^T + eps I from a network's Cholesky-like factor
//! L(q), the Coriolis term from dL/dq, which [`nn::layer::LagrangianLayer`]s carry through the
//! forward pass (and, for priors that need them, second derivatives: [`nn::layer::Jet2`]).
//! Priors ([`prior::Prior`]) decide how the networks' outputs become torques, and are found
//! by name in a [`prior::Registry`]; the FF-NN baseline ([`model::Ffnn`]) answers the same
//! interface ([`model::InverseDynamics`]). Models with a forward model
//! (qdd = H^-1 (tau - c - g - tau_nc), differentiable) train with an inverse, forward or
//! combined loss ([`train::Fit`]) and roll out through explicit Euler, symplectic Euler or
//! RK4 ([`rollout`]).
//!
//! A prior of your own is one type and one registry entry. Here: the energy prior plus a
//! learned viscous damping tau_nc = d * qd per joint, its coefficients registered in the
//! model's parameter store so the optimiser sees them (the full version, with a compiled
//! real-time path, checkpoints and an online pass, is `examples/custom_prior.rs`):
//!
//! ```
//! use delan_core::prelude::*;
//!
//! #[derive(Debug)]
//! struct Viscous { base: EnergyPrior, d: Option<Tensor> }
//!
//! impl Prior for Viscous {
//!     fn name(&self) -> &str { "viscous" }
//!     fn config(&self) -> serde_json::Value { to_config(&self.base.mass) }
//!     fn heads(&self, n: usize) -> Vec<HeadSpec> { self.base.heads(n) }
//!     fn register(&mut self, store: &mut ParamStore<'_>) -> delan_core::Result<()> {
//!         let n = store.n_dof();
//!         self.d = Some(store.add("d", vec![0.1; n], &[n])?);
//!         Ok(())
//!     }
//!     fn non_conservative(&self) -> Vec<&'static str> { vec!["damping"] }
//!     fn forces(&self, x: &PriorInput<'_>) -> delan_core::Result<Forces> {
//!         let mut f = self.base.forces(x)?;
//!         let d = self.d.as_ref().expect("registered").unsqueeze(0)?;
//!         f.non_conservative.push(("damping", x.qd.broadcast_mul(&d)?));
//!         Ok(f)
//!     }
//!     fn mass_matrix(&self, x: &PriorInput<'_>) -> delan_core::Result<Tensor> {
//!         self.base.mass_matrix(x)
//!     }
//! }
//!
//! let mut registry = Registry::core();
//! registry.register(PriorEntry {
//!     name: "viscous",
//!     about: "energy prior plus learned viscous damping",
//!     default_config: || to_config(&MassMatrixConfig::default()),
//!     build: |v, _| {
//!         let mass = parse_config("viscous", v)?;
//!         Ok(Box::new(Viscous { base: EnergyPrior { mass }, d: None }))
//!     },
//! })?;
//! let config = ModelConfig::Delan {
//!     network: NetworkConfig { n_dof: 2, width: 16, depth: 2, activation: Activation::SOFTPLUS },
//!     features: Features::Raw,
//!     prior: registry.resolve("viscous", None)?,
//! };
//! let model = Model::build(&config, &registry, DType::F64, Initializer::new(0))?;
//! // Samples of tau = 2 qdd + 0.5 qd: a mass and a damping to learn.
//! let (q, qd, qdd): (Vec<f64>, Vec<f64>, Vec<f64>) = (0..400)
//!     .map(|i| ((i as f64 * 0.1).sin(), (i as f64 * 0.37).cos(), (i as f64 * 0.23).sin()))
//!     .fold((vec![], vec![], vec![]), |mut a, (x, y, z)| {
//!         a.0.extend([x, -x]); a.1.extend([y, -y]); a.2.extend([z, -z]); a
//!     });
//! let tau = (0..800).map(|i| 2.0 * qdd[i] + 0.5 * qd[i]).collect();
//! let samples = Samples { n_dof: 2, q, qd, qdd, tau, truth: None };
//! let cfg = TrainConfig { epochs: 30, batch_size: 100, lr: 1e-2, ..Default::default() };
//! let before = evaluate(&model, &samples)?.torque_mse;
//! train(&model, &samples, None, &cfg, &mut |_| {})?;
//! let after = evaluate(&model, &samples)?;
//! assert!(after.torque_mse < before / 4.0);
//! assert!(after.non_conservative.is_some()); // reported apart from H qdd + c + g
//! // Without a compiled scalar path the predictor evaluates the candle code (not real-time).
//! let p = Predictor::<f64>::new(&model)?;
//! assert!(!p.is_realtime());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! The crate by concept, from the ground up: [`nn`] holds the network building blocks
//! (Lagrangian layers, activations, features, parameters); [`prior`] turns network outputs
//! into torques; [`learners`] are the model kinds that fit their own way (GPR, SVR, LWPR);
//! [`model`] builds any of them from a [`ModelConfig`]; [`dataset`] loads and splits data;
//! [`train`](mod@train) fits a model and measures it; [`io`] writes checkpoints and atomic outputs;
//! [`predictor`] compiles a trained model for the real-time loop; [`device`] says where
//! tensors live. [`prelude`] brings what a prior of your own or a training run needs.
/// The candle crates delan-core is built on, re-exported so a crate of your own (a prior, a
/// model kind) uses the very versions delan-core does without pinning them itself.
pub use candle_core as candle;
pub use candle_nn;

pub mod bounds;
pub(crate) mod cpu;
pub mod dataset;
pub mod device;
pub mod error;
pub mod io;
pub mod learners;
pub mod model;
pub mod nn;
pub mod predictor;
pub mod prelude;
pub mod prior;
pub mod request;
pub mod rollout;
pub mod train;

pub use dataset::{Samples, Trajectory, TrajectoryDataset};
pub use error::{Error, Result};
pub use model::{
    Decomposition, Delan, Ffnn, InverseDynamics, Model, ModelConfig, ModelName, NetworkConfig,
};
pub use nn::activation::Activation;
pub use nn::features::Features;
pub use prior::{
    BlackboxPrior, EnergyPrior, FrictionPrior, MassMatrixConfig, Prior, PriorConfig, Registry,
    ResidualPrior, ThesisPrior,
};
pub use train::{train, LossKind, TrainConfig, TrainReport, Trainer};
