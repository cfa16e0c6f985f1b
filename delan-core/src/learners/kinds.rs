//! Model kinds beside the candle networks: learners that fit their own way (Gaussian
//! process regression, SVR, LWPR, an RNE model with a learned residual, ...), found by name
//! in the [`crate::prior::Registry`] like priors, and answering the same interface as DeLaN
//! and the FF-NN: `delan train/eval/online`, checkpoints, the real-time predictor and the
//! control loop take them by name.
//!
//! A kind predicts the torque tau = f(q, qd, qdd) only: it has no inertial / Coriolis /
//! gravity decomposition, and reports none (absent, not zero). Its one-row prediction
//! works on x = [q, qd, qdd] and must not allocate where [`Baseline::realtime`] says so.
//!
//! The shipped kinds `gpr`, `svr` and `lwpr` are here ([`GPR`], [`SVR`], [`LWPR`]), over
//! [`crate::learners`]; `rne-residual` needs a rigid-body model and is registered by
//! delan-control.
use crate::dataset::Samples;
use crate::error::{Error, Result};
use crate::learners::gpr::{Gpr, GprConfig, GprWorkspace, OnlineGpr};
use crate::learners::lwpr::{Lwpr, LwprConfig};
use crate::learners::regressor::{inverse_dynamics_rows, Regressor, Standardizer};
use crate::learners::svr::{OnlineSvr, Svr, SvrConfig, SvrParams};
use serde::{Deserialize, Serialize};
use std::fmt::Debug;

/// A fitted model of a [`ModelEntry`] kind.
pub trait Baseline: Send + Sync + Debug {
    /// The kind's registry name.
    fn kind(&self) -> &str;
    /// The kind's settings, as fitted (what checkpoints store beside the state).
    fn config(&self) -> serde_json::Value;
    /// Degrees of freedom.
    fn n_dof(&self) -> usize;
    /// tau for one row x = [q, qd, qdd] (3n) into `out` (n); lengths are the caller's to
    /// check. Allocation-free when [`Baseline::realtime`].
    fn predict(&mut self, x: &[f64], out: &mut [f64]);
    /// Whether [`Baseline::predict`] is allocation-free and bounded in time.
    fn realtime(&self) -> bool {
        true
    }
    /// The predictive variance of each joint's torque, where the kind has one (GPR).
    fn variance(&mut self, _x: &[f64], _out: &mut [f64]) -> bool {
        false
    }
    /// Everything prediction needs, as bytes (the checkpoint's model file).
    fn state(&self) -> Result<Vec<u8>>;
    /// A copy (predictors are cloned into snapshots).
    fn boxed_clone(&self) -> Box<dyn Baseline>;
    /// Facts worth reporting about the fitted model (support vectors, fields, ...).
    fn report(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
}

impl Clone for Box<dyn Baseline> {
    fn clone(&self) -> Self {
        self.boxed_clone()
    }
}

/// What a kind fits on: training samples, optional validation samples (the only data a
/// hyperparameter search may look at) and a seed.
#[derive(Clone, Copy, Debug)]
pub struct FitInput<'a> {
    pub train: &'a Samples,
    pub validation: Option<&'a Samples>,
    pub seed: u64,
}

/// The online form of a kind: it takes the samples of each executed trajectory and gives a
/// fitted snapshot when asked (refitting only when something changed).
pub trait OnlineBaseline: Send {
    /// Adds the samples of an executed trajectory.
    fn add(&mut self, samples: &Samples) -> Result<()>;
    /// The model as it is now, fitted on what it holds.
    fn snapshot(&mut self) -> Result<Box<dyn Baseline>>;
}

/// Rebuilds a fitted model from (settings, degrees of freedom, state bytes).
pub type LoadFn = fn(&serde_json::Value, usize, &[u8]) -> Result<Box<dyn Baseline>>;

/// A model kind's registration.
#[derive(Clone, Copy)]
pub struct ModelEntry {
    pub name: &'static str,
    pub about: &'static str,
    pub default_config: fn() -> serde_json::Value,
    /// Checks complete settings, naming an unknown, missing or out-of-range field.
    pub validate: fn(&serde_json::Value) -> Result<()>,
    pub fit: fn(&serde_json::Value, &FitInput<'_>) -> Result<Box<dyn Baseline>>,
    /// Rebuilds a fitted model from its settings, its degrees of freedom and its state.
    pub load: LoadFn,
    /// The online form for `n_dof` joints and a seed.
    pub online: fn(&serde_json::Value, usize, u64) -> Result<Box<dyn OnlineBaseline>>,
}

impl Debug for ModelEntry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelEntry")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

/// The last fitted snapshot of an online form, refit only when samples came in since: a
/// lockstep run asks for a snapshot after every epoch, and a batch learner's refit (GP,
/// SVR) is the expensive part.
#[derive(Default)]
pub struct RefitCache {
    stale: bool,
    last: Option<Box<dyn Baseline>>,
}

impl RefitCache {
    /// Marks the snapshot out of date (new samples arrived).
    pub fn invalidate(&mut self) {
        self.stale = true;
    }

    /// A copy of the snapshot, calling `refit` first if there is none or it is out of date.
    pub fn get(
        &mut self,
        refit: impl FnOnce() -> Result<Box<dyn Baseline>>,
    ) -> Result<Box<dyn Baseline>> {
        let fitted = match self.last.take() {
            Some(last) if !self.stale => last,
            _ => refit()?,
        };
        self.stale = false;
        Ok(self.last.insert(fitted).boxed_clone())
    }
}

/// Calls `push` with each row x (3n) and target y (n) of row-major inputs and targets.
pub fn push_rows(
    x: &[f64],
    y: &[f64],
    n: usize,
    mut push: impl FnMut(&[f64], &[f64]) -> Result<()>,
) -> Result<()> {
    for (xi, yi) in x.chunks_exact(3 * n).zip(y.chunks_exact(n)) {
        push(xi, yi)?;
    }
    Ok(())
}

/// Rows x = [q, qd, qdd] of a sample set.
pub fn rows(s: &Samples) -> Vec<f64> {
    inverse_dynamics_rows(s).0
}

/// Encodes a state as CBOR (ciborium).
pub fn encode_state<T: Serialize>(kind: &str, state: &T) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    ciborium::into_writer(state, &mut out).map_err(|e| Error::Fit {
        learner: "state",
        reason: format!("{kind}: encoding the model state: {e}"),
    })?;
    Ok(out)
}

/// Decodes a CBOR state, naming the kind on failure (serde's cautious size hints keep a
/// hostile length from allocating ahead of the data).
pub fn decode_state<T: serde::de::DeserializeOwned>(kind: &str, bytes: &[u8]) -> Result<T> {
    ciborium::from_reader(bytes).map_err(|e| Error::Config(format!("{kind} model state: {e}")))
}

/// Reads a kind's settings strictly (see [`crate::prior::parse_config`]).
fn settings<T: serde::de::DeserializeOwned>(kind: &str, v: &serde_json::Value) -> Result<T> {
    crate::prior::parse_config(kind, v)
}

fn check_dims(kind: &str, r: &dyn Regressor, n_dof: usize) -> Result<()> {
    if r.input_dim() != 3 * n_dof || r.output_dim() != n_dof {
        return Err(Error::Config(format!(
            "{kind} model state has inputs {} and outputs {}, the model {} joints",
            r.input_dim(),
            r.output_dim(),
            n_dof
        )));
    }
    Ok(())
}

/// A fitted regressor of one of the shipped kinds with its settings.
#[derive(Clone, Debug)]
struct Fitted<R> {
    kind: &'static str,
    config: serde_json::Value,
    model: R,
    describe: fn(&R) -> serde_json::Value,
}

impl<R> Baseline for Fitted<R>
where
    R: Regressor + Clone + Serialize + Debug + Send + Sync + 'static,
{
    fn kind(&self) -> &str {
        self.kind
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
    fn state(&self) -> Result<Vec<u8>> {
        encode_state(self.kind, &self.model)
    }
    fn boxed_clone(&self) -> Box<dyn Baseline> {
        Box::new(self.clone())
    }
    fn report(&self) -> serde_json::Value {
        (self.describe)(&self.model)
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

/// A fitted LWPR with its settings, as a [`Baseline`].
fn fitted_lwpr(config: serde_json::Value, model: Lwpr) -> Box<dyn Baseline> {
    Box::new(Fitted {
        kind: "lwpr",
        config,
        model,
        describe: describe_lwpr,
    })
}

fn describe_svr(m: &Svr) -> serde_json::Value {
    serde_json::json!({ "support_vectors": m.support_counts() })
}

fn describe_lwpr(m: &Lwpr) -> serde_json::Value {
    serde_json::json!({ "receptive_fields": m.field_counts() })
}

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
        let model = Gpr::fit(&x, 3 * n, &y, n, &fit)?;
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
        if self.online_window < 2 {
            return Err(Error::Config(format!(
                "gpr.online_window must be at least 2, got {}",
                self.online_window
            )));
        }
        Ok(())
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
        if self.online_window < 2 {
            return Err(Error::Config(format!(
                "svr.online_window must be at least 2, got {}",
                self.online_window
            )));
        }
        Ok(())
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
        let model = Svr::fit_search(&x, &y, &xv, &yv, 3 * n, n, &fit)?;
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
        let model = Lwpr::fit(&x, 3 * n, &y, n, &fit)?;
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
