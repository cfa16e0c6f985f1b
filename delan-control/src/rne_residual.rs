//! The `rne-residual` model kind, the semi-parametric baseline of the inverse-dynamics
//! literature: a nominal rigid-body model from a bundled robot's URDF (possibly wrong: its
//! masses and inertias perturbed by `perturbation`, as an engineered model would be) plus a
//! Gaussian process fitted to that model's torque error:
//!
//! tau = RNEA_nominal(q, qd, qdd) + GP(q, qd, qdd),   GP fitted to tau - RNEA_nominal.
//!
//! It lives here rather than in delan-core because the nominal model needs delan-sim; the
//! `delan` binary registers it with [`register`]. The residual is a GP (the settings of the
//! `gpr` kind); an FF-NN residual is what the `residual` DeLaN prior does within DeLaN.
use crate::feedforward::{FeedForward, Rne};
use delan_core::learners::kinds::{
    decode_state, encode_state, push_rows, Baseline, FitInput, ModelEntry, OnlineBaseline,
    RefitCache,
};
use delan_core::learners::{self, Gpr, GprWorkspace, Regressor};
use delan_core::{Error, Registry, Result, Samples};
use serde::{Deserialize, Serialize};

/// Settings of the `rne-residual` kind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RneResidualConfig {
    /// Bundled robot whose URDF is the nominal model (two-link, wam7, panda).
    pub robot: String,
    /// Relative standard deviation of the nominal model's link masses and inertias (0: the
    /// URDF as it is).
    pub perturbation: f64,
    /// Seed of the perturbation.
    pub perturbation_seed: u64,
    /// The residual GP (the `gpr` kind's settings).
    pub residual: delan_core::learners::GprSettings,
}

impl Default for RneResidualConfig {
    fn default() -> Self {
        Self {
            robot: "two-link".into(),
            perturbation: 0.0,
            perturbation_seed: 0,
            residual: Default::default(),
        }
    }
}

impl RneResidualConfig {
    fn parse(v: &serde_json::Value) -> Result<Self> {
        let c: Self = delan_core::prior::parse_config("rne-residual", v)?;
        c.residual.validate()?;
        if !(c.perturbation.is_finite() && (0.0..=1.0).contains(&c.perturbation)) {
            return Err(Error::Config(format!(
                "rne-residual.perturbation = {} must be in [0, 1]",
                c.perturbation
            )));
        }
        c.nominal()?;
        Ok(c)
    }

    fn nominal(&self) -> Result<Rne> {
        Rne::perturbed(&self.robot, self.perturbation, self.perturbation_seed)
            .map_err(|e| Error::Config(format!("rne-residual.robot '{}': {e}", self.robot)))
    }
}

/// A fitted RNE + GP residual.
struct RneResidual {
    config: serde_json::Value,
    settings: RneResidualConfig,
    rne: Rne,
    gp: Gpr,
    ws: GprWorkspace,
    nominal: Vec<f64>,
    mean: Vec<f64>,
}

impl std::fmt::Debug for RneResidual {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RneResidual")
            .field("robot", &self.settings.robot)
            .field("basis", &self.gp.basis_len())
            .finish_non_exhaustive()
    }
}

impl RneResidual {
    fn new(config: serde_json::Value, settings: RneResidualConfig, gp: Gpr) -> Result<Self> {
        let rne = settings.nominal()?;
        let n = rne.model().nv();
        if gp.input_dim() != 3 * n || gp.output_dim() != n {
            return Err(Error::Config(format!(
                "rne-residual: the residual has {} inputs and {} outputs, robot '{}' {n} joints",
                gp.input_dim(),
                gp.output_dim(),
                settings.robot
            )));
        }
        Ok(Self {
            ws: gp.workspace(),
            config,
            settings,
            rne,
            gp,
            nominal: vec![0.0; n],
            mean: vec![0.0; n],
        })
    }
}

/// Rows x = [q, qd, qdd] and the residual targets tau - RNEA_nominal of a sample set.
fn residual_rows(rne: &mut Rne, s: &Samples) -> Result<(Vec<f64>, Vec<f64>)> {
    let n = s.n_dof;
    if rne.model().nv() != n {
        return Err(Error::Config(format!(
            "rne-residual: the data have {n} joints, the nominal robot {}",
            rne.model().nv()
        )));
    }
    let (x, mut y) = learners::inverse_dynamics_rows(s);
    let mut tau = vec![0.0; n];
    for (row, target) in x.chunks_exact(3 * n).zip(y.chunks_exact_mut(n)) {
        rne.inverse(&row[..n], &row[n..2 * n], &row[2 * n..], &mut tau)
            .map_err(|e| Error::Config(e.to_string()))?;
        for (t, r) in target.iter_mut().zip(&tau) {
            *t -= r;
        }
    }
    Ok((x, y))
}

impl Baseline for RneResidual {
    fn kind(&self) -> &str {
        "rne-residual"
    }
    fn config(&self) -> serde_json::Value {
        self.config.clone()
    }
    fn n_dof(&self) -> usize {
        self.gp.output_dim()
    }
    fn predict(&mut self, x: &[f64], out: &mut [f64]) {
        let n = self.nominal.len();
        // Lengths are the caller's to check (the predictor does), so RNE cannot fail here.
        let _ = self
            .rne
            .inverse(&x[..n], &x[n..2 * n], &x[2 * n..], &mut self.nominal);
        self.gp.predict_unchecked(x, out);
        for (o, r) in out.iter_mut().zip(&self.nominal) {
            *o += r;
        }
    }
    fn variance(&mut self, x: &[f64], out: &mut [f64]) -> bool {
        self.gp
            .predict_with_variance(x, &mut self.mean, out, &mut self.ws)
            .is_ok()
    }
    fn state(&self) -> Result<Vec<u8>> {
        encode_state("rne-residual", &self.gp)
    }
    fn boxed_clone(&self) -> Box<dyn Baseline> {
        Box::new(Self {
            config: self.config.clone(),
            settings: self.settings.clone(),
            rne: Rne::new(self.rne.model().clone()),
            gp: self.gp.clone(),
            ws: self.gp.workspace(),
            nominal: self.nominal.clone(),
            mean: self.mean.clone(),
        })
    }
    fn report(&self) -> serde_json::Value {
        serde_json::json!({
            "nominal_robot": self.settings.robot,
            "perturbation": self.settings.perturbation,
            "basis_samples": self.gp.basis_len(),
        })
    }
}

/// The online form: the residual GP on a sliding window of the newest samples.
struct OnlineRneResidual {
    config: serde_json::Value,
    settings: RneResidualConfig,
    rne: Rne,
    inner: delan_core::learners::OnlineGpr,
    cache: RefitCache,
}

impl OnlineBaseline for OnlineRneResidual {
    fn add(&mut self, s: &Samples) -> Result<()> {
        let (x, y) = residual_rows(&mut self.rne, s)?;
        push_rows(&x, &y, s.n_dof, |xi, yi| self.inner.push(xi, yi))?;
        self.cache.invalidate();
        Ok(())
    }
    fn snapshot(&mut self) -> Result<Box<dyn Baseline>> {
        let (inner, config, settings) = (&mut self.inner, &self.config, &self.settings);
        self.cache.get(|| {
            let gp = inner.refit()?.clone();
            Ok(Box::new(RneResidual::new(
                config.clone(),
                settings.clone(),
                gp,
            )?))
        })
    }
}

/// The `rne-residual` registration.
pub const RNE_RESIDUAL: ModelEntry = ModelEntry {
    name: "rne-residual",
    about:
        "nominal RNE of a bundled robot (optionally perturbed) plus a GP fitted to its torque error",
    default_config: || delan_core::prior::to_config(&RneResidualConfig::default()),
    validate: |v| RneResidualConfig::parse(v).map(|_| ()),
    fit: |v, input: &FitInput<'_>| {
        let settings = RneResidualConfig::parse(v)?;
        let mut rne = settings.nominal()?;
        let (x, y) = residual_rows(&mut rne, input.train)?;
        let n = input.train.n_dof;
        let mut fit = settings.residual.fit.clone();
        fit.seed ^= input.seed;
        let gp = Gpr::fit_with(&x, 3 * n, &y, n, &fit, input.control)?;
        Ok(Box::new(RneResidual::new(v.clone(), settings, gp)?))
    },
    load: |v, n, bytes| {
        let settings = RneResidualConfig::parse(v)?;
        let gp: Gpr = decode_state("rne-residual", bytes)?;
        gp.check()?;
        if gp.output_dim() != n {
            return Err(Error::Config(format!(
                "rne-residual model state has {} outputs, the model {n} joints",
                gp.output_dim()
            )));
        }
        Ok(Box::new(RneResidual::new(v.clone(), settings, gp)?))
    },
    online: |v, n, seed| {
        let settings = RneResidualConfig::parse(v)?;
        let rne = settings.nominal()?;
        if rne.model().nv() != n {
            return Err(Error::Config(format!(
                "rne-residual.robot '{}' has {} joints, the run {n}",
                settings.robot,
                rne.model().nv()
            )));
        }
        let mut fit = settings.residual.fit.clone();
        fit.seed ^= seed;
        Ok(Box::new(OnlineRneResidual {
            config: v.clone(),
            inner: delan_core::learners::OnlineGpr::new(
                3 * n,
                n,
                settings.residual.online_window,
                fit,
            )?,
            settings,
            rne,
            cache: RefitCache::default(),
        }))
    },
};

/// Adds the model kinds that need delan-control (`rne-residual`) to `registry`.
pub fn register(registry: &mut Registry) -> Result<()> {
    registry.register_model(RNE_RESIDUAL)
}
