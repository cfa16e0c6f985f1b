//! The models: DeLaN (trunk of Lagrangian layers + prior heads) and the FF-NN baseline, both
//! answering [`InverseDynamics`].
//!
//! Their parts: [`ModelConfig`] and [`NetworkConfig`] say what to build; [`Model`] is any
//! of them built; [`Delan`], [`Ffnn`] and [`BaselineModel`] (a fitted registered kind,
//! [`fit_kind`]) each answer [`InverseDynamics`].
mod baseline;
mod build;
mod config;
mod delan;
mod dynamics;
mod ffnn;

pub use baseline::BaselineModel;
pub use build::{fit_kind, Model};
pub use config::{ModelConfig, ModelName, NetworkConfig};
pub(crate) use delan::network_input_width;
pub use delan::Delan;
pub use dynamics::{Decomposition, InverseDynamics};
pub use ffnn::Ffnn;
