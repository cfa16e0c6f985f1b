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
//! This file is the contract (and the helpers a kind's file shares); each shipped kind is one
//! folder holding its numerics, settings and entry: [`crate::learners::gpr::GPR`],
//! [`crate::learners::svr::SVR`], [`crate::learners::lwpr::LWPR`]. `rne-residual` needs a
//! rigid-body model and is registered by delan-control.
use crate::dataset::Samples;
use crate::error::{Error, Result};
use crate::learners::control::FitControl;
use crate::learners::regressor::{inverse_dynamics_rows, Regressor};
use serde::Serialize;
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
/// hyperparameter search may look at) and a seed; and the control through which it reports
/// its steps and learns that it should stop (a kind that takes long checks it between
/// steps, returning [`Error::Cancelled`]).
#[derive(Clone, Copy, Debug)]
pub struct FitInput<'a> {
    pub train: &'a Samples,
    pub validation: Option<&'a Samples>,
    pub seed: u64,
    pub control: &'a FitControl,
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

/// Reads a kind's settings strictly (as [`crate::prior::parse_config`] does a prior's): an
/// unknown or missing field is an error naming it and the model kind (not "prior").
pub(crate) fn settings<T: serde::de::DeserializeOwned>(
    kind: &str,
    v: &serde_json::Value,
) -> Result<T> {
    serde_json::from_value(v.clone())
        .map_err(|e| Error::Config(format!("model kind '{kind}' settings: {e}")))
}

pub(crate) fn check_dims(kind: &str, r: &dyn Regressor, n_dof: usize) -> Result<()> {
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
pub(crate) struct Fitted<R> {
    pub(crate) kind: &'static str,
    pub(crate) config: serde_json::Value,
    pub(crate) model: R,
    pub(crate) describe: fn(&R) -> serde_json::Value,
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
