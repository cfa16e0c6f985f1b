//! Priors by name: the registry that the command line, checkpoints, the online learner and
//! the experiments resolve prior names through. Built-in and user priors register the same
//! way, with a [`PriorEntry`]. Model kinds that are not candle networks (GPR, SVR, LWPR,
//! ...) are found here too, by name, with a [`crate::learners::kinds::ModelEntry`].
use crate::error::{Error, Result};
use crate::learners::kinds::ModelEntry;
use crate::prior::{Prior, PriorConfig};
use std::collections::BTreeMap;
use std::fmt;

/// A prior's registration: its name, a one-line description, its default settings and the
/// function that builds it from settings (given the registry, so that a prior can wrap
/// another registered prior).
#[derive(Clone, Copy)]
pub struct PriorEntry {
    pub name: &'static str,
    pub about: &'static str,
    pub default_config: fn() -> serde_json::Value,
    /// Builds the prior from complete settings; an unknown or missing field is an error
    /// naming it ([`crate::prior::parse_config`]).
    pub build: fn(&serde_json::Value, &Registry) -> Result<Box<dyn Prior>>,
}

impl fmt::Debug for PriorEntry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PriorEntry")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

/// The priors and the model kinds known by name.
#[derive(Clone, Debug, Default)]
pub struct Registry {
    priors: BTreeMap<&'static str, PriorEntry>,
    models: BTreeMap<&'static str, ModelEntry>,
}

/// Names no model kind may take: the candle models and the control loop's fixed models.
pub const RESERVED_MODEL_NAMES: [&str; 4] = ["delan", "ffnn", "pd", "rne"];

impl Registry {
    /// No priors at all.
    pub fn empty() -> Self {
        Self::default()
    }

    /// The entries delan-core defines: the priors `thesis`, `energy`, `friction`,
    /// `residual`, `blackbox-lagrangian`, `hamiltonian`, `blackbox-hamiltonian` and the model
    /// kinds `gpr`, `svr`, `lwpr`.
    ///
    /// This is not the shipped catalog: kinds that need a rigid-body model (`rne-residual`)
    /// and the robots live in delan-control, whose `Catalog::builtin()` adds them to these.
    /// Every command resolves names through the catalog `main` hands it.
    pub fn core() -> Self {
        let mut r = Self::empty();
        for e in [
            super::thesis::ENTRY,
            super::energy::ENTRY,
            super::friction::ENTRY,
            super::residual::ENTRY,
            super::blackbox::ENTRY,
            super::hamiltonian::ENTRY,
            super::blackbox_hamiltonian::ENTRY,
        ] {
            r.register(e).expect("built-in names are distinct");
        }
        for m in [crate::learners::gpr::GPR, crate::learners::lwpr::LWPR] {
            r.register_model(m).expect("built-in names are distinct");
        }
        // Its solver is linfa-svm (feature `svr`); without it the kind is left out.
        #[cfg(feature = "svr")]
        r.register_model(crate::learners::svr::SVR)
            .expect("built-in names are distinct");
        r
    }

    /// Adds a model kind; a name already taken (or reserved) is an error.
    pub fn register_model(&mut self, entry: ModelEntry) -> Result<()> {
        check_name("model kind", entry.name)?;
        if RESERVED_MODEL_NAMES.contains(&entry.name) || self.models.contains_key(entry.name) {
            return Err(Error::Config(format!(
                "a model kind named '{}' is already registered",
                entry.name
            )));
        }
        self.models.insert(entry.name, entry);
        Ok(())
    }

    /// The registered model kinds' names, sorted.
    pub fn model_names(&self) -> Vec<&'static str> {
        self.models.keys().copied().collect()
    }

    /// The model kind registrations, sorted by name.
    pub fn model_entries(&self) -> impl Iterator<Item = &ModelEntry> {
        self.models.values()
    }

    /// A model kind's registration; an unknown name is an error that lists the known ones.
    pub fn model_entry(&self, name: &str) -> Result<&ModelEntry> {
        // A shipped kind this build left out says which feature brings it back.
        #[cfg(not(feature = "svr"))]
        if name == crate::learners::svr::SVR.name && !self.models.contains_key(name) {
            return Err(Error::Config(
                "model kind 'svr' is not in this build: enable the `svr` feature of delan-core"
                    .into(),
            ));
        }
        self.models.get(name).ok_or_else(|| Error::UnknownModel {
            name: name.to_string(),
            known: RESERVED_MODEL_NAMES[..2]
                .iter()
                .copied()
                .chain(self.model_names())
                .collect::<Vec<_>>()
                .join(", "),
        })
    }

    /// The settings of model kind `name`: its defaults with `overrides` merged over them,
    /// checked by the kind's own rules (an unknown field is an error naming it).
    pub fn resolve_model(
        &self,
        name: &str,
        overrides: Option<&serde_json::Value>,
    ) -> Result<serde_json::Value> {
        let entry = self.model_entry(name)?;
        let mut config = (entry.default_config)();
        if let Some(o) = overrides {
            if !o.is_object() {
                return Err(Error::Config(format!(
                    "{name} settings must be a JSON object, got {o}"
                )));
            }
            merge(&mut config, o);
        }
        (entry.validate)(&config)?;
        Ok(config)
    }

    /// Adds a prior; a name already taken is an error.
    pub fn register(&mut self, entry: PriorEntry) -> Result<()> {
        check_name("prior", entry.name)?;
        if self.priors.contains_key(entry.name) {
            return Err(Error::Config(format!(
                "a prior named '{}' is already registered",
                entry.name
            )));
        }
        self.priors.insert(entry.name, entry);
        Ok(())
    }

    /// The registered names, sorted.
    pub fn names(&self) -> Vec<&'static str> {
        self.priors.keys().copied().collect()
    }

    /// The registrations, sorted by name.
    pub fn entries(&self) -> impl Iterator<Item = &PriorEntry> {
        self.priors.values()
    }

    /// A prior's registration; an unknown name is an error that lists the known ones.
    pub fn entry(&self, name: &str) -> Result<&PriorEntry> {
        self.priors.get(name).ok_or_else(|| Error::UnknownPrior {
            name: name.to_string(),
            known: self.names().join(", "),
        })
    }

    /// Builds the prior a [`PriorConfig`] names.
    pub fn build(&self, cfg: &PriorConfig) -> Result<Box<dyn Prior>> {
        let entry = self.entry(&cfg.name)?;
        let prior = (entry.build)(&cfg.config, self)?;
        if prior.name() != entry.name {
            return Err(Error::Config(format!(
                "the prior registered as '{}' calls itself '{}'",
                entry.name,
                prior.name()
            )));
        }
        Ok(prior)
    }

    /// The settings of prior `name`: its defaults with `overrides` (a JSON object, merged
    /// recursively) on top, checked by building the prior. Unknown fields in `overrides`
    /// are errors naming them.
    pub fn resolve(
        &self,
        name: &str,
        overrides: Option<&serde_json::Value>,
    ) -> Result<PriorConfig> {
        self.resolve_built(name, overrides).map(|(cfg, _)| cfg)
    }

    /// [`Registry::resolve`], keeping the prior it built to check the settings: a caller
    /// that goes on to use the prior (training builds a model with it) builds it once.
    pub(crate) fn resolve_built(
        &self,
        name: &str,
        overrides: Option<&serde_json::Value>,
    ) -> Result<(PriorConfig, Box<dyn Prior>)> {
        let entry = self.entry(name)?;
        let mut config = (entry.default_config)();
        if let Some(o) = overrides {
            if !o.is_object() {
                return Err(Error::PriorConfig {
                    prior: name.to_string(),
                    reason: format!("settings must be a JSON object, got {o}"),
                });
            }
            merge(&mut config, o);
        }
        let cfg = PriorConfig::new(name, config);
        let prior = self.build(&cfg)?;
        Ok((cfg, prior))
    }
}

/// A registration name is non-empty and has no whitespace (it is typed on command lines).
fn check_name(what: &str, name: &str) -> Result<()> {
    if name.trim().is_empty() || name.contains(char::is_whitespace) {
        return Err(Error::Config(format!(
            "{what} name '{name}' must be non-empty and without spaces"
        )));
    }
    Ok(())
}

/// Recursively overwrites `base` with `over`: objects merge key by key, anything else
/// replaces. Keys `base` lacks are added (and then rejected by the prior's strict parser).
/// A nested prior (an object with a `name`) that names a different prior replaces the old
/// one whole: the old prior's settings mean nothing to the new one. Likewise a one-key
/// object over a one-key object with another key is an enum variant switch (serde's
/// externally tagged enums, e.g. `{"steps": 2000}` -> `{"epochs": 500}`) and replaces it.
pub fn merge(base: &mut serde_json::Value, over: &serde_json::Value) {
    merge_at(base, over, 0);
}

/// [`merge`] at nesting `depth`. The variant switch applies below the top level only: a
/// prior's own settings may have a single field (`{"mass": ...}`), and an unknown key over
/// them must stay an unknown key (named by the strict parser), not replace them.
fn merge_at(base: &mut serde_json::Value, over: &serde_json::Value, depth: usize) {
    let replaces = |b: &serde_json::Map<String, serde_json::Value>,
                    o: &serde_json::Map<String, serde_json::Value>| {
        let variant_switch = depth > 0 && b.len() == 1 && o.len() == 1 && b.keys().ne(o.keys());
        variant_switch || matches!((b.get("name"), o.get("name")), (Some(x), Some(y)) if x != y)
    };
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) if !replaces(b, o) => {
            for (k, v) in o {
                match b.get_mut(k) {
                    Some(slot) => merge_at(slot, v, depth + 1),
                    None => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, o) => *b = o.clone(),
    }
}
