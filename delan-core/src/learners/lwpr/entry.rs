//! The `lwpr` model kind: its settings, the fitted LWPR as a [`Baseline`] and its registry
//! entry [`LWPR`]; its online form updates sample by sample.
use super::{Lwpr, LwprConfig};
use crate::dataset::Samples;
use crate::error::{Error, Result};
use crate::learners::kinds::{
    check_dims, decode_state, push_rows, settings, Baseline, Fitted, ModelEntry, OnlineBaseline,
};
use crate::learners::regressor::{inverse_dynamics_rows, Standardizer};
use serde::{Deserialize, Serialize};

/// Settings of the `lwpr` kind.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LwprSettings {
    pub fit: LwprConfig,
}

/// Locally weighted projection regression (Vijayakumar et al. 2005): receptive fields with
/// incremental PLS, O(1) per update in the samples seen; its online form updates sample by
/// sample.
pub const LWPR: ModelEntry = ModelEntry {
    name: "lwpr",
    about: "locally weighted projection regression (incremental, receptive fields with local PLS)",
    default_config: || crate::prior::to_config(&LwprSettings::default()),
    validate: |v| settings::<LwprSettings>("lwpr", v)?.fit.validate(),
    fit: |v, input| {
        let cfg: LwprSettings = settings("lwpr", v)?;
        cfg.fit.validate()?;
        let (x, y) = inverse_dynamics_rows(input.train);
        let n = input.train.n_dof;
        let mut fit = cfg.fit.clone();
        fit.seed ^= input.seed;
        let model = Lwpr::fit_with(&x, 3 * n, &y, n, &fit, input.control)?;
        Ok(fitted_lwpr(v.clone(), model))
    },
    load: |v, n, bytes| {
        let model: Lwpr = decode_state("lwpr", bytes)?;
        model.check()?;
        check_dims("lwpr", &model, n)?;
        Ok(fitted_lwpr(v.clone(), model))
    },
    online: |v, _n, seed| {
        let cfg: LwprSettings = settings("lwpr", v)?;
        cfg.fit.validate()?;
        let mut fit = cfg.fit.clone();
        fit.seed ^= seed;
        Ok(Box::new(OnlineLwprForm {
            config: v.clone(),
            fit,
            model: None,
        }))
    },
};

struct OnlineLwprForm {
    config: serde_json::Value,
    fit: LwprConfig,
    /// Created from the first trajectory, whose ranges fix the units of the distance metric.
    model: Option<Lwpr>,
}

impl OnlineBaseline for OnlineLwprForm {
    fn add(&mut self, s: &Samples) -> Result<()> {
        let (x, y) = inverse_dynamics_rows(s);
        let n = s.n_dof;
        let model = match &mut self.model {
            Some(m) => m,
            None => self.model.insert(Lwpr::new(
                3 * n,
                n,
                self.fit.clone(),
                Standardizer::fit(&x, 3 * n),
                Standardizer::fit(&y, n),
            )?),
        };
        push_rows(&x, &y, n, |xi, yi| model.update(xi, yi))
    }
    fn snapshot(&mut self) -> Result<Box<dyn Baseline>> {
        let model = self
            .model
            .clone()
            .ok_or_else(|| Error::Usage("lwpr: no samples yet".into()))?;
        Ok(fitted_lwpr(self.config.clone(), model))
    }
}
/// A fitted LWPR with its settings, as a [`Baseline`].
fn fitted_lwpr(config: serde_json::Value, model: Lwpr) -> Box<dyn Baseline> {
    Box::new(Fitted {
        kind: "lwpr",
        config,
        model,
        describe: describe_lwpr,
    })
}

fn describe_lwpr(m: &Lwpr) -> serde_json::Value {
    serde_json::json!({ "receptive_fields": m.field_counts() })
}
