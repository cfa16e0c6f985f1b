//! The residual prior (thesis 5.3): a DeLaN prior plus a feed-forward network that learns
//! the torque the prior cannot express,
//!
//! ```text
//! tau = H qdd + c + g + nu(q, qd, qdd)
//! ```
//!
//! trained in stages so that nu learns only what the prior misses: the residual's output
//! layer starts at exactly zero and its parameters are frozen until the `join` stage (a
//! number of epochs offline, of steps online); until then the model is the base prior
//! alone. The decomposition reports nu as the non-conservative part `residual`.
use crate::error::{Error, Result};
use crate::nn::activation::Activation;
use crate::nn::features::Features;
use crate::nn::layer::LayerInit;
use crate::prior::scalar::{ScalarForces, ScalarInput, ScalarPrior};
use crate::prior::{
    parse_config, to_config, Forces, HeadSpec, NetworkInput, NetworkSpec, ParamStage, ParamStore,
    Penalty, Prior, PriorConfig, PriorEntry, PriorInput, Properties, Stage,
};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

/// Settings of the residual prior.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResidualConfig {
    /// The prior the residual is added to (any registered conservative prior).
    pub base: PriorConfig,
    /// When nu starts training; before, it is exactly zero.
    pub join: Stage,
    /// Freeze the base prior's parameters from `join` on, so nu fits exactly what the
    /// trained prior leaves (sequential training).
    pub freeze_base: bool,
    /// lambda of the penalty lambda mean_b sum_j w_j nu_j^2 (relative to the loss, with the
    /// loss's per-joint weights w): nu stays small unless the prior cannot explain the torque.
    pub penalty: f64,
    /// Hidden sizes and activation of nu; `null`: the model's.
    pub width: Option<usize>,
    pub depth: Option<usize>,
    pub activation: Option<Activation>,
}

impl Default for ResidualConfig {
    /// The energy prior; nu joins after 2,000 optimiser steps (about the point where the
    /// prior alone stops improving quickly on the character data at the public budget),
    /// the model's sizes.
    fn default() -> Self {
        Self {
            base: PriorConfig::energy(Default::default()),
            join: Stage::Steps(2000),
            freeze_base: false,
            penalty: 0.0,
            width: None,
            depth: None,
            activation: None,
        }
    }
}

/// The registry entry of [`ResidualPrior`].
pub const ENTRY: PriorEntry = PriorEntry {
    name: "residual",
    about: "a conservative prior (energy by default) plus a FF-NN residual nu(q, qd, qdd) that joins training later (thesis 5.3)",
    default_config: || to_config(&ResidualConfig::default()),
    build: |v, registry| {
        let cfg: ResidualConfig = parse_config("residual", v)?;
        if let Some(a) = cfg.activation {
            a.validate()?;
        }
        if !(cfg.penalty.is_finite() && cfg.penalty >= 0.0) {
            return Err(Error::PriorConfig {
                prior: "residual".into(),
                reason: format!("penalty must be finite and >= 0, got {}", cfg.penalty),
            });
        }
        super::check_network_sizes("residual", cfg.width, cfg.depth)?;
        let base = registry.build(&cfg.base)?;
        if !base.non_conservative().is_empty() {
            return Err(Error::PriorConfig {
                prior: "residual".into(),
                reason: format!(
                    "base prior '{}' is not conservative; the residual wraps a conservative prior",
                    cfg.base.name
                ),
            });
        }
        Ok(Box::new(ResidualPrior {
            cfg,
            base,
            split: None,
        }))
    },
};

/// A base prior plus the residual network nu.
#[derive(Debug)]
pub struct ResidualPrior {
    cfg: ResidualConfig,
    base: Box<dyn Prior>,
    /// The base's number of heads and networks (known once registered).
    split: Option<(usize, usize)>,
}

impl ResidualPrior {
    fn split(&self) -> Result<(usize, usize)> {
        self.split.ok_or_else(|| {
            Error::Usage("residual prior used before its parameters were registered".into())
        })
    }
}

impl Prior for ResidualPrior {
    fn name(&self) -> &str {
        "residual"
    }

    fn config(&self) -> serde_json::Value {
        let mut cfg = self.cfg.clone();
        cfg.base = PriorConfig::new(self.base.name(), self.base.config());
        to_config(&cfg)
    }

    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        self.base.heads(n)
    }

    fn networks(&self, n: usize) -> Vec<NetworkSpec> {
        let mut nets = self.base.networks(n);
        nets.push(NetworkSpec {
            name: "residual",
            input: NetworkInput::QQdQdd,
            features: Some(Features::Raw),
            outputs: n,
            width: self.cfg.width,
            depth: self.cfg.depth,
            activation: self.cfg.activation,
            // Zero output layer: nu is exactly 0 until it joins, so the base trains alone.
            output_init: LayerInit {
                gain: 0.0,
                bias: Some(0.0),
            },
            second_order: false,
            forces_hvp: false,
        });
        nets
    }

    fn register(&mut self, store: &mut ParamStore<'_>) -> Result<()> {
        let n = store.n_dof();
        self.split = Some((self.base.heads(n).len(), self.base.networks(n).len()));
        self.base.register(&mut store.scoped("base"))
    }

    fn stages(&self) -> Vec<ParamStage> {
        // The residual's own stage first: a parameter follows the first matching prefix.
        let mut s = vec![ParamStage {
            prefix: "net.residual.".into(),
            from: self.cfg.join,
            until: None,
        }];
        s.extend(self.base.stages());
        if self.cfg.freeze_base {
            s.push(ParamStage {
                prefix: String::new(),
                from: Stage::Steps(0),
                until: Some(self.cfg.join),
            });
        }
        s
    }

    fn penalty(&self, forces: &Forces) -> Result<Option<Penalty>> {
        if self.cfg.penalty == 0.0 {
            return Ok(None);
        }
        let nu = forces
            .non_conservative
            .iter()
            .find(|(n, _)| *n == "residual")
            .map(|(_, t)| t.clone())
            .ok_or_else(|| Error::Usage("residual forces lack their residual".into()))?;
        Ok(Some(Penalty {
            weight: self.cfg.penalty,
            x: nu,
        }))
    }

    fn non_conservative(&self) -> Vec<&'static str> {
        vec!["residual"]
    }

    fn forces(&self, x: &PriorInput<'_>) -> Result<Forces> {
        let (h, k) = self.split()?;
        let mut f = self.base.forces(&x.prefix(h, k))?;
        f.non_conservative
            .push(("residual", x.networks[k].value().clone()));
        Ok(f)
    }

    fn mass_matrix(&self, x: &PriorInput<'_>) -> Result<Tensor> {
        let (h, k) = self.split()?;
        self.base.mass_matrix(&x.prefix(h, k))
    }

    fn properties(&self) -> Properties {
        Properties {
            // nu(q, qd, qdd) makes forward dynamics an implicit equation in qdd.
            affine_in_qdd: false,
            ..self.base.properties()
        }
    }

    fn potential_energy(&self, x: &PriorInput<'_>) -> Result<Option<Tensor>> {
        let (h, k) = self.split()?;
        self.base.potential_energy(&x.prefix(h, k))
    }

    fn compile(&self, n_dof: usize) -> Result<Option<Box<dyn ScalarPrior>>> {
        let (h, k) = self.split()?;
        Ok(self.base.compile(n_dof)?.map(|base| {
            Box::new(CompiledResidual {
                base,
                heads: h,
                nets: k,
            }) as Box<dyn ScalarPrior>
        }))
    }
}

/// The compiled base plus the residual network's value.
#[derive(Clone, Debug)]
struct CompiledResidual {
    base: Box<dyn ScalarPrior>,
    heads: usize,
    nets: usize,
}

impl ScalarPrior for CompiledResidual {
    fn boxed_clone(&self) -> Box<dyn ScalarPrior> {
        Box::new(self.clone())
    }

    fn forces(&mut self, x: &ScalarInput<'_>, out: &mut ScalarForces) {
        self.base.forces(&x.prefix(self.heads, self.nets), out);
        let n = x.q.len();
        out.parts[0].copy_from_slice(&x.networks[self.nets].value[..n]);
    }

    fn mass_matrix(&mut self, x: &ScalarInput<'_>, h: &mut [f64]) {
        self.base.mass_matrix(&x.prefix(self.heads, self.nets), h)
    }

    fn mass_factor(&mut self, x: &ScalarInput<'_>, l: &mut [f64]) -> bool {
        self.base.mass_factor(&x.prefix(self.heads, self.nets), l)
    }

    fn potential_energy(&mut self, x: &ScalarInput<'_>) -> Option<f64> {
        self.base.potential_energy(&x.prefix(self.heads, self.nets))
    }
}
