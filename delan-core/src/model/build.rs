//! [`Model`]: any of the models, built from a [`ModelConfig`](super::ModelConfig).
use super::baseline::BaselineModel;
use super::config::ModelConfig;
use super::delan::Delan;
use super::dynamics::{Decomposition, InverseDynamics};
use super::ffnn::Ffnn;
use crate::error::{Error, Result};
use crate::learners::kinds::FitInput;
use crate::nn::params::{Initializer, Params};
use crate::prior::{ParamStage, Prior, Registry};
use candle_core::{DType, Tensor};

/// Any model, built from a [`ModelConfig`] (a baseline kind is fitted instead, see
/// [`crate::learners::kinds`]).
#[derive(Debug)]
pub enum Model {
    Delan(Delan),
    Ffnn(Ffnn),
    Baseline(BaselineModel),
}

impl Model {
    /// A seeded model of the configured kind (public PyTorch initialisation), its prior
    /// resolved through `registry` (there is no default registry: a prior it lacks is an
    /// error naming it).
    pub fn new(config: &ModelConfig, registry: &Registry, dtype: DType, seed: u64) -> Result<Self> {
        Self::build(config, registry, dtype, Initializer::new(seed))
    }

    /// A model of the configured kind, its prior resolved through `registry`, its weights
    /// from `init`.
    pub fn build(
        config: &ModelConfig,
        registry: &Registry,
        dtype: DType,
        init: Initializer,
    ) -> Result<Self> {
        Self::build_with(config, None, registry, dtype, init)
    }

    /// [`Model::build`]; a DeLaN takes `prior` where the caller has built it already from
    /// `registry` with the configuration's settings (`None`: built here), so one training
    /// run builds its prior once.
    pub(crate) fn build_with(
        config: &ModelConfig,
        prior: Option<Box<dyn Prior>>,
        registry: &Registry,
        dtype: DType,
        init: Initializer,
    ) -> Result<Self> {
        Ok(match config {
            ModelConfig::Delan {
                network,
                features,
                prior: prior_config,
            } => {
                let prior = match prior {
                    Some(p) => p,
                    None => registry.build(prior_config)?,
                };
                Model::Delan(Delan::build_with(
                    *network, *features, prior, registry, dtype, init,
                )?)
            }
            ModelConfig::Ffnn { network } => Model::Ffnn(Ffnn::with_init(*network, dtype, init)?),
            ModelConfig::FfnnForward { network } => {
                let mut f = Ffnn::with_init(*network, dtype, init)?;
                f.forward_model = true;
                Model::Ffnn(f)
            }
            ModelConfig::Baseline { kind, .. } => {
                registry.model_entry(kind)?;
                return Err(Error::Usage(format!(
                    "model kind '{kind}' is fitted to data, not built with initial weights: \
                     use delan_core::learners::kinds::fit (or load its checkpoint)"
                )));
            }
        })
    }

    /// The configuration that rebuilds this model's structure.
    pub fn config(&self) -> ModelConfig {
        match self {
            Model::Delan(d) => ModelConfig::Delan {
                network: d.network,
                features: d.features,
                prior: d.prior_config(),
            },
            Model::Ffnn(f) if f.forward_model => ModelConfig::FfnnForward { network: f.network },
            Model::Ffnn(f) => ModelConfig::Ffnn { network: f.network },
            Model::Baseline(b) => ModelConfig::Baseline {
                kind: b.kind.clone(),
                n_dof: b.n_dof,
                config: b.config(),
            },
        }
    }

    /// An independent copy with the current weights (a snapshot that later training of
    /// `self` does not change). A DeLaN whose prior was not built through a registry cannot
    /// be copied.
    pub fn deep_copy(&self) -> Result<Model> {
        if let Model::Baseline(b) = self {
            return Ok(Model::Baseline(BaselineModel::new(b.fitted())?));
        }
        let registry = match self {
            Model::Delan(d) => d.registry.clone().ok_or_else(|| {
                Error::Usage(format!(
                    "prior '{}' was not built through a registry, so the model cannot be copied; \
                     build it with Model::build or Delan::build",
                    d.prior.name()
                ))
            })?,
            Model::Ffnn(_) | Model::Baseline(_) => Registry::empty(),
        };
        let copy = Model::build(
            &self.config(),
            &registry,
            self.params().dtype(),
            Initializer::new(0),
        )?;
        copy.params()
            .load(&self.params().snapshot()?)
            .map_err(Error::Config)?;
        Ok(copy)
    }

    /// The model as the common interface.
    pub fn as_dyn(&self) -> &dyn InverseDynamics {
        match self {
            Model::Delan(d) => d,
            Model::Ffnn(f) => f,
            Model::Baseline(b) => b,
        }
    }

    /// The DeLaN inside, if it is one.
    pub fn as_delan(&self) -> Option<&Delan> {
        match self {
            Model::Delan(d) => Some(d),
            _ => None,
        }
    }

    /// The baseline inside, if it is one.
    pub fn as_baseline(&self) -> Option<&BaselineModel> {
        match self {
            Model::Baseline(b) => Some(b),
            _ => None,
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
    fn forward(&self, q: &Tensor, qd: &Tensor, tau: &Tensor) -> Result<Tensor> {
        self.as_dyn().forward(q, qd, tau)
    }
    fn has_forward(&self) -> bool {
        self.as_dyn().has_forward()
    }
    fn has_inverse(&self) -> bool {
        self.as_dyn().has_inverse()
    }
    fn describe(&self) -> String {
        self.as_dyn().describe()
    }
    fn unconstrained_mass_matrix(&self, q: &Tensor, qd: &Tensor) -> Result<Option<Tensor>> {
        self.as_dyn().unconstrained_mass_matrix(q, qd)
    }
    fn has_decomposition(&self) -> bool {
        self.as_dyn().has_decomposition()
    }
    fn stages(&self) -> Vec<ParamStage> {
        self.as_dyn().stages()
    }
    fn inverse_for_training(
        &self,
        q: &Tensor,
        qd: &Tensor,
        qdd: &Tensor,
    ) -> Result<(Tensor, Option<crate::prior::Penalty>)> {
        self.as_dyn().inverse_for_training(q, qd, qdd)
    }
}

/// Fits model kind `kind` with complete `settings` (see
/// [`crate::prior::Registry::resolve_model`]) and wraps it as a [`Model`].
pub fn fit_kind(
    registry: &crate::prior::Registry,
    kind: &str,
    settings: &serde_json::Value,
    input: &FitInput<'_>,
) -> Result<Model> {
    let entry = registry.model_entry(kind)?;
    (entry.validate)(settings)?;
    input.train.validate()?;
    if let Some(v) = input.validation {
        v.validate()?;
    }
    let fitted = (entry.fit)(settings, input)?;
    if fitted.kind() != entry.name || fitted.n_dof() != input.train.n_dof {
        return Err(Error::Config(format!(
            "model kind '{}' returned a '{}' model of {} joints for {} joints of data",
            entry.name,
            fitted.kind(),
            fitted.n_dof(),
            input.train.n_dof
        )));
    }
    Ok(Model::Baseline(BaselineModel::new(fitted)?))
}
