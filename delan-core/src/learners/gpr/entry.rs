//! The `gpr` model kind: its settings, the fitted GP as a [`Baseline`] (with the predictive
//! variance) and its registry entry [`GPR`], over the numerics of this folder.
use super::{Gpr, GprConfig, GprWorkspace, OnlineGpr};
use crate::bounds::check_count;
use crate::dataset::Samples;
use crate::error::Result;
use crate::learners::kinds::{
    check_dims, decode_state, encode_state, push_rows, settings, Baseline, ModelEntry,
    OnlineBaseline, RefitCache,
};
use crate::learners::regressor::{
    inverse_dynamics_rows, Regressor, KERNEL_ROWS_WHY, MAX_KERNEL_ROWS,
};
use serde::{Deserialize, Serialize};

/// Settings of the `gpr` kind: the fit, and the online form's sliding window.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GprSettings {
    pub fit: GprConfig,
    /// Samples the online GP keeps (the newest); each refit costs O(W^3) per joint.
    pub online_window: usize,
}

impl Default for GprSettings {
    fn default() -> Self {
        Self {
            fit: GprConfig::default(),
            online_window: 1000,
        }
    }
}

/// A GP with its workspace for the variance.
#[derive(Clone, Debug)]
struct FittedGpr {
    config: serde_json::Value,
    model: Gpr,
    ws: GprWorkspace,
    mean: Vec<f64>,
}

impl FittedGpr {
    fn new(config: serde_json::Value, model: Gpr) -> Self {
        let ws = model.workspace();
        let n = model.output_dim();
        Self {
            config,
            model,
            ws,
            mean: vec![0.0; n],
        }
    }
}

impl Baseline for FittedGpr {
    fn kind(&self) -> &str {
        "gpr"
    }
    fn config(&self) -> serde_json::Value {
        self.config.clone()
    }
    fn n_dof(&self) -> usize {
        self.model.output_dim()
    }
    fn predict(&mut self, x: &[f64], out: &mut [f64]) {
        self.model.predict_unchecked(x, out);
    }
    fn variance(&mut self, x: &[f64], out: &mut [f64]) -> bool {
        self.model
            .predict_with_variance(x, &mut self.mean, out, &mut self.ws)
            .is_ok()
    }
    fn state(&self) -> Result<Vec<u8>> {
        encode_state("gpr", &self.model)
    }
    fn boxed_clone(&self) -> Box<dyn Baseline> {
        Box::new(self.clone())
    }
    fn report(&self) -> serde_json::Value {
        serde_json::json!({ "basis_samples": self.model.basis_len() })
    }
}

/// Gaussian process regression: one GP per joint, ARD squared-exponential kernel on
/// (q, qd, qdd), hyperparameters by maximising the log marginal likelihood; exact up to
/// `fit.max_exact` samples, FITC with inducing points (`fit.sparse`) beyond.
pub const GPR: ModelEntry = ModelEntry {
    name: "gpr",
    about: "Gaussian process regression per joint (ARD squared exponential, marginal likelihood; exact or FITC sparse)",
    default_config: || crate::prior::to_config(&GprSettings::default()),
    validate: |v| settings::<GprSettings>("gpr", v)?.validate(),
    fit: |v, input| {
        let cfg: GprSettings = settings("gpr", v)?;
        cfg.validate()?;
        let (x, y) = inverse_dynamics_rows(input.train);
        let n = input.train.n_dof;
        let mut fit = cfg.fit.clone();
        fit.seed ^= input.seed;
        let model = Gpr::fit_with(&x, 3 * n, &y, n, &fit, input.control)?;
        Ok(Box::new(FittedGpr::new(v.clone(), model)))
    },
    load: |v, n, bytes| {
        let model: Gpr = decode_state("gpr", bytes)?;
        model.check()?;
        check_dims("gpr", &model, n)?;
        Ok(Box::new(FittedGpr::new(v.clone(), model)))
    },
    online: |v, n, seed| {
        let cfg: GprSettings = settings("gpr", v)?;
        cfg.validate()?;
        let mut fit = cfg.fit.clone();
        fit.seed ^= seed;
        Ok(Box::new(OnlineGprForm {
            config: v.clone(),
            inner: OnlineGpr::new(3 * n, n, cfg.online_window, fit)?,
            cache: RefitCache::default(),
        }))
    },
};

impl GprSettings {
    /// Refuses out-of-range fields, naming them.
    pub fn validate(&self) -> Result<()> {
        self.fit.validate()?;
        check_count(
            "gpr.online_window",
            self.online_window,
            2,
            MAX_KERNEL_ROWS,
            KERNEL_ROWS_WHY,
        )
    }
}

struct OnlineGprForm {
    config: serde_json::Value,
    inner: OnlineGpr,
    cache: RefitCache,
}

impl OnlineBaseline for OnlineGprForm {
    fn add(&mut self, s: &Samples) -> Result<()> {
        let (x, y) = inverse_dynamics_rows(s);
        push_rows(&x, &y, s.n_dof, |xi, yi| self.inner.push(xi, yi))?;
        self.cache.invalidate();
        Ok(())
    }
    fn snapshot(&mut self) -> Result<Box<dyn Baseline>> {
        let (inner, config) = (&mut self.inner, &self.config);
        self.cache.get(|| {
            let g = inner.refit()?.clone();
            Ok(Box::new(FittedGpr::new(config.clone(), g)))
        })
    }
}
