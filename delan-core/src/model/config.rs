//! The configuration of a model: its network sizes and which model it is (DeLaN with a
//! prior, the FF-NN, or a registered kind), as stored in checkpoints.
use crate::error::{invalid, Result};
use crate::nn::activation::Activation;
use crate::nn::features::Features;
use crate::prior::PriorConfig;
use serde::{Deserialize, Serialize};

/// What a training run builds, by name: DeLaN, the FF-NN, or a kind registered in the
/// [`crate::prior::Registry`] (`gpr`, `svr`, `lwpr`, one of your own). Written as its name
/// (`"delan"`, `"ffnn"`, the kind's); delan-control's `ModelKind` adds the control loop's
/// fixed models (`pd`, `rne`) to it.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum ModelName {
    /// A Deep Lagrangian Network with a prior.
    Delan,
    /// The feed-forward network baseline.
    Ffnn,
    /// A registered model kind, by its registry name (checked against a registry where it
    /// is resolved, not here).
    Kind(String),
}

impl ModelName {
    /// The name it is written as.
    pub fn as_str(&self) -> &str {
        match self {
            Self::Delan => "delan",
            Self::Ffnn => "ffnn",
            Self::Kind(k) => k,
        }
    }
}

impl std::fmt::Display for ModelName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for ModelName {
    type Err = crate::Error;
    /// `delan`, `ffnn` (or `ff-nn`), or a kind's name, case-insensitive; `pd` and `rne` are
    /// the control loop's fixed models, which nothing trains.
    fn from_str(s: &str) -> Result<Self> {
        let key = s.trim().to_ascii_lowercase();
        match key.as_str() {
            "delan" => Ok(Self::Delan),
            "ffnn" | "ff-nn" => Ok(Self::Ffnn),
            "pd" | "rne" => invalid(
                "model",
                &key,
                "a fixed model of the control loop (`delan online --model`); it is not trained",
            ),
            "" => invalid("model", "''", "empty (delan, ffnn, or a registered kind)"),
            k if k.contains(char::is_whitespace) => invalid("model", k, "contains spaces"),
            _ => Ok(Self::Kind(key)),
        }
    }
}

impl From<ModelName> for String {
    fn from(m: ModelName) -> String {
        m.as_str().to_string()
    }
}

impl TryFrom<String> for ModelName {
    type Error = crate::Error;
    fn try_from(s: String) -> Result<Self> {
        s.parse()
    }
}

/// Sizes shared by both model kinds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// The public code's network: two hidden layers of 64 SoftPlus units, for `n_dof`
    /// joints.
    pub fn defaults(n_dof: usize) -> Self {
        Self {
            n_dof,
            width: 64,
            depth: 2,
            activation: Activation::SOFTPLUS,
        }
    }

    /// `depth` hidden layers of `width` units with `activation` for `n_dof` joints, checked
    /// ([`NetworkConfig::validate`]).
    pub fn new(n_dof: usize, width: usize, depth: usize, activation: Activation) -> Result<Self> {
        let network = Self {
            n_dof,
            width,
            depth,
            activation,
        };
        network.validate()?;
        Ok(network)
    }

    /// Rejects sizes no network can have.
    pub fn validate(&self) -> Result<()> {
        use crate::bounds::{MAX_DEPTH, MAX_DOF, MAX_WIDTH};
        if !(2..=MAX_DOF).contains(&self.n_dof) {
            return invalid("n_dof", self.n_dof, format!("must be in 2..={MAX_DOF}"));
        }
        if !(1..=MAX_WIDTH).contains(&self.width) {
            return invalid("width", self.width, format!("must be in 1..={MAX_WIDTH}"));
        }
        if !(1..=MAX_DEPTH).contains(&self.depth) {
            return invalid("depth", self.depth, format!("must be in 1..={MAX_DEPTH}"));
        }
        Ok(())
    }
}

/// Everything needed to rebuild a model's structure (weights aside).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "lowercase", deny_unknown_fields)]
pub enum ModelConfig {
    Delan {
        network: NetworkConfig,
        features: Features,
        prior: PriorConfig,
    },
    Ffnn {
        network: NetworkConfig,
    },
    /// The FF-NN as a forward model: the same MLP from (q, qd, tau) to qdd (what
    /// `--model ffnn --fit forward` trains); it has no inverse model.
    #[serde(rename = "ffnn-forward")]
    FfnnForward {
        network: NetworkConfig,
    },
    /// A registered model kind that is not a candle network ([`crate::learners::kinds`]): its name,
    /// joints and settings; what it learned is in the checkpoint's state file.
    Baseline {
        kind: String,
        n_dof: usize,
        config: serde_json::Value,
    },
}

impl ModelConfig {
    /// The network sizes of DeLaN and the FF-NN; `None` for a baseline kind.
    pub fn network(&self) -> Option<&NetworkConfig> {
        match self {
            ModelConfig::Delan { network, .. }
            | ModelConfig::Ffnn { network }
            | ModelConfig::FfnnForward { network } => Some(network),
            ModelConfig::Baseline { .. } => None,
        }
    }

    /// Degrees of freedom.
    pub fn n_dof(&self) -> usize {
        match self {
            ModelConfig::Delan { network, .. }
            | ModelConfig::Ffnn { network }
            | ModelConfig::FfnnForward { network } => network.n_dof,
            ModelConfig::Baseline { n_dof, .. } => *n_dof,
        }
    }

    /// `delan`, `ffnn`, or the baseline's kind (`gpr`, ...).
    pub fn kind(&self) -> &str {
        match self {
            ModelConfig::Delan { .. } => "delan",
            ModelConfig::Ffnn { .. } => "ffnn",
            ModelConfig::FfnnForward { .. } => "ffnn-forward",
            ModelConfig::Baseline { kind, .. } => kind,
        }
    }

    /// The prior's name for DeLaN, `None` for the other kinds.
    pub fn prior_name(&self) -> Option<&str> {
        match self {
            ModelConfig::Delan { prior, .. } => Some(prior.name.as_str()),
            _ => None,
        }
    }

    /// What a model is called in reports: the prior's name for DeLaN, else its kind.
    pub fn label(&self) -> &str {
        self.prior_name().unwrap_or_else(|| self.kind())
    }
}
