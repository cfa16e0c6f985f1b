//! `delan train` and `delan eval`: offline training on a trajectory dataset, and evaluation
//! of a saved checkpoint.
use anyhow::{bail, Context, Result};
use candle_core::DType;
use clap::Args;
use delan_core::dataset::{self, LoadOptions, Samples, TrajectoryDataset, DEFAULT_TEST_LABELS};
use delan_core::device::DeviceSpec;
use delan_core::io::checkpoint::{self, Normalisation};
use delan_core::nn::params::{InitScheme, Initializer};
use delan_core::train::metrics::{evaluate, Metrics};
use delan_core::train::optim::OptimizerKind;
use delan_core::train::{EarlyStopping, LossKind, TrainConfig};
use delan_core::{
    Activation, Features, InverseDynamics, Model, ModelConfig, NetworkConfig, PriorConfig,
    Registry, Trajectory,
};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Trajectory dataset: .npz with <trajectory>/<field> members, or an .mcap recording.
    #[arg(long)]
    pub data: PathBuf,
    /// Model kind: delan, ffnn, or a registered baseline kind (gpr, svr, lwpr, ...; their
    /// settings are the --<kind>-* flags below, or --model-config).
    #[arg(long, default_value = "delan")]
    pub model: String,
    /// A baseline kind's settings as a JSON object (or @FILE), merged over its defaults
    /// (`delan priors` lists them); the --<kind>-* flags go on top.
    #[arg(long)]
    pub model_config: Option<String>,
    /// The --<kind>-* flags given (filled in by the command line, not a flag itself).
    #[arg(skip)]
    pub baseline_flags: crate::cmd::model_flags::Overrides,
    /// DeLaN prior (the registered names are listed in `delan train --help`).
    #[arg(long, default_value = "energy")]
    pub prior: String,
    /// The prior's own settings as a JSON object (or @FILE), merged over its defaults
    /// (`delan priors` shows them); unknown fields are errors.
    #[arg(long)]
    pub prior_config: Option<String>,
    /// Units per hidden layer.
    #[arg(long, default_value_t = net().width)]
    pub width: usize,
    /// Hidden layers.
    #[arg(long, default_value_t = net().depth)]
    pub depth: usize,
    /// Hidden activation: relu, softplus[:beta], tanh, cos, linear.
    #[arg(long, default_value_t = net().activation)]
    pub activation: Activation,
    #[arg(long, default_value_t = training().epochs)]
    pub epochs: usize,
    #[arg(long, default_value_t = training().batch_size)]
    pub batch: usize,
    #[arg(long, default_value_t = training().lr)]
    pub lr: f64,
    #[arg(long, default_value_t = training().weight_decay)]
    pub weight_decay: f64,
    #[arg(long, default_value_t = training().seed)]
    pub seed: u64,
    /// Trunk input: raw q or trig [cos q, sin q].
    #[arg(long, default_value_t = Features::default())]
    pub features: Features,
    #[command(flatten)]
    pub mass: MassFlags,
    /// adam, amsgrad (the public PyTorch code) or adamw (the public JAX code).
    #[arg(long, default_value_t = training().optimizer)]
    pub optimizer: OptimizerKind,
    /// mse or normalized (per-joint torque variance).
    #[arg(long, default_value_t = training().loss)]
    pub loss: LossKind,
    /// Weight of the power-conservation loss (0: off).
    #[arg(long, default_value_t = training().power_weight)]
    pub power_weight: f64,
    /// Use the last partial batch of each epoch too (the public code drops it).
    #[arg(long)]
    pub keep_last_batch: bool,
    /// f32 or f64.
    #[arg(long, default_value = "f32")]
    pub dtype: String,
    /// Where DeLaN or the FF-NN trains: cpu, or cuda[:N] / metal[:N] in a build with the
    /// `cuda` / `metal` feature (the fused kernels are CPU code; other devices run candle
    /// ops). Baselines fit on the CPU.
    #[arg(long, default_value_t = DeviceSpec::Cpu)]
    pub device: DeviceSpec,
    /// Weight initialisation: xavier (the public PyTorch code) or lecun (haiku, the JAX code).
    #[arg(long, default_value_t = InitScheme::default())]
    pub init: InitScheme,
    /// Test trajectories by label (default e,q,v).
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["train_count", "test_file", "test_tail"])]
    pub test: Option<Vec<String>>,
    /// Instead of --test: test labels from a file, one per line (labels may hold commas).
    #[arg(long, conflicts_with_all = ["train_count", "test_tail"])]
    pub test_file: Option<PathBuf>,
    /// Instead of --test: the last fraction F of every trajectory is the test set.
    #[arg(long, conflicts_with = "train_count")]
    pub test_tail: Option<f64>,
    /// Instead of --test: this many random training trajectories (seeded by --seed).
    #[arg(long)]
    pub train_count: Option<usize>,
    /// Hold out this many training trajectories for validation and early stopping.
    #[arg(long, default_value_t = 0, conflicts_with = "val_tail")]
    pub val_count: usize,
    /// Instead of --val-count: the fraction F of every trajectory before its test tail (or
    /// its end) validates and stops early.
    #[arg(long)]
    pub val_tail: Option<f64>,
    /// Early stopping: validation evaluations without improvement before stopping.
    #[arg(long, default_value_t = EarlyStopping::DEFAULT.patience)]
    pub patience: usize,
    /// Early stopping: evaluate every this many epochs.
    #[arg(long, default_value_t = EarlyStopping::DEFAULT.every)]
    pub eval_every: usize,
    /// The joints to model, 0-based and comma separated, or `all` (default): the model is
    /// trained on those columns of q, qd, qdd and tau only, as `delan online
    /// --learned-joints` does (a WAM recording whose wrist was held still: 0,1,2,3). The
    /// checkpoint records them, and `delan eval` applies them again.
    #[arg(long)]
    pub learned_joints: Option<String>,
    /// Checkpoint directory (config.json, model.safetensors, result.json), locked while the
    /// run lasts and written at the end in one atomic swap.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing checkpoint in --out.
    #[arg(long)]
    pub force: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The network defaults, stated once in delan-core ([`NetworkConfig::defaults`]).
fn net() -> NetworkConfig {
    NetworkConfig::defaults(2)
}

/// The training defaults, stated once in delan-core ([`TrainConfig`]'s `Default`).
fn training() -> TrainConfig {
    TrainConfig::default()
}

/// The mass-matrix settings of priors that have one (`mass`, or their base prior's); each
/// flag overrides the prior's default only when given.
#[derive(Args, Debug, Default)]
pub struct MassFlags {
    /// Activation of the diagonal of L: softplus or relu [prior default: softplus].
    #[arg(long)]
    pub diag_activation: Option<String>,
    /// Constant added to l_d before the diagonal activation [prior default: 0].
    #[arg(long)]
    pub diag_shift: Option<f64>,
    /// Constant added to the diagonal of L after the activation [prior default: 0].
    #[arg(long)]
    pub diag_offset: Option<f64>,
    /// H = L L^T + eps I [prior default: 0.01].
    #[arg(long)]
    pub eps: Option<f64>,
    /// Give the gravity/potential head its own trunk (the public JAX code's separate
    /// potential network) instead of sharing the mass matrix's.
    #[arg(long)]
    pub separate_gravity: bool,
}

impl MassFlags {
    /// The given flags as a JSON object of mass-matrix fields (empty when none is given).
    fn overrides(&self) -> Result<serde_json::Map<String, serde_json::Value>> {
        let mut m = serde_json::Map::new();
        if let Some(a) = &self.diag_activation {
            m.insert(
                "diag_activation".into(),
                serde_json::to_value(parse::<Activation>(a)?)?,
            );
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
        Ok(m)
    }
}

/// Reads `--prior-config`: inline JSON or `@FILE`.
pub fn parse_prior_config(arg: Option<&str>) -> Result<Option<serde_json::Value>> {
    super::parse_json_object("--prior-config", arg)
}

/// The prior `name` from the registry with `--prior-config` and the mass-matrix flags over
/// its defaults (the flags land where the prior keeps its mass-matrix settings: `mass`, or
/// its base prior's `base.config.mass`; a prior without one refuses them).
pub fn resolve_prior(
    registry: &Registry,
    name: &str,
    prior_config: Option<&str>,
    mass: &MassFlags,
) -> Result<PriorConfig> {
    let mut overrides = parse_prior_config(prior_config)?.unwrap_or_else(|| json!({}));
    let flags = mass.overrides()?;
    if !flags.is_empty() {
        let defaults = registry.resolve(name, None)?.config;
        let path: &[&str] = if defaults.get("mass").is_some() {
            &["mass"]
        } else if defaults.pointer("/base/config/mass").is_some() {
            &["base", "config", "mass"]
        } else {
            bail!(
                "prior '{name}' has no mass-matrix settings: --{} does not apply to it",
                flags.keys().next().expect("non-empty").replace('_', "-")
            );
        };
        let mut slot = &mut overrides;
        for key in path {
            slot = slot
                .as_object_mut()
                .context("--prior-config: a mass-matrix path is not an object")?
                .entry(key.to_string())
                .or_insert_with(|| json!({}));
        }
        let obj = slot
            .as_object_mut()
            .context("--prior-config: the mass-matrix settings are not an object")?;
        obj.extend(flags);
    }
    Ok(registry.resolve(name, Some(&overrides))?)
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Checkpoint directory written by `delan train`.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Dataset to evaluate on (every trajectory, unless --test is given).
    #[arg(long)]
    pub data: PathBuf,
    /// Evaluate only these trajectories.
    #[arg(long, value_delimiter = ',', conflicts_with = "test_file")]
    pub test: Option<Vec<String>>,
    /// Evaluate only the trajectories listed in this file, one label per line.
    #[arg(long)]
    pub test_file: Option<PathBuf>,
    /// The dataset's joints the model was trained on (0-based, comma separated, or `all`);
    /// default: those the checkpoint records (`delan train --learned-joints`).
    #[arg(long)]
    pub learned_joints: Option<String>,
    #[arg(long)]
    pub json: bool,
}

fn parse<T: std::str::FromStr<Err = delan_core::Error>>(s: &str) -> Result<T> {
    Ok(s.parse::<T>()?)
}

impl TrainArgs {
    fn model_config(&self, n_dof: usize, registry: &Registry) -> Result<ModelConfig> {
        if !matches!(self.model.as_str(), "delan" | "ffnn") {
            let kind = registry.model_entry(&self.model)?.name;
            let mc = crate::cmd::model_flags::parse_model_config(self.model_config.as_deref())?;
            return Ok(ModelConfig::Baseline {
                kind: kind.to_string(),
                n_dof,
                config: crate::cmd::model_flags::resolve(
                    registry,
                    kind,
                    mc.as_ref(),
                    &self.baseline_flags,
                )?,
            });
        }
        if self.model_config.is_some() || !self.baseline_flags.is_empty() {
            bail!(
                "--model-config and the --<kind>-* flags set a baseline kind's settings; \
                 --model {} takes --prior-config and the network flags",
                self.model
            );
        }
        let network = NetworkConfig::new(n_dof, self.width, self.depth, self.activation)?;
        Ok(match self.model.as_str() {
            "delan" => ModelConfig::Delan {
                network,
                features: self.features,
                prior: resolve_prior(
                    registry,
                    &self.prior,
                    self.prior_config.as_deref(),
                    &self.mass,
                )?,
            },
            "ffnn" => ModelConfig::Ffnn { network },
            other => unreachable!("baseline kind '{other}' handled above"),
        })
    }

    fn train_config(&self) -> Result<TrainConfig> {
        let cfg = TrainConfig {
            epochs: self.epochs,
            batch_size: self.batch,
            lr: self.lr,
            weight_decay: self.weight_decay,
            optimizer: self.optimizer,
            loss: self.loss,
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
}

pub fn parse_dtype(s: &str) -> Result<DType> {
    match s {
        "f32" => Ok(DType::F32),
        "f64" => Ok(DType::F64),
        other => bail!("unknown dtype '{other}' (f32, f64)"),
    }
}

/// Loads a dataset through delan-core's one entry point (`.npz`, `.csv`, `.mcap` by
/// extension), printing its warnings: estimated derivatives, a recording cut short.
pub fn load_dataset(path: &Path) -> Result<TrajectoryDataset> {
    delan_core::io::artifact::check_input_file(path)?;
    let loaded = dataset::load(&[path.to_path_buf()], &LoadOptions::default())
        .with_context(|| format!("loading {}", path.display()))?;
    for r in &loaded.reports {
        for w in &r.warnings {
            eprintln!("warning: trajectory '{}': {w}", r.label);
        }
    }
    if let Some(r) = &loaded.recovery {
        eprintln!("warning: {}: {r}", path.display());
    }
    Ok(loaded.dataset)
}

/// Labels listed in a file, one per line; blank lines and `#` comments skipped.
fn label_file(path: &Path) -> Result<Vec<String>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let labels: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(str::to_string)
        .collect();
    if labels.is_empty() {
        bail!("{} lists no labels", path.display());
    }
    Ok(labels)
}

/// Every metric finite, or an error naming the set and metric (a finite input can still
/// overflow a model's prediction).
fn ensure_finite(set: &str, m: &Metrics) -> Result<()> {
    let named = [
        ("torque_mse", Some(m.torque_mse)),
        ("power_mse", Some(m.power_mse)),
        ("inertial_mse", m.inertial_mse),
        ("coriolis_mse", m.coriolis_mse),
        ("gravity_mse", m.gravity_mse),
    ];
    for (name, v) in named {
        if let Some(v) = v.filter(|v| !v.is_finite()) {
            bail!("the {set} {name} is {v}: a prediction or target overflows; no result written");
        }
    }
    Ok(())
}

fn labels(ts: &[&Trajectory]) -> Vec<String> {
    ts.iter().map(|t| t.label.clone()).collect()
}

fn metrics_json(m: &Metrics) -> serde_json::Value {
    serde_json::to_value(m).expect("metrics serialise")
}

pub fn run_train(args: TrainArgs, registry: &Registry) -> Result<()> {
    // The target is checked and locked before any work, and held until the checkpoint is
    // in place: a second run into the same directory fails at once, naming this one.
    let _lock = delan_core::io::artifact::ArtifactLock::acquire(&args.out)?;
    delan_core::io::artifact::check_output_target(
        &args.out,
        args.force,
        delan_core::io::artifact::TargetKind::Dir(&checkpoint::FILES),
    )?;
    let data = load_dataset(&args.data)?;
    let bar = ProgressBar::new(args.epochs as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} epochs  {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    let trained = train_on(&args, &data, registry, DefaultTest::Labels, &mut |e| {
        bar.set_position(e.epoch as u64);
        if e.epoch % 10 == 0 || e.epoch == e.epochs {
            bar.set_message(format!("loss {:.3e}", e.loss));
        }
        true
    })?;
    bar.finish_and_clear();
    // The training report is part of the checkpoint directory, written with it.
    checkpoint::save_with(
        &args.out,
        &trained.model,
        trained.normalisation,
        trained.meta,
        &[("result.json", serde_json::to_vec_pretty(&trained.result)?)],
    )?;
    if args.json {
        println!("{}", serde_json::to_string(&trained.result)?);
    } else {
        print_summary(&trained.result);
    }
    Ok(())
}

/// A model trained as `delan train` trains it, before anything is written.
pub struct Trained {
    pub model: Model,
    /// `delan train --json`'s object (its `checkpoint`: `--out`).
    pub result: serde_json::Value,
    /// What the checkpoint stores beside the weights: the training set's torque scale...
    pub normalisation: Normalisation,
    /// ...and the run's data, training settings and split (config.json's `meta`).
    pub meta: serde_json::Value,
}

/// The test set when none of --test, --test-file, --test-tail, --train-count is given.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DefaultTest {
    /// The thesis' test characters (`DEFAULT_TEST_LABELS`): the command line.
    Labels,
    /// No test set: every trajectory trains (or validates); a caller that split already.
    Nothing,
}

/// `delan train` on a loaded dataset without writing anything: the split, the model, the
/// training (`on_epoch` returning false stops it after that epoch, see
/// [`delan_core::train::train_until`]) and the result object.
pub fn train_on(
    args: &TrainArgs,
    data: &TrajectoryDataset,
    registry: &Registry,
    default_test: DefaultTest,
    on_epoch: &mut dyn FnMut(&delan_core::train::EpochInfo) -> bool,
) -> Result<Trained> {
    let joints = args
        .learned_joints
        .as_deref()
        .map(|s| parse_joints(s, data.n_dof))
        .transpose()?
        .flatten();
    let selected;
    let data = match &joints {
        Some(j) => {
            selected = data.select_joints(j).context("--learned-joints")?;
            &selected
        }
        None => data,
    };
    let model_cfg = args.model_config(data.n_dof, registry)?;
    let train_cfg = args.train_config()?;
    let dtype = parse_dtype(&args.dtype)?;
    // Time-contiguous splits slice trajectories, so their pieces are owned here.
    let all: Vec<&Trajectory> = data.trajectories.iter().collect();
    let tails = args
        .test_tail
        .map(|f| dataset::time_split(&all, args.val_tail.unwrap_or(0.0), f))
        .transpose()?;
    let (train_set, test_set): (Vec<&Trajectory>, Vec<&Trajectory>) = match &tails {
        Some(s) => (s.train.iter().collect(), s.test.iter().collect()),
        None => {
            let test_file = args.test_file.as_deref().map(label_file).transpose()?;
            match (args.test.as_ref().or(test_file.as_ref()), args.train_count) {
                (_, Some(n)) => data.split_random(n, args.seed)?,
                (Some(test), None) => {
                    let t: Vec<&str> = test.iter().map(String::as_str).collect();
                    data.split_by_labels(&t)?
                }
                (None, None) => match default_test {
                    DefaultTest::Labels => data.split_by_labels(&DEFAULT_TEST_LABELS)?,
                    DefaultTest::Nothing => (all.clone(), Vec::new()),
                },
            }
        }
    };
    let val_tails = match (&tails, args.val_tail) {
        (None, Some(f)) => Some(dataset::time_split(&train_set, f, 0.0)?),
        _ => None,
    };
    let (val_set, fit_set): (Vec<&Trajectory>, Vec<&Trajectory>) = match (&tails, &val_tails) {
        // With --test-tail the validation tails were cut with the test tails.
        (Some(s), _) => (s.validation.iter().collect(), train_set.clone()),
        (None, Some(s)) => (s.validation.iter().collect(), s.train.iter().collect()),
        (None, None) => {
            if args.val_count >= train_set.len() {
                bail!(
                    "--val-count {} leaves no training trajectory ({} available)",
                    args.val_count,
                    train_set.len()
                );
            }
            let (v, f) = train_set.split_at(args.val_count);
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

    let init = args.init;
    // Opened before training, so a device this build lacks fails at once, naming the feature.
    let device = args.device.device()?;
    if matches!(model_cfg, ModelConfig::Baseline { .. }) && !device.is_cpu() {
        anyhow::bail!(
            "--device {}: baselines fit on the CPU; --device applies to delan and ffnn",
            args.device
        );
    }
    let (model, report) = match &model_cfg {
        ModelConfig::Baseline { kind, config, .. } => {
            let start = std::time::Instant::now();
            let model = delan_core::model::fit_kind(
                registry,
                kind,
                config,
                &delan_core::learners::kinds::FitInput {
                    train: &fit,
                    validation: val.as_ref(),
                    seed: args.seed,
                },
            )
            .with_context(|| format!("fitting {kind} failed; no checkpoint written"))?;
            let seconds = start.elapsed().as_secs_f64();
            let validation = val.as_ref().map(|v| evaluate(&model, v)).transpose()?;
            let report = delan_core::TrainReport {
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
            let model = Model::build(
                &model_cfg,
                registry,
                dtype,
                Initializer::with_scheme(args.seed, init).on(device),
            )?;
            let report =
                delan_core::train::train_until(&model, &fit, val.as_ref(), &train_cfg, on_epoch)
                    .with_context(|| "training failed; no checkpoint written")?;
            (model, report)
        }
    };
    let is_baseline = model.as_baseline().is_some();

    let train_metrics = evaluate(&model, &fit)?;
    let test_metrics = test.as_ref().map(|t| evaluate(&model, t)).transpose()?;
    ensure_finite("training", &train_metrics)?;
    if let Some(m) = &report.validation {
        ensure_finite("validation", m)?;
    }
    if let Some(m) = &test_metrics {
        ensure_finite("test", m)?;
    }
    let predict_us = predict_micros(&model, test.as_ref().unwrap_or(&fit));
    let mut result = json!({
        "model": model_cfg,
        "parameters": model.params().count(),
        "dtype": args.dtype,
        "init": init,
        "training": (!is_baseline).then_some(&train_cfg),
        "split": {
            "train": labels(fit_set),
            "validation": labels(val_set),
            "test": labels(&test_set),
        },
        "train": metrics_json(&train_metrics),
        "validation": report.validation.as_ref().map(metrics_json),
        "test": test_metrics.as_ref().map(metrics_json),
        "epochs": (!is_baseline).then_some(report.epochs),
        "best_epoch": (!is_baseline).then_some(report.best_epoch),
        "steps": (!is_baseline).then_some(report.steps),
        "train_seconds": report.train_seconds,
        "predict_us_per_sample": predict_us,
        "samples_per_second": report.samples_per_second,
        "threads": candle_core::utils::get_num_threads(),
        "device": args.device.to_string(),
        "loss_history": report.loss_history,
        "validation_history": report.validation_history,
        "prior_parameters": prior_report(&model)?,
        "fitted": model.as_baseline().map(|b| b.report()),
        "checkpoint": args.out,
    });
    let mut meta =
        json!({ "data": args.data, "training": result["training"], "split": result["split"] });
    if let Some(j) = &joints {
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

/// Microseconds per single-sample prediction through the real-time predictor (f64), the
/// median over up to 2,000 samples; `None` if the model has no predictor.
fn predict_micros(model: &Model, samples: &Samples) -> Option<f64> {
    let mut p = delan_core::predictor::Predictor::<f64>::new(model).ok()?;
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

/// The prior's learned physical parameters (friction coefficients, ...), `null` if none.
fn prior_report(model: &Model) -> Result<serde_json::Value> {
    Ok(match model.as_delan() {
        Some(d) => d.prior().report()?,
        None => serde_json::Value::Null,
    })
}

fn print_summary(r: &serde_json::Value) {
    match r["model"]["kind"].as_str() {
        Some(kind) => println!(
            "fitted {kind} in {:.1} s; prediction {:.1} us per sample",
            r["train_seconds"].as_f64().unwrap_or(0.0),
            r["predict_us_per_sample"].as_f64().unwrap_or(f64::NAN)
        ),
        None => println!(
            "trained {} for {} epochs in {:.1} s ({:.0} samples/s)",
            r["model"]["model"],
            r["epochs"],
            r["train_seconds"].as_f64().unwrap_or(0.0),
            r["samples_per_second"].as_f64().unwrap_or(0.0)
        ),
    }
    print_metrics(r);
    println!("checkpoint: {}", r["checkpoint"]);
}

/// One line per evaluated set: the torque error and its decomposition.
fn print_metrics(r: &serde_json::Value) {
    for set in ["train", "validation", "test"] {
        if let Some(m) = r.get(set).filter(|m| !m.is_null()) {
            println!(
                "{set:>10}: torque {:.3e}  inertial {}  coriolis {}  gravity {}  power {:.3e}",
                m["torque_mse"].as_f64().unwrap_or(f64::NAN),
                fmt_opt(&m["inertial_mse"]),
                fmt_opt(&m["coriolis_mse"]),
                fmt_opt(&m["gravity_mse"]),
                m["power_mse"].as_f64().unwrap_or(f64::NAN),
            );
            if let Some(nc) = m.get("non_conservative") {
                println!(
                    "{:>10}  non-conservative: mean square {}  mse {}  parts {}",
                    "",
                    fmt_opt(&nc["mean_square"]),
                    fmt_opt(&nc["mse"]),
                    nc["parts"]
                );
            }
            if let Some(e) = m.get("mass_matrix_min_eigenvalue") {
                println!("{:>10}  smallest mass-matrix eigenvalue {}", "", fmt_opt(e));
            }
        }
    }
    if !r["prior_parameters"].is_null() {
        println!("prior parameters: {}", r["prior_parameters"]);
    }
}

/// `--learned-joints`: `all` (`None`) or distinct 0-based joint indices below `n`,
/// separated by commas.
pub fn parse_joints(s: &str, n: usize) -> Result<Option<Vec<usize>>> {
    if s.trim().eq_ignore_ascii_case("all") {
        return Ok(None);
    }
    let joints = s
        .split(',')
        .map(|x| {
            x.trim().parse::<usize>().map_err(|_| {
                anyhow::anyhow!(
                    "--learned-joints: '{x}' is not a joint index (0-based indices separated \
                     by commas, or all)"
                )
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let mut seen = std::collections::BTreeSet::new();
    for &j in &joints {
        if j >= n {
            bail!("--learned-joints: joint {j} is outside the data's joints 0..{n}");
        }
        if !seen.insert(j) {
            bail!("--learned-joints: joint {j} is named twice");
        }
    }
    Ok(Some(joints))
}

fn fmt_opt(v: &serde_json::Value) -> String {
    v.as_f64().map_or("n/a".into(), |x| format!("{x:.3e}"))
}

pub fn run_eval(args: EvalArgs, registry: &Registry) -> Result<()> {
    let data = load_dataset(&args.data)?;
    // The flag, else the joints the checkpoint records (none: every joint).
    let joints: Option<Vec<usize>> = match &args.learned_joints {
        Some(s) => parse_joints(s, data.n_dof)?,
        None => {
            let cfg = checkpoint::read_config(&args.checkpoint)
                .with_context(|| format!("loading checkpoint {}", args.checkpoint.display()))?;
            serde_json::from_value(cfg.meta["learned_joints"].clone()).with_context(|| {
                format!(
                    "checkpoint {}: meta.learned_joints is not a list of joint indices",
                    args.checkpoint.display()
                )
            })?
        }
    };
    let data = match &joints {
        Some(j) => data.select_joints(j).context("--learned-joints")?,
        None => data,
    };
    let ck = checkpoint::load_expecting(&args.checkpoint, registry, data.n_dof, None)
        .with_context(|| format!("loading checkpoint {}", args.checkpoint.display()))?;
    let test_file = args.test_file.as_deref().map(label_file).transpose()?;
    let chosen: Vec<&Trajectory> = match args.test.as_ref().or(test_file.as_ref()) {
        None => data.trajectories.iter().collect(),
        Some(labels) => {
            let mut seen = std::collections::BTreeSet::new();
            if let Some(dup) = labels.iter().find(|l| !seen.insert(l.as_str())) {
                bail!("--test names trajectory '{dup}' twice");
            }
            labels
                .iter()
                .map(|l| {
                    data.get(l)
                        .with_context(|| format!("trajectory '{l}' not in {}", args.data.display()))
                })
                .collect::<Result<_>>()?
        }
    };
    let samples = Samples::from_trajectories(&chosen)?;
    let m = evaluate(&ck.model, &samples)?;
    ensure_finite("evaluation", &m)?;
    let result = json!({
        "model": ck.config.model,
        "checkpoint": args.checkpoint,
        "data": args.data,
        "trajectories": labels(&chosen),
        "test": metrics_json(&m),
        "prior_parameters": prior_report(&ck.model)?,
        "fitted": ck.model.as_baseline().map(|b| b.report()),
        "learned_joints": joints,
    });
    if args.json {
        println!("{}", serde_json::to_string(&result)?);
    } else {
        println!(
            "{} ({}) on {} trajectories of {}",
            args.checkpoint.display(),
            ck.config.model.label(),
            chosen.len(),
            args.data.display()
        );
        print_metrics(&result);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{CommandFactory, Parser};

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: TrainArgs,
    }

    fn parse(extra: &[&str]) -> Result<TrainArgs, clap::Error> {
        let base = ["train", "--data", "d.npz", "--out", "ck"];
        Cli::try_parse_from(base.iter().chain(extra)).map(|c| c.args)
    }

    #[test]
    fn no_flags_give_the_core_structs_defaults() {
        let args = parse(&[]).unwrap();
        assert_eq!(args.train_config().unwrap(), TrainConfig::default());
        let registry = delan_core::Registry::core();
        match args.model_config(3, &registry).unwrap() {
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
        assert_eq!(args.init, InitScheme::default());
        let early = TrainArgs {
            val_count: 1,
            ..args
        };
        assert_eq!(
            early.train_config().unwrap().early_stopping,
            Some(EarlyStopping::DEFAULT)
        );
    }

    #[test]
    fn closed_choices_are_typed_and_help_shows_the_struct_defaults() {
        let a = parse(&[
            "--optimizer",
            "adamw",
            "--loss",
            "normalized",
            "--features",
            "trig",
        ])
        .unwrap();
        assert_eq!(
            (a.optimizer, a.loss, a.features),
            (OptimizerKind::Adamw, LossKind::Normalized, Features::Trig)
        );
        let e = parse(&["--optimizer", "sgd"]).err().unwrap().to_string();
        assert!(e.contains("unknown optimizer 'sgd'"), "{e}");
        let help = Cli::command().render_help().to_string();
        let d = TrainConfig::default();
        for shown in [
            format!("[default: {}]", d.epochs),
            format!("[default: {}]", d.lr),
            format!("[default: {}]", d.optimizer),
            format!("[default: {}]", NetworkConfig::defaults(2).activation),
        ] {
            assert!(help.contains(&shown), "{shown} missing from:\n{help}");
        }
    }
}
