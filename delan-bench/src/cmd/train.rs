//! `delan train` and `delan eval`: offline training on a trajectory dataset, and evaluation
//! of a saved checkpoint.
use anyhow::{bail, Context, Result};
use candle_core::DType;
use clap::Args;
use delan_core::checkpoint::{self, Normalisation};
use delan_core::dataset::{self, LoadOptions, Samples, TrajectoryDataset, DEFAULT_TEST_LABELS};
use delan_core::metrics::{evaluate, Metrics};
use delan_core::optim::OptimizerKind;
use delan_core::params::{InitScheme, Initializer};
use delan_core::train::{EarlyStopping, LossKind, TrainConfig};
use delan_core::{
    Activation, Features, InverseDynamics, MassMatrixConfig, Model, ModelConfig, NetworkConfig,
    PriorConfig, Trajectory,
};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Trajectory dataset: .npz with <trajectory>/<field> members, or an .mcap recording.
    #[arg(long)]
    pub data: PathBuf,
    /// Model kind: delan or ffnn.
    #[arg(long, default_value = "delan")]
    pub model: String,
    /// DeLaN prior: thesis or energy.
    #[arg(long, default_value = "energy")]
    pub prior: String,
    #[arg(long, default_value_t = 64)]
    pub width: usize,
    #[arg(long, default_value_t = 2)]
    pub depth: usize,
    /// Hidden activation: relu, softplus[:beta], tanh, cos, linear.
    #[arg(long, default_value = "softplus")]
    pub activation: String,
    #[arg(long, default_value_t = 10_000)]
    pub epochs: usize,
    #[arg(long, default_value_t = 512)]
    pub batch: usize,
    #[arg(long, default_value_t = 5e-4)]
    pub lr: f64,
    #[arg(long, default_value_t = 1e-5)]
    pub weight_decay: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Trunk input: raw q or trig [cos q, sin q].
    #[arg(long, default_value = "raw")]
    pub features: String,
    /// Activation of the diagonal of L: softplus or relu.
    #[arg(long, default_value = "softplus")]
    pub diag_activation: String,
    /// Constant added to l_d before the diagonal activation.
    #[arg(long, default_value_t = 0.0)]
    pub diag_shift: f64,
    /// Constant added to the diagonal of L after the activation.
    #[arg(long, default_value_t = 0.0)]
    pub diag_offset: f64,
    /// H = L L^T + eps I.
    #[arg(long, default_value_t = 0.01)]
    pub eps: f64,
    /// Give the gravity/potential head its own trunk (the public JAX code's separate
    /// potential network) instead of sharing the mass matrix's.
    #[arg(long)]
    pub separate_gravity: bool,
    /// adam, amsgrad (the public PyTorch code) or adamw (the public JAX code).
    #[arg(long, default_value = "adam")]
    pub optimizer: String,
    /// mse or normalized (per-joint torque variance).
    #[arg(long, default_value = "mse")]
    pub loss: String,
    /// Weight of the power-conservation loss (0: off).
    #[arg(long, default_value_t = 0.0)]
    pub power_weight: f64,
    /// Use the last partial batch of each epoch too (the public code drops it).
    #[arg(long)]
    pub keep_last_batch: bool,
    /// f32 or f64.
    #[arg(long, default_value = "f32")]
    pub dtype: String,
    /// Weight initialisation: xavier (the public PyTorch code) or lecun (haiku, the JAX code).
    #[arg(long, default_value = "xavier")]
    pub init: String,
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
    #[arg(long, default_value_t = 10)]
    pub patience: usize,
    /// Early stopping: evaluate every this many epochs.
    #[arg(long, default_value_t = 50)]
    pub eval_every: usize,
    /// Checkpoint directory (config.json, model.safetensors, result.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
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
    #[arg(long)]
    pub json: bool,
}

fn parse<T: std::str::FromStr<Err = delan_core::Error>>(s: &str) -> Result<T> {
    Ok(s.parse::<T>()?)
}

impl TrainArgs {
    fn model_config(&self, n_dof: usize) -> Result<ModelConfig> {
        let network = NetworkConfig {
            n_dof,
            width: self.width,
            depth: self.depth,
            activation: parse(&self.activation)?,
        };
        network.validate()?;
        Ok(match self.model.as_str() {
            "delan" => {
                let mass = MassMatrixConfig {
                    diag_activation: parse::<Activation>(&self.diag_activation)?,
                    diag_shift: self.diag_shift,
                    diag_offset: self.diag_offset,
                    eps: self.eps,
                    separate_gravity: self.separate_gravity,
                };
                mass.validate()?;
                ModelConfig::Delan {
                    network,
                    features: parse::<Features>(&self.features)?,
                    prior: PriorConfig::from_name(&self.prior, mass)?,
                }
            }
            "ffnn" => ModelConfig::Ffnn { network },
            other => bail!("unknown model '{other}' (delan, ffnn)"),
        })
    }

    fn train_config(&self) -> Result<TrainConfig> {
        let cfg = TrainConfig {
            epochs: self.epochs,
            batch_size: self.batch,
            lr: self.lr,
            weight_decay: self.weight_decay,
            optimizer: parse::<OptimizerKind>(&self.optimizer)?,
            loss: parse::<LossKind>(&self.loss)?,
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

/// Loads a dataset by extension: `.mcap` recordings of `delan online --record` (read by
/// delan-control), everything else through delan-core's one entry point.
pub fn load_dataset(path: &Path) -> Result<TrajectoryDataset> {
    let loaded = if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
    {
        delan_control::mcap_log::read_dataset(path).map_err(anyhow::Error::from)
    } else {
        dataset::load(&[path.to_path_buf()], &LoadOptions::default())
            .map(|l| {
                for r in &l.reports {
                    for w in &r.warnings {
                        eprintln!("warning: trajectory '{}': {w}", r.label);
                    }
                }
                l.dataset
            })
            .map_err(anyhow::Error::from)
    };
    loaded.with_context(|| format!("loading {}", path.display()))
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

pub fn run_train(args: TrainArgs) -> Result<()> {
    let data = load_dataset(&args.data)?;
    let model_cfg = args.model_config(data.n_dof)?;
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
                (None, None) => data.split_by_labels(&DEFAULT_TEST_LABELS)?,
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

    let init: InitScheme = args.init.parse()?;
    let model = Model::with_init(&model_cfg, dtype, Initializer::with_scheme(args.seed, init))?;
    let bar = ProgressBar::new(train_cfg.epochs as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} epochs  {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    let report = delan_core::train(&model, &fit, val.as_ref(), &train_cfg, &mut |e| {
        bar.set_position(e.epoch as u64);
        if e.epoch % 10 == 0 || e.epoch == e.epochs {
            bar.set_message(format!("loss {:.3e}", e.loss));
        }
    })
    .with_context(|| "training failed; no checkpoint written")?;
    bar.finish_and_clear();

    let train_metrics = evaluate(&model, &fit)?;
    let test_metrics = test.as_ref().map(|t| evaluate(&model, t)).transpose()?;
    ensure_finite("training", &train_metrics)?;
    if let Some(m) = &report.validation {
        ensure_finite("validation", m)?;
    }
    if let Some(m) = &test_metrics {
        ensure_finite("test", m)?;
    }
    let result = json!({
        "model": model_cfg,
        "parameters": model.params().count(),
        "dtype": args.dtype,
        "init": init,
        "training": train_cfg,
        "split": {
            "train": labels(fit_set),
            "validation": labels(val_set),
            "test": labels(&test_set),
        },
        "train": metrics_json(&train_metrics),
        "validation": report.validation.as_ref().map(metrics_json),
        "test": test_metrics.as_ref().map(metrics_json),
        "epochs": report.epochs,
        "best_epoch": report.best_epoch,
        "steps": report.steps,
        "train_seconds": report.train_seconds,
        "samples_per_second": report.samples_per_second,
        "threads": candle_core::utils::get_num_threads(),
        "loss_history": report.loss_history,
        "validation_history": report.validation_history,
        "checkpoint": args.out,
    });
    checkpoint::save(
        &args.out,
        &model,
        Normalisation {
            tau_variance: report.tau_variance.clone(),
        },
        json!({ "data": args.data, "training": train_cfg, "split": result["split"] }),
    )?;
    let result_path = args.out.join("result.json");
    std::fs::write(&result_path, serde_json::to_string_pretty(&result)?)
        .with_context(|| format!("writing {}", result_path.display()))?;
    if args.json {
        println!("{}", serde_json::to_string(&result)?);
    } else {
        print_summary(&result);
    }
    Ok(())
}

fn print_summary(r: &serde_json::Value) {
    println!(
        "trained {} for {} epochs in {:.1} s ({:.0} samples/s)",
        r["model"]["model"],
        r["epochs"],
        r["train_seconds"].as_f64().unwrap_or(0.0),
        r["samples_per_second"].as_f64().unwrap_or(0.0)
    );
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
        }
    }
    println!("checkpoint: {}", r["checkpoint"]);
}

fn fmt_opt(v: &serde_json::Value) -> String {
    v.as_f64().map_or("n/a".into(), |x| format!("{x:.3e}"))
}

pub fn run_eval(args: EvalArgs) -> Result<()> {
    let data = load_dataset(&args.data)?;
    let ck = checkpoint::load_expecting(&args.checkpoint, data.n_dof, None)
        .with_context(|| format!("loading checkpoint {}", args.checkpoint.display()))?;
    let test_file = args.test_file.as_deref().map(label_file).transpose()?;
    let chosen: Vec<&Trajectory> = match args.test.as_ref().or(test_file.as_ref()) {
        None => data.trajectories.iter().collect(),
        Some(labels) => labels
            .iter()
            .map(|l| {
                data.get(l)
                    .with_context(|| format!("trajectory '{l}' not in {}", args.data.display()))
            })
            .collect::<Result<_>>()?,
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
    });
    if args.json {
        println!("{}", serde_json::to_string(&result)?);
    } else {
        print_summary(&result);
    }
    Ok(())
}
