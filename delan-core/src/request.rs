//! One training request: the model, its prior and the prior's settings, the network, the
//! training and the split, as one serde type ([`TrainRequest`]). `delan train`'s flags,
//! Python's `delan.train(**options)` and a JSON file all produce it, and [`train`] carries
//! it out on a loaded dataset, so the command line and Python can never disagree on a name,
//! a default or a check. The defaults are `TrainRequest::default()`; the options' help texts
//! are [`TrainRequest::OPTIONS`], in the order a reader meets them.
//!
//! ```
//! use delan_core::request::{train, DefaultTest, TrainRequest};
//! let req: TrainRequest = serde_json::from_value(serde_json::json!({
//!     "epochs": 2, "width": 8, "dtype": "f64", "diag_shift": -1.0, "test": ["b"]
//! }))?;
//! # let t = |label: &str, k: f64| {
//! #     let q: Vec<f64> = (0..80).map(|i| (i as f64 * k).sin()).collect();
//! #     let tau = q.iter().map(|x| 2.0 * x).collect();
//! #     delan_core::Trajectory { label: label.into(), n_dof: 2, t: None, qd: q.clone(),
//! #         qdd: q.clone(), q, tau, truth: None }
//! # };
//! # let data = delan_core::TrajectoryDataset::new(vec![t("a", 0.1), t("b", 0.2)])?;
//! let registry = delan_core::Registry::core();
//! let trained = train(&req, &data, &registry, DefaultTest::Nothing, &mut |_| true)?;
//! assert_eq!(trained.result["split"]["test"], serde_json::json!(["b"]));
//! assert_eq!(trained.result["model"]["prior"]["config"]["mass"]["diag_shift"], -1.0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
use crate::dataset::{self, Samples, TrajectoryDataset, DEFAULT_TEST_LABELS};
use crate::device::DeviceSpec;
use crate::error::{config_err, invalid, Error, Result};
use crate::io::checkpoint::Normalisation;
use crate::nn::params::{InitScheme, Initializer};
use crate::prior::Prior;
use crate::train::metrics::{evaluate, evaluate_forward, Metrics};
use crate::train::optim::OptimizerKind;
use crate::train::{EarlyStopping, EpochInfo, Fit, LossKind, TrainConfig};
use crate::{
    Activation, Features, InverseDynamics, Model, ModelConfig, ModelName, NetworkConfig,
    PriorConfig, Registry, Trajectory,
};
use candle_core::DType;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

/// The floating-point type a network trains and predicts in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// 32-bit floats: the public code's precision, twice the throughput.
    #[default]
    F32,
    /// 64-bit floats: for comparisons to the last digit.
    F64,
}

impl Precision {
    /// candle's dtype of this precision.
    pub fn dtype(self) -> DType {
        match self {
            Precision::F32 => DType::F32,
            Precision::F64 => DType::F64,
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Precision::F32 => "f32",
            Precision::F64 => "f64",
        })
    }
}

impl std::str::FromStr for Precision {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "f32" => Ok(Precision::F32),
            "f64" => Ok(Precision::F64),
            other => Err(Error::UnknownName {
                what: "dtype",
                name: other.into(),
                known: "f32, f64".into(),
            }),
        }
    }
}

/// A training request: every setting of one `delan train` run except where its data comes
/// from and where its checkpoint goes. Every field has a default (`TrainRequest::default()`),
/// unknown fields are refused, and the values are checked by [`TrainRequest::validate`]
/// before any work.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainRequest {
    pub model: ModelName,
    pub model_config: Option<Value>,
    pub prior: String,
    pub prior_config: Option<Value>,
    #[serde(with = "text::option")]
    pub diag_activation: Option<Activation>,
    pub diag_shift: Option<f64>,
    pub diag_offset: Option<f64>,
    pub eps: Option<f64>,
    pub separate_gravity: bool,
    pub width: usize,
    pub depth: usize,
    #[serde(with = "text")]
    pub activation: Activation,
    pub features: Features,
    pub init: InitScheme,
    pub epochs: usize,
    pub batch: usize,
    pub lr: f64,
    pub weight_decay: f64,
    pub seed: u64,
    pub optimizer: OptimizerKind,
    pub loss: LossKind,
    pub fit: Fit,
    pub power_weight: f64,
    pub keep_last_batch: bool,
    pub dtype: Precision,
    #[serde(with = "text")]
    pub device: DeviceSpec,
    pub test: Option<Vec<String>>,
    pub test_tail: Option<f64>,
    pub train_count: Option<usize>,
    pub val_count: usize,
    pub val_tail: Option<f64>,
    pub patience: usize,
    pub eval_every: usize,
    pub learned_joints: Option<Vec<usize>>,
}

impl Default for TrainRequest {
    /// The defaults stated once: [`NetworkConfig::defaults`], [`TrainConfig`]'s `Default`,
    /// [`EarlyStopping::DEFAULT`], the energy prior, f32 on the CPU.
    fn default() -> Self {
        let net = NetworkConfig::defaults(2);
        let t = TrainConfig::default();
        Self {
            model: ModelName::Delan,
            model_config: None,
            prior: "energy".into(),
            prior_config: None,
            diag_activation: None,
            diag_shift: None,
            diag_offset: None,
            eps: None,
            separate_gravity: false,
            width: net.width,
            depth: net.depth,
            activation: net.activation,
            features: Features::default(),
            init: InitScheme::default(),
            epochs: t.epochs,
            batch: t.batch_size,
            lr: t.lr,
            weight_decay: t.weight_decay,
            seed: t.seed,
            optimizer: t.optimizer,
            loss: t.loss,
            fit: t.fit,
            power_weight: t.power_weight,
            keep_last_batch: !t.drop_last,
            dtype: Precision::default(),
            device: DeviceSpec::Cpu,
            test: None,
            test_tail: None,
            train_count: None,
            val_count: 0,
            val_tail: None,
            patience: EarlyStopping::DEFAULT.patience,
            eval_every: EarlyStopping::DEFAULT.every,
            learned_joints: None,
        }
    }
}

/// One option of a request: its name (the field, also `--name` with `-` for `_` on the
/// command line) and what it does.
#[derive(Clone, Copy, Debug)]
pub struct OptionDoc {
    pub name: &'static str,
    pub help: &'static str,
}

const fn doc(name: &'static str, help: &'static str) -> OptionDoc {
    OptionDoc { name, help }
}

impl TrainRequest {
    /// Every option with its help, in the order of the fields (a test checks that each
    /// field has one): the command line's `--help` and Python's `help(delan.train)` read
    /// them from here.
    pub const OPTIONS: &'static [OptionDoc] = &[
        doc("model", "Model kind: delan, ffnn, or a registered baseline kind (gpr, svr, lwpr, ...)."),
        doc("model_config", "A baseline kind's settings (a JSON object), merged over its defaults (`delan priors` lists them)."),
        doc("prior", "DeLaN prior: a registered name (`delan priors` shows each one's settings)."),
        doc("prior_config", "The prior's own settings (a JSON object), merged over its defaults; unknown fields are errors."),
        doc("diag_activation", "Activation of the diagonal of L: softplus or relu [prior default: softplus]."),
        doc("diag_shift", "Constant added to l_d before the diagonal activation [prior default: 0]."),
        doc("diag_offset", "Constant added to the diagonal of L after the activation [prior default: 0]."),
        doc("eps", "H = L L^T + eps I [prior default: 0.01]."),
        doc("separate_gravity", "Give the gravity/potential head its own trunk (the public JAX code's separate potential network) instead of sharing the mass matrix's."),
        doc("width", "Units per hidden layer."),
        doc("depth", "Hidden layers."),
        doc("activation", "Hidden activation: relu, softplus[:beta], tanh, cos, linear."),
        doc("features", "Trunk input: raw q or trig [cos q, sin q]."),
        doc("init", "Weight initialisation: xavier (the public PyTorch code) or lecun (haiku, the JAX code)."),
        doc("epochs", "Passes over the training samples."),
        doc("batch", "Minibatch size."),
        doc("lr", "Learning rate."),
        doc("weight_decay", "L2 weight decay."),
        doc("seed", "Seed of the initial weights, the batch order and a random split."),
        doc("optimizer", "adam, amsgrad (the public PyTorch code) or adamw (the public JAX code)."),
        doc("loss", "mse or normalized (per-joint torque variance)."),
        doc("fit", "The dynamics the loss scores: inverse (torque), forward (acceleration qdd = H^-1 (tau - c - g), normalised by the acceleration variance under the normalized loss) or combined (both terms); forward and combined need a forward model (a DeLaN prior affine in qdd)."),
        doc("power_weight", "Weight of the power-conservation loss (0: off)."),
        doc("keep_last_batch", "Use the last partial batch of each epoch too (the public code drops it)."),
        doc("dtype", "f32 or f64."),
        doc("device", "Where DeLaN or the FF-NN trains: cpu, or cuda[:N] / metal[:N] in a build with the `cuda` / `metal` feature; baselines fit on the CPU."),
        doc("test", "Test trajectories by label (the command line's default: e,q,v)."),
        doc("test_tail", "Instead of test: the last fraction F of every trajectory is the test set."),
        doc("train_count", "Instead of test: this many random training trajectories (seeded by seed)."),
        doc("val_count", "Hold out this many training trajectories for validation and early stopping."),
        doc("val_tail", "Instead of val_count: the fraction F of every trajectory before its test tail (or its end) validates and stops early."),
        doc("patience", "Early stopping: validation evaluations without improvement before stopping."),
        doc("eval_every", "Early stopping: evaluate every this many epochs."),
        doc("learned_joints", "The joints to model, 0-based (default: all): the model trains on those columns of q, qd, qdd and tau only; the checkpoint records them."),
    ];

    /// The request's settings as JSON, every field present: what `OPTIONS` documents.
    pub fn to_json(&self) -> Value {
        serde_json::to_value(self).expect("a request serialises")
    }

    /// The request `options` describe: each given field over the defaults (see
    /// [`from_options`]).
    pub fn from_options(options: &serde_json::Map<String, Value>) -> Result<Self> {
        from_options(options, Self::OPTIONS)
    }

    /// The settings that do not fit together or are out of range, before any work: the
    /// choices of test and validation set exclude each other as the command line's flags do.
    pub fn validate(&self) -> Result<()> {
        let given = |name: &'static str, on: bool| on.then_some(name);
        let tests: Vec<&str> = [
            given("test", self.test.is_some()),
            given("test_tail", self.test_tail.is_some()),
            given("train_count", self.train_count.is_some()),
        ]
        .into_iter()
        .flatten()
        .collect();
        if tests.len() > 1 {
            return config_err(format!(
                "{} each choose the test set: give one of them",
                tests.join(" and ")
            ));
        }
        if self.val_count > 0 && self.val_tail.is_some() {
            return config_err("val_count and val_tail each choose the validation set: give one");
        }
        if let Some(j) = &self.learned_joints {
            check_joints(j, usize::MAX)?;
        }
        self.train_config().map(|_| ())
    }

    /// The training settings of the request ([`TrainConfig`], validated); early stopping is
    /// on when a validation set is asked for.
    pub fn train_config(&self) -> Result<TrainConfig> {
        let cfg = TrainConfig {
            epochs: self.epochs,
            batch_size: self.batch,
            lr: self.lr,
            weight_decay: self.weight_decay,
            optimizer: self.optimizer,
            loss: self.loss,
            fit: self.fit,
            power_weight: self.power_weight,
            drop_last: !self.keep_last_batch,
            seed: self.seed,
            early_stopping: (self.val_count > 0 || self.val_tail.is_some()).then_some(
                EarlyStopping {
                    every: self.eval_every,
                    patience: self.patience,
                },
            ),
        };
        cfg.validate()?;
        Ok(cfg)
    }

    /// The mass-matrix options given, as a JSON object of mass-matrix fields (empty when
    /// none is).
    fn mass_overrides(&self) -> serde_json::Map<String, Value> {
        let mut m = serde_json::Map::new();
        if let Some(a) = self.diag_activation {
            m.insert("diag_activation".into(), json!(a));
        }
        for (k, v) in [
            ("diag_shift", self.diag_shift),
            ("diag_offset", self.diag_offset),
            ("eps", self.eps),
        ] {
            if let Some(v) = v {
                m.insert(k.into(), json!(v));
            }
        }
        if self.separate_gravity {
            m.insert("separate_gravity".into(), json!(true));
        }
        m
    }

    /// The prior from the registry with `prior_config` and the mass-matrix options over its
    /// defaults: the options land where the prior keeps its mass-matrix settings (`mass`, or
    /// its base prior's `base.config.mass`); a prior without one refuses them.
    pub fn prior_config(&self, registry: &Registry) -> Result<PriorConfig> {
        self.prior_built(registry).map(|(cfg, _)| cfg)
    }

    /// [`TrainRequest::prior_config`] with the prior built to check the settings, for the
    /// model that training builds with it (so one request builds its prior once).
    fn prior_built(&self, registry: &Registry) -> Result<(PriorConfig, Box<dyn Prior>)> {
        let mut overrides = self.prior_config.clone().unwrap_or_else(|| json!({}));
        if !overrides.is_object() {
            return invalid("prior_config", &overrides, "must be a JSON object");
        }
        // Checked as numbers here: a non-finite one would reach the prior's settings as
        // JSON null and be refused as "invalid type: null", naming no option.
        for (field, v) in [
            ("diag_shift", self.diag_shift),
            ("diag_offset", self.diag_offset),
            ("eps", self.eps),
        ] {
            if let Some(v) = v.filter(|v| !v.is_finite()) {
                return Err(Error::Invalid {
                    field: field.into(),
                    value: v.to_string(),
                    reason: "must be a finite number".into(),
                });
            }
        }
        let flags = self.mass_overrides();
        if !flags.is_empty() {
            // The defaults as registered; building them is left to the resolve below, which
            // builds the prior with the overrides (the one build of the request).
            let defaults = (registry.entry(&self.prior)?.default_config)();
            let path: &[&str] = if defaults.get("mass").is_some() {
                &["mass"]
            } else if defaults.pointer("/base/config/mass").is_some() {
                &["base", "config", "mass"]
            } else {
                return config_err(format!(
                    "prior '{}' has no mass-matrix settings: {} does not apply to it",
                    self.prior,
                    flags.keys().next().expect("non-empty")
                ));
            };
            let mut slot = &mut overrides;
            for key in path {
                slot = slot
                    .as_object_mut()
                    .ok_or_else(|| {
                        Error::Config("prior_config: a mass-matrix path is not an object".into())
                    })?
                    .entry(key.to_string())
                    .or_insert_with(|| json!({}));
            }
            slot.as_object_mut()
                .ok_or_else(|| {
                    Error::Config("prior_config: the mass-matrix settings are not an object".into())
                })?
                .extend(flags);
        }
        registry.resolve_built(&self.prior, Some(&overrides))
    }

    /// The model the request describes for data of `n_dof` joints: a registered kind with
    /// its settings, or DeLaN / the FF-NN with the network (and the prior).
    pub fn model_config(&self, n_dof: usize, registry: &Registry) -> Result<ModelConfig> {
        self.model_built(n_dof, registry).map(|(cfg, _)| cfg)
    }

    /// [`TrainRequest::model_config`] and, for a DeLaN, its prior as built to check the
    /// settings, which [`train_with`] builds the model with.
    fn model_built(
        &self,
        n_dof: usize,
        registry: &Registry,
    ) -> Result<(ModelConfig, Option<Box<dyn Prior>>)> {
        let kind = match &self.model {
            ModelName::Kind(k) => Some(registry.model_entry(k)?.name),
            ModelName::Delan | ModelName::Ffnn => None,
        };
        if let Some(kind) = kind {
            let config = ModelConfig::Baseline {
                kind: kind.to_string(),
                n_dof,
                config: registry.resolve_model(kind, self.model_config.as_ref())?,
            };
            return Ok((config, None));
        }
        if self.model_config.is_some() {
            return config_err(format!(
                "model_config sets a baseline kind's settings; model {} takes prior_config and \
                 the network options",
                self.model
            ));
        }
        let network = NetworkConfig::new(n_dof, self.width, self.depth, self.activation)?;
        Ok(match self.model {
            ModelName::Delan => {
                let (prior_config, prior) = self.prior_built(registry)?;
                let config = ModelConfig::Delan {
                    network,
                    features: self.features,
                    prior: prior_config,
                };
                (config, Some(prior))
            }
            // An FF-NN is one map: (q, qd, qdd) -> tau, or under a forward fit
            // (q, qd, tau) -> qdd.
            _ => match self.fit {
                Fit::Inverse => (ModelConfig::Ffnn { network }, None),
                Fit::Forward => (ModelConfig::FfnnForward { network }, None),
                Fit::Combined => {
                    return config_err(
                        "fit combined needs a model with both an inverse and a forward model \
                         (a DeLaN); an FF-NN is one or the other (fit inverse or forward)",
                    )
                }
            },
        })
    }
}

/// The `T` that `options` describe: each given field over `T::default()`. An unknown name
/// or a value of the wrong type is an error naming the option (and, for an unknown one,
/// listing the `docs`' names): the one reading of a request's options, for Python's keyword
/// arguments and JSON files alike.
pub fn from_options<T>(options: &serde_json::Map<String, Value>, docs: &[OptionDoc]) -> Result<T>
where
    T: Serialize + serde::de::DeserializeOwned + Default,
{
    let unknown: Vec<&str> = options
        .keys()
        .filter(|k| !docs.iter().any(|o| o.name == k.as_str()))
        .map(String::as_str)
        .collect();
    if !unknown.is_empty() {
        return config_err(format!(
            "unknown option(s) {} (the options: {})",
            unknown.join(", "),
            docs.iter().map(|o| o.name).collect::<Vec<_>>().join(", ")
        ));
    }
    let defaults = serde_json::to_value(T::default()).map_err(|e| Error::Config(e.to_string()))?;
    let mut merged = defaults.clone();
    for (k, v) in options {
        // One option at a time, so that a bad value is reported by its name.
        let mut one = defaults.clone();
        one[k.as_str()] = v.clone();
        if let Err(e) = serde_json::from_value::<T>(one) {
            return invalid(k, v, e.to_string());
        }
        merged[k.as_str()] = v.clone();
    }
    serde_json::from_value(merged).map_err(|e| Error::Config(e.to_string()))
}

/// The fields of `T`'s serialised default that `docs` does not document, and the names
/// `docs` documents that are no field: both empty for a request whose help is complete (its
/// tests call this).
pub fn undocumented<T: Serialize + Default>(docs: &[OptionDoc]) -> (Vec<String>, Vec<String>) {
    let fields: Vec<String> = match serde_json::to_value(T::default()) {
        Ok(Value::Object(m)) => m.keys().cloned().collect(),
        _ => Vec::new(),
    };
    let missing = fields
        .iter()
        .filter(|f| !docs.iter().any(|d| d.name == f.as_str()))
        .cloned()
        .collect();
    let extra = docs
        .iter()
        .filter(|d| !fields.iter().any(|f| f == d.name))
        .map(|d| d.name.to_string())
        .collect();
    (missing, extra)
}

/// `joints` distinct and each below `n` (`usize::MAX`: the count is checked later).
pub fn check_joints(joints: &[usize], n: usize) -> Result<()> {
    if joints.is_empty() {
        return invalid("learned_joints", "[]", "name at least one joint");
    }
    let mut seen = std::collections::BTreeSet::new();
    for &j in joints {
        if j >= n {
            return invalid(
                "learned_joints",
                format!("{joints:?}"),
                format!("joint {j} is outside the data's joints 0..{n}"),
            );
        }
        if !seen.insert(j) {
            return invalid(
                "learned_joints",
                format!("{joints:?}"),
                format!("joint {j} is named twice"),
            );
        }
    }
    Ok(())
}

/// The test set when the request chooses none (no `test`, `test_tail`, `train_count`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DefaultTest {
    /// The thesis' test characters (`DEFAULT_TEST_LABELS`): the command line.
    Labels,
    /// No test set: every trajectory trains (or validates); a caller that split already.
    Nothing,
}

/// A model trained as `delan train` trains it, before anything is written.
pub struct Trained {
    pub model: Model,
    /// `delan train --json`'s object (its `checkpoint` is null: the caller saves).
    pub result: Value,
    /// What the checkpoint stores beside the weights: the training set's torque scale...
    pub normalisation: Normalisation,
    /// ...and the run's training settings, split and learned joints (config.json's `meta`;
    /// the caller adds where the data came from).
    pub meta: Value,
}

fn labels(ts: &[&Trajectory]) -> Vec<String> {
    ts.iter().map(|t| t.label.clone()).collect()
}

/// Carries out `req` on `data` without writing anything: the joints, the split, the model,
/// the training (`on_epoch` returning false stops it after that epoch, see
/// [`crate::train::train_until`]) and the result object `delan train --json` prints.
pub fn train(
    req: &TrainRequest,
    data: &TrajectoryDataset,
    registry: &Registry,
    default_test: DefaultTest,
    on_epoch: &mut dyn FnMut(&EpochInfo) -> bool,
) -> Result<Trained> {
    train_with(
        req,
        data,
        registry,
        default_test,
        on_epoch,
        &crate::learners::FitControl::new(),
    )
}

/// [`train`] watched through `control`, from another thread: its progress is the epoch
/// (of `epochs`) for the networks and the kind's own steps for the baselines (see their
/// `fit_with`); [`crate::learners::FitControl::cancel`] ends either within an epoch or a
/// step's block with `Err(Error::Cancelled)`, and nothing is returned.
pub fn train_with(
    req: &TrainRequest,
    data: &TrajectoryDataset,
    registry: &Registry,
    default_test: DefaultTest,
    on_epoch: &mut dyn FnMut(&EpochInfo) -> bool,
    control: &crate::learners::FitControl,
) -> Result<Trained> {
    req.validate()?;
    let selected;
    let data = match &req.learned_joints {
        Some(j) => {
            check_joints(j, data.n_dof)?;
            selected = data.select_joints(j)?;
            &selected
        }
        None => data,
    };
    // The prior, for a DeLaN, is built here once (checking the settings) and handed to the
    // model below.
    let (model_cfg, prior) = req.model_built(data.n_dof, registry)?;
    let train_cfg = req.train_config()?;
    // Time-contiguous splits slice trajectories, so their pieces are owned here.
    let all: Vec<&Trajectory> = data.trajectories.iter().collect();
    let tails = req
        .test_tail
        .map(|f| dataset::time_split(&all, req.val_tail.unwrap_or(0.0), f))
        .transpose()?;
    let (train_set, test_set): (Vec<&Trajectory>, Vec<&Trajectory>) = match &tails {
        Some(s) => (s.train.iter().collect(), s.test.iter().collect()),
        None => match (&req.test, req.train_count) {
            (_, Some(n)) => data.split_random(n, req.seed)?,
            (Some(test), None) => {
                let t: Vec<&str> = test.iter().map(String::as_str).collect();
                data.split_by_labels(&t)?
            }
            (None, None) => match default_test {
                DefaultTest::Labels => data.split_by_labels(&DEFAULT_TEST_LABELS)?,
                DefaultTest::Nothing => (all.clone(), Vec::new()),
            },
        },
    };
    let val_tails = match (&tails, req.val_tail) {
        (None, Some(f)) => Some(dataset::time_split(&train_set, f, 0.0)?),
        _ => None,
    };
    let (val_set, fit_set): (Vec<&Trajectory>, Vec<&Trajectory>) = match (&tails, &val_tails) {
        // With test_tail the validation tails were cut with the test tails.
        (Some(s), _) => (s.validation.iter().collect(), train_set.clone()),
        (None, Some(s)) => (s.validation.iter().collect(), s.train.iter().collect()),
        (None, None) => {
            if req.val_count >= train_set.len() {
                return invalid(
                    "val_count",
                    req.val_count,
                    format!(
                        "leaves no training trajectory ({} available)",
                        train_set.len()
                    ),
                );
            }
            let (v, f) = train_set.split_at(req.val_count);
            (v.to_vec(), f.to_vec())
        }
    };
    let (val_set, fit_set) = (&val_set[..], &fit_set[..]);
    let fit = Samples::from_trajectories(fit_set)?;
    let val = (!val_set.is_empty())
        .then(|| Samples::from_trajectories(val_set))
        .transpose()?;
    let test = (!test_set.is_empty())
        .then(|| Samples::from_trajectories(&test_set))
        .transpose()?;

    // Opened before training, so a device this build lacks fails at once, naming the feature.
    let device = req.device.device()?;
    if matches!(model_cfg, ModelConfig::Baseline { .. }) && !device.is_cpu() {
        return invalid(
            "device",
            req.device,
            "baselines fit on the CPU; device applies to delan and ffnn",
        );
    }
    let (model, report) = match &model_cfg {
        ModelConfig::Baseline { kind, config, .. } => {
            let start = std::time::Instant::now();
            let model = crate::model::fit_kind(
                registry,
                kind,
                config,
                &crate::learners::kinds::FitInput {
                    train: &fit,
                    validation: val.as_ref(),
                    seed: req.seed,
                    control,
                },
            )
            .map_err(|e| match e {
                Error::Cancelled => e,
                e => Error::Failed {
                    what: format!("fitting {kind}"),
                    cause: Box::new(e),
                },
            })?;
            let seconds = start.elapsed().as_secs_f64();
            let validation = val.as_ref().map(|v| evaluate(&model, v)).transpose()?;
            let report = crate::TrainReport {
                epochs: 0,
                best_epoch: 0,
                steps: 0,
                train_seconds: seconds,
                samples_per_second: fit.len() as f64 / seconds.max(1e-12),
                loss_history: Vec::new(),
                validation_history: Vec::new(),
                validation,
                tau_variance: fit.tau_variance(),
            };
            (model, report)
        }
        _ => {
            let model = Model::build_with(
                &model_cfg,
                prior,
                registry,
                req.dtype.dtype(),
                Initializer::with_scheme(req.seed, req.init).on(device),
            )?;
            control.add_total(train_cfg.epochs);
            let mut watched = |e: &EpochInfo| {
                control.set_done(e.epoch);
                // A cancel during on_epoch (or during the epoch) ends it here.
                on_epoch(e) && !control.is_cancelled()
            };
            let report =
                crate::train::train_until(&model, &fit, val.as_ref(), &train_cfg, &mut watched)
                    .map_err(|e| Error::Failed {
                        what: "training".into(),
                        cause: Box::new(e),
                    })?;
            // Stopped by the watcher, not by on_epoch: the caller wants nothing back.
            control.check()?;
            (model, report)
        }
    };
    let is_baseline = model.as_baseline().is_some();

    // Torque metrics where the model has an inverse model (a forward FF-NN has none: its
    // errors are the forward ones below).
    let inverse = model.has_inverse();
    let train_metrics = inverse.then(|| evaluate(&model, &fit)).transpose()?;
    let test_metrics = test
        .as_ref()
        .filter(|_| inverse)
        .map(|t| evaluate(&model, t))
        .transpose()?;
    if let Some(m) = &train_metrics {
        ensure_finite("training", m)?;
    }
    if let Some(m) = &report.validation {
        ensure_finite("validation", m)?;
    }
    if let Some(m) = &test_metrics {
        ensure_finite("test", m)?;
    }
    // The forward model's errors wherever the model has one (any fit).
    let forward_json = model.has_forward().then(|| {
        json!({
            "train": forward_report(&model, &fit),
            "test": test.as_ref().map(|t| forward_report(&model, t)),
        })
    });
    let predict_us = predict_micros(&model, test.as_ref().unwrap_or(&fit));
    let metrics_json = |m: &Metrics| serde_json::to_value(m).expect("metrics serialise");
    let mut result = json!({
        "model": model_cfg,
        "parameters": model.params().count(),
        "dtype": req.dtype,
        "init": req.init,
        "training": (!is_baseline).then_some(&train_cfg),
        "split": {
            "train": labels(fit_set),
            "validation": labels(val_set),
            "test": labels(&test_set),
        },
        "train": train_metrics.as_ref().map(metrics_json),
        "validation": report.validation.as_ref().map(metrics_json),
        "test": test_metrics.as_ref().map(metrics_json),
        "forward": forward_json,
        "epochs": (!is_baseline).then_some(report.epochs),
        "best_epoch": (!is_baseline).then_some(report.best_epoch),
        "steps": (!is_baseline).then_some(report.steps),
        "train_seconds": report.train_seconds,
        "predict_us_per_sample": predict_us,
        "samples_per_second": report.samples_per_second,
        "threads": candle_core::utils::get_num_threads(),
        "device": req.device.to_string(),
        "loss_history": report.loss_history,
        "validation_history": report.validation_history,
        "prior_parameters": prior_report(&model)?,
        "fitted": model.as_baseline().map(|b| b.report()),
        "checkpoint": Value::Null,
    });
    let mut meta = json!({ "training": result["training"], "split": result["split"] });
    if let Some(j) = &req.learned_joints {
        meta["learned_joints"] = json!(j);
        result["learned_joints"] = json!(j);
    }
    Ok(Trained {
        model,
        result,
        normalisation: Normalisation {
            tau_variance: report.tau_variance,
        },
        meta,
    })
}

/// Every metric finite, or an error naming the set and metric (a finite input can still
/// overflow a model's prediction).
pub fn ensure_finite(set: &str, m: &Metrics) -> Result<()> {
    let named = [
        ("torque_mse", Some(m.torque_mse)),
        ("power_mse", Some(m.power_mse)),
        ("inertial_mse", m.inertial_mse),
        ("coriolis_mse", m.coriolis_mse),
        ("gravity_mse", m.gravity_mse),
    ];
    for (name, v) in named {
        if let Some(v) = v.filter(|v| !v.is_finite()) {
            return Err(Error::Numerical {
                what: format!("the {set} {name}"),
                reason: format!("is {v}: a prediction or target overflows; no result written"),
            });
        }
    }
    Ok(())
}

/// Microseconds per single-sample prediction through the real-time predictor (f64), the
/// median over up to 2,000 samples; `None` if the model has no predictor.
fn predict_micros(model: &Model, samples: &Samples) -> Option<f64> {
    let mut p = crate::predictor::Predictor::<f64>::new(model).ok()?;
    let n = samples.n_dof;
    let mut tau = vec![0.0; n];
    let mut times = Vec::new();
    for s in 0..samples.len().min(2000) {
        let r = s * n..(s + 1) * n;
        let start = std::time::Instant::now();
        p.inverse(
            &samples.q[r.clone()],
            &samples.qd[r.clone()],
            &samples.qdd[r],
            &mut tau,
        )
        .ok()?;
        times.push(start.elapsed().as_secs_f64() * 1e6);
    }
    times.sort_by(f64::total_cmp);
    times.get(times.len() / 2).copied()
}

/// The forward model's errors on `samples` ([`evaluate_forward`]) as JSON; a failure there
/// (an H that is not positive definite somewhere) is reported in its place as
/// `{"error": ...}`, not raised, so that an inverse-trained model still saves and evaluates.
pub fn forward_report(model: &Model, samples: &Samples) -> Value {
    match evaluate_forward(model, samples) {
        Ok(m) => serde_json::to_value(m).expect("metrics serialise"),
        Err(e) => json!({ "error": e.to_string() }),
    }
}

/// The prior's learned physical parameters (friction coefficients, ...), `null` if none.
pub fn prior_report(model: &Model) -> Result<Value> {
    Ok(match model.as_delan() {
        Some(d) => d.prior().report()?,
        None => Value::Null,
    })
}

/// Serde through a type's text form (`Display` / `FromStr`): `"softplus:2"`, `"cuda:0"`, the
/// way the command line and Python users write them (`#[serde(with = "text")]`, and
/// `text::option` for an `Option`).
pub mod text {
    use serde::{de::Error as _, Deserialize, Deserializer, Serializer};
    use std::fmt::Display;
    use std::str::FromStr;

    /// `v` as its `Display` text.
    pub fn serialize<T: Display, S: Serializer>(v: &T, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(v)
    }

    /// A string read by `T`'s `FromStr`.
    pub fn deserialize<'de, T, D>(d: D) -> Result<T, D::Error>
    where
        T: FromStr,
        T::Err: Display,
        D: Deserializer<'de>,
    {
        String::deserialize(d)?.parse().map_err(D::Error::custom)
    }

    /// The same for `Option<T>` (`None` as null).
    pub mod option {
        use super::*;

        /// `Some(v)` as `v`'s text, `None` as null.
        pub fn serialize<T: Display, S: Serializer>(
            v: &Option<T>,
            s: S,
        ) -> Result<S::Ok, S::Error> {
            match v {
                Some(v) => s.collect_str(v),
                None => s.serialize_none(),
            }
        }

        /// Null as `None`, a string read by `T`'s `FromStr`.
        pub fn deserialize<'de, T, D>(d: D) -> Result<Option<T>, D::Error>
        where
            T: FromStr,
            T::Err: Display,
            D: Deserializer<'de>,
        {
            Option::<String>::deserialize(d)?
                .map(|s| s.parse().map_err(D::Error::custom))
                .transpose()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A watcher's cancel ends a network's training after the epoch it is seen in: nothing
    /// comes back, and on_epoch saw no epoch after it.
    #[test]
    fn a_cancelled_training_returns_nothing() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");
        let data = TrajectoryDataset::load_npz(path).unwrap();
        let req = TrainRequest {
            epochs: 1000,
            width: 8,
            depth: 1,
            test: Some(vec!["e".into()]),
            ..TrainRequest::default()
        };
        let control = crate::learners::FitControl::new();
        let mut last = 0;
        let out = train_with(
            &req,
            &data,
            &Registry::core(),
            DefaultTest::Nothing,
            &mut |e| {
                last = e.epoch;
                if e.epoch == 3 {
                    control.cancel();
                }
                true
            },
            &control,
        );
        assert!(matches!(out, Err(Error::Cancelled)), "{:?}", out.err());
        assert_eq!(last, 3);
        assert_eq!(control.progress(), (3, 1000));
    }

    /// One training request builds its prior once (issue 27: it was built two or three
    /// times from its name): checking the settings builds it, and the model takes that one.
    #[test]
    fn a_training_request_builds_its_prior_once() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static BUILDS: AtomicUsize = AtomicUsize::new(0);
        let energy = crate::prior::energy::ENTRY;
        let counted = crate::prior::PriorEntry {
            build: |v, r| {
                BUILDS.fetch_add(1, Ordering::SeqCst);
                (crate::prior::energy::ENTRY.build)(v, r)
            },
            ..energy
        };
        let mut registry = Registry::empty();
        registry.register(counted).unwrap();
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");
        let data = TrajectoryDataset::load_npz(path).unwrap();
        let req = TrainRequest {
            epochs: 1,
            width: 8,
            depth: 1,
            test: Some(vec!["e".into()]),
            // A mass-matrix option: its defaults were looked up by a build of their own.
            diag_shift: Some(1.0),
            ..TrainRequest::default()
        };
        train(&req, &data, &registry, DefaultTest::Nothing, &mut |_| true).unwrap();
        assert_eq!(BUILDS.load(Ordering::SeqCst), 1);
    }

    #[test]
    fn every_field_has_its_help() {
        let (missing, extra) = undocumented::<TrainRequest>(TrainRequest::OPTIONS);
        assert!(
            missing.is_empty() && extra.is_empty(),
            "{missing:?} {extra:?}"
        );
    }

    #[test]
    fn defaults_are_the_core_structs_and_round_trip() {
        let d = TrainRequest::default();
        assert_eq!(d.train_config().unwrap(), TrainConfig::default());
        let registry = Registry::core();
        match d.model_config(3, &registry).unwrap() {
            ModelConfig::Delan {
                network,
                features,
                prior,
            } => {
                assert_eq!(network, NetworkConfig::defaults(3));
                assert_eq!(features, Features::default());
                assert_eq!(prior, registry.resolve("energy", None).unwrap());
            }
            other => panic!("the default model is DeLaN, got {other:?}"),
        }
        let back: TrainRequest = serde_json::from_value(d.to_json()).unwrap();
        assert_eq!(back, d);
        let early = TrainRequest { val_count: 1, ..d };
        assert_eq!(
            early.train_config().unwrap().early_stopping,
            Some(EarlyStopping::DEFAULT)
        );
    }

    fn options(v: Value) -> Result<TrainRequest> {
        TrainRequest::from_options(v.as_object().unwrap())
    }

    #[test]
    fn options_take_negative_values_and_text_forms() {
        let r = options(json!({
            "diag_shift": -1.0, "activation": "softplus:2", "optimizer": "adamw",
            "dtype": "f64", "learned_joints": [0, 1]
        }))
        .unwrap();
        assert_eq!(r.diag_shift, Some(-1.0));
        assert_eq!(r.activation, "softplus:2".parse().unwrap());
        assert_eq!(r.optimizer, OptimizerKind::Adamw);
        assert_eq!(r.dtype, Precision::F64);
        let prior = r.prior_config(&Registry::core()).unwrap();
        assert_eq!(prior.config["mass"]["diag_shift"], -1.0);
    }

    #[test]
    fn bad_options_are_named() {
        let e = options(json!({"widht": 3, "epoch_count": 2}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown option(s) epoch_count, widht"), "{e}");
        assert!(e.contains("width"), "the options are listed: {e}");
        let e = options(json!({"width": "wide"})).unwrap_err().to_string();
        assert!(e.starts_with("width = \"wide\": invalid type"), "{e}");
        let e = options(json!({"keep_last_batch": "yes"}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("keep_last_batch"), "{e}");
        let e = options(json!({"epochs": -1})).unwrap_err().to_string();
        assert!(e.starts_with("epochs = -1"), "{e}");
        let e = options(json!({"activation": "swish"}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("activation") && e.contains("swish"), "{e}");
    }

    #[test]
    fn exclusive_choices_are_refused() {
        let both = options(json!({"test": ["e"], "test_tail": 0.2})).unwrap();
        let e = both.validate().unwrap_err().to_string();
        assert!(
            e.contains("test and test_tail each choose the test set"),
            "{e}"
        );
        let e = options(json!({"val_count": 1, "val_tail": 0.1}))
            .unwrap()
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("val_count and val_tail"), "{e}");
        let e = options(json!({"learned_joints": [1, 1]}))
            .unwrap()
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("joint 1 is named twice"), "{e}");
        let e = options(json!({"model": "ffnn", "model_config": {}}))
            .unwrap()
            .model_config(2, &Registry::core())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("model_config sets a baseline kind's settings"),
            "{e}"
        );
        let e = options(json!({"prior": "blackbox-lagrangian", "eps": 0.1}))
            .unwrap()
            .prior_config(&Registry::core())
            .unwrap_err()
            .to_string();
        assert!(e.contains("has no mass-matrix settings"), "{e}");
    }
}
