//! The `svr` model kind: its settings (the fit and its validation search, the online
//! window), the fitted SVR as a [`Baseline`] and its registry entry [`SVR`].
use super::{OnlineSvr, Svr, SvrConfig, SvrParams};
use crate::bounds::check_count;
use crate::dataset::Samples;
use crate::error::{Error, Result};
use crate::learners::kinds::{
    check_dims, decode_state, push_rows, settings, Baseline, Fitted, ModelEntry, OnlineBaseline,
    RefitCache,
};
use crate::learners::regressor::inverse_dynamics_rows;
use crate::learners::regressor::{KERNEL_ROWS_WHY, MAX_KERNEL_ROWS};
use serde::{Deserialize, Serialize};

/// Settings of the `svr` kind: the fit and its validation search, and the online form's
/// sliding window (refit after each executed trajectory).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SvrSettings {
    pub fit: SvrConfig,
    /// Samples the online SVR keeps (the newest); refit after each executed trajectory.
    pub online_window: usize,
    /// (C, epsilon, gamma) of the online refits: a run has no validation set to search on,
    /// so they are fixed beforehand (the middle of the offline grid by default).
    pub online: SvrParams,
}

impl Default for SvrSettings {
    fn default() -> Self {
        Self {
            fit: SvrConfig::default(),
            online_window: 1500,
            online: SvrParams {
                c: 10.0,
                epsilon: 0.01,
                gamma: 0.2,
            },
        }
    }
}

impl SvrSettings {
    /// Refuses out-of-range fields, naming them.
    pub fn validate(&self) -> Result<()> {
        self.fit.validate()?;
        self.online.validate("svr.online")?;
        check_count(
            "svr.online_window",
            self.online_window,
            2,
            MAX_KERNEL_ROWS,
            KERNEL_ROWS_WHY,
        )
    }
}

/// Epsilon-SVR with an RBF kernel per joint; (C, epsilon, gamma) chosen by a grid search on
/// the validation samples (never the test ones). Without validation samples the last tenth
/// of the training samples (a contiguous tail) validates.
pub const SVR: ModelEntry = ModelEntry {
    name: "svr",
    about: "epsilon-SVR with an RBF kernel per joint, (C, epsilon, gamma) searched on validation samples",
    default_config: || crate::prior::to_config(&SvrSettings::default()),
    validate: |v| settings::<SvrSettings>("svr", v)?.validate(),
    fit: |v, input| {
        let cfg: SvrSettings = settings("svr", v)?;
        cfg.validate()?;
        let n = input.train.n_dof;
        let (train, val) = match input.validation {
            Some(val) => (input.train.clone(), val.clone()),
            None => tail_split(input.train, 0.1)?,
        };
        let (x, y) = inverse_dynamics_rows(&train);
        let (xv, yv) = inverse_dynamics_rows(&val);
        let mut fit = cfg.fit.clone();
        fit.seed ^= input.seed;
        let model = Svr::fit_search_with(&x, &y, &xv, &yv, 3 * n, n, &fit, input.control)?;
        Ok(fitted_svr(v.clone(), model))
    },
    load: |v, n, bytes| {
        let model: Svr = decode_state("svr", bytes)?;
        model.check()?;
        check_dims("svr", &model, n)?;
        Ok(fitted_svr(v.clone(), model))
    },
    online: |v, n, seed| {
        let cfg: SvrSettings = settings("svr", v)?;
        cfg.validate()?;
        let mut fit = cfg.fit.clone();
        fit.seed ^= seed;
        Ok(Box::new(OnlineSvrForm {
            config: v.clone(),
            inner: OnlineSvr::new(3 * n, n, cfg.online_window, &[cfg.online], fit.tolerance)?,
            cache: RefitCache::default(),
        }))
    },
};

/// The last `fraction` of the samples (in order) apart: the contiguous tail validates.
fn tail_split(s: &Samples, fraction: f64) -> Result<(Samples, Samples)> {
    let len = s.len();
    let k = ((len as f64) * fraction).round().max(1.0) as usize;
    if k >= len {
        return Err(Error::Config(format!(
            "{len} samples are too few for a validation tail"
        )));
    }
    let head: Vec<usize> = (0..len - k).collect();
    let tail: Vec<usize> = (len - k..len).collect();
    Ok((s.select(&head), s.select(&tail)))
}

struct OnlineSvrForm {
    config: serde_json::Value,
    inner: OnlineSvr,
    cache: RefitCache,
}

impl OnlineBaseline for OnlineSvrForm {
    fn add(&mut self, s: &Samples) -> Result<()> {
        let (x, y) = inverse_dynamics_rows(s);
        push_rows(&x, &y, s.n_dof, |xi, yi| self.inner.push(xi, yi))?;
        self.cache.invalidate();
        Ok(())
    }
    fn snapshot(&mut self) -> Result<Box<dyn Baseline>> {
        let (inner, config) = (&mut self.inner, &self.config);
        self.cache.get(|| {
            let m = inner.refit()?.clone();
            Ok(fitted_svr(config.clone(), m))
        })
    }
}

/// A fitted SVR with its settings, as a [`Baseline`].
fn fitted_svr(config: serde_json::Value, model: Svr) -> Box<dyn Baseline> {
    Box::new(Fitted {
        kind: "svr",
        config,
        model,
        describe: describe_svr,
    })
}

fn describe_svr(m: &Svr) -> serde_json::Value {
    serde_json::json!({ "support_vectors": m.support_counts() })
}
