//! `delan train` and `delan eval`: offline training on a trajectory dataset, and evaluation
//! of a saved checkpoint.
use anyhow::{bail, Context, Result};
use clap::Args;
use delan_core::dataset::{self, LoadOptions, Samples, TrajectoryDataset};
use delan_core::device::DeviceSpec;
use delan_core::io::checkpoint;
use delan_core::nn::params::InitScheme;
use delan_core::request::{self, prior_report, DefaultTest, Precision, TrainRequest};
use delan_core::rollout::{evaluate_rollouts, Integrator, ModelStep, RolloutOptions};
use delan_core::train::metrics::{evaluate, Metrics};
use delan_core::train::optim::OptimizerKind;
use delan_core::train::{Fit, LossKind};
use delan_core::InverseDynamics;
use delan_core::{Activation, Features, ModelName, Registry, Trajectory};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use std::path::{Path, PathBuf};

// clap prints these doc comments as --help, where <..> and [..] are placeholders and
// options, not HTML or links.
#[allow(
    rustdoc::invalid_html_tags,
    rustdoc::broken_intra_doc_links,
    rustdoc::private_intra_doc_links
)]
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Trajectory dataset: .npz with <trajectory>/<field> members, or an .mcap recording.
    #[arg(long)]
    pub data: PathBuf,
    #[arg(long, default_value_t = req().model)]
    pub model: ModelName,
    /// A baseline kind's settings as a JSON object (or @FILE), merged over its defaults
    /// (`delan priors` lists them); the --<kind>-* flags go on top.
    #[arg(long)]
    pub model_config: Option<String>,
    /// The --<kind>-* flags given (filled in by the command line, not a flag itself).
    #[arg(skip)]
    pub baseline_flags: crate::cmd::model_flags::Overrides,
    #[arg(long, default_value_t = req().prior)]
    pub prior: String,
    /// The prior's own settings as a JSON object (or @FILE), merged over its defaults
    /// (`delan priors` shows them); unknown fields are errors.
    #[arg(long)]
    pub prior_config: Option<String>,
    #[arg(long, default_value_t = req().width)]
    pub width: usize,
    #[arg(long, default_value_t = req().depth)]
    pub depth: usize,
    #[arg(long, default_value_t = req().activation)]
    pub activation: Activation,
    #[arg(long, default_value_t = req().epochs)]
    pub epochs: usize,
    #[arg(long, default_value_t = req().batch)]
    pub batch: usize,
    #[arg(long, default_value_t = req().lr, allow_negative_numbers = true)]
    pub lr: f64,
    #[arg(long, default_value_t = req().weight_decay, allow_negative_numbers = true)]
    pub weight_decay: f64,
    #[arg(long, default_value_t = req().seed)]
    pub seed: u64,
    #[arg(long, default_value_t = req().features)]
    pub features: Features,
    #[command(flatten)]
    pub mass: MassFlags,
    #[arg(long, default_value_t = req().optimizer)]
    pub optimizer: OptimizerKind,
    #[arg(long, default_value_t = req().loss)]
    pub loss: LossKind,
    #[arg(long, default_value_t = req().fit)]
    pub fit: Fit,
    #[arg(long, default_value_t = req().power_weight, allow_negative_numbers = true)]
    pub power_weight: f64,
    #[arg(long)]
    pub keep_last_batch: bool,
    #[arg(long, default_value_t = req().dtype)]
    pub dtype: Precision,
    #[arg(long, default_value_t = req().device)]
    pub device: DeviceSpec,
    #[arg(long, default_value_t = req().init)]
    pub init: InitScheme,
    /// Test trajectories by label (default e,q,v), comma separated.
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["train_count", "test_file", "test_tail"])]
    pub test: Option<Vec<String>>,
    /// Instead of --test: test labels from a file, one per line (labels may hold commas).
    #[arg(long, conflicts_with_all = ["train_count", "test_tail"])]
    pub test_file: Option<PathBuf>,
    #[arg(long, conflicts_with = "train_count")]
    pub test_tail: Option<f64>,
    #[arg(long)]
    pub train_count: Option<usize>,
    #[arg(long, default_value_t = req().val_count, conflicts_with = "val_tail")]
    pub val_count: usize,
    #[arg(long)]
    pub val_tail: Option<f64>,
    #[arg(long, default_value_t = req().patience)]
    pub patience: usize,
    #[arg(long, default_value_t = req().eval_every)]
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

/// The request's defaults, stated once in delan-core ([`TrainRequest`]'s `Default`).
fn req() -> TrainRequest {
    TrainRequest::default()
}

/// `cmd` with the help of every [`TrainRequest`] option from [`TrainRequest::OPTIONS`].
pub fn with_option_help(cmd: clap::Command) -> clap::Command {
    super::with_option_help(cmd, TrainRequest::OPTIONS)
}

/// The mass-matrix settings of priors that have one (`mass`, or their base prior's); each
/// flag overrides the prior's default only when given.
#[derive(Args, Debug, Default)]
pub struct MassFlags {
    #[arg(long)]
    pub diag_activation: Option<Activation>,
    #[arg(long, allow_negative_numbers = true)]
    pub diag_shift: Option<f64>,
    #[arg(long, allow_negative_numbers = true)]
    pub diag_offset: Option<f64>,
    #[arg(long, allow_negative_numbers = true)]
    pub eps: Option<f64>,
    #[arg(long)]
    pub separate_gravity: bool,
}

/// The longest `eval --rollout`: the rollout keeps every state of a window (steps x joints
/// x 2 values per window), and past 100,000 steps every learned model has diverged.
pub const MAX_ROLLOUT_STEPS: u64 = 100_000;
/// The largest `eval --rollout-stride`: windows further apart than a million samples leave
/// most datasets with one window.
pub const MAX_ROLLOUT_STRIDE: u64 = 1_000_000;

/// Reads `--prior-config`: inline JSON or `@FILE`.
pub fn parse_prior_config(arg: Option<&str>) -> Result<Option<serde_json::Value>> {
    super::parse_json_object("--prior-config", arg)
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
    /// Also replay windows of STEPS steps through the model's forward dynamics from their
    /// measured initial state under their measured torques, and report the position and
    /// velocity errors after 1, 10, 100, ... and STEPS steps.
    #[arg(long, value_name = "STEPS", value_parser = clap::value_parser!(u64).range(1..=MAX_ROLLOUT_STEPS))]
    pub rollout: Option<u64>,
    /// Rollout windows start every this many samples.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=MAX_ROLLOUT_STRIDE))]
    pub rollout_stride: u64,
    /// Rollout integrator: euler, symplectic-euler or rk4.
    #[arg(long, default_value_t = Integrator::Rk4)]
    pub integrator: Integrator,
    /// Rollout step length in seconds (default: the trajectories' uniform time stamps).
    #[arg(long)]
    pub dt: Option<f64>,
    #[arg(long)]
    pub json: bool,
}

impl TrainArgs {
    /// The request these flags describe: `--model-config` (or `@FILE`) with the
    /// `--<kind>-*` flags over it, `--test-file`'s labels as the test set, `--learned-joints`
    /// read (its range is checked against the data by [`request::train`]).
    pub fn request(&self) -> Result<TrainRequest> {
        // The flags whose training-config names differ, checked under the flags' names (the
        // config's own check would name `batch_size`, which the command line does not have).
        use delan_core::bounds::{check_count, MAX_BATCH, MAX_STEPS};
        check_count(
            "--batch",
            self.batch,
            1,
            MAX_BATCH,
            "more samples than any dataset delan reads",
        )?;
        check_count(
            "--eval-every",
            self.eval_every,
            1,
            MAX_STEPS,
            "a count of epochs",
        )?;
        let mc = crate::cmd::model_flags::parse_model_config(self.model_config.as_deref())?;
        let model_config =
            crate::cmd::model_flags::merged(self.model.as_str(), mc, &self.baseline_flags)?;
        let test = match (&self.test, &self.test_file) {
            (Some(t), _) => Some(t.clone()),
            (None, Some(f)) => Some(label_file(f)?),
            (None, None) => None,
        };
        let r = TrainRequest {
            model: self.model.clone(),
            model_config,
            prior: self.prior.clone(),
            prior_config: parse_prior_config(self.prior_config.as_deref())?,
            diag_activation: self.mass.diag_activation,
            diag_shift: self.mass.diag_shift,
            diag_offset: self.mass.diag_offset,
            eps: self.mass.eps,
            separate_gravity: self.mass.separate_gravity,
            width: self.width,
            depth: self.depth,
            activation: self.activation,
            features: self.features,
            init: self.init,
            epochs: self.epochs,
            batch: self.batch,
            lr: self.lr,
            weight_decay: self.weight_decay,
            seed: self.seed,
            optimizer: self.optimizer,
            loss: self.loss,
            fit: self.fit,
            power_weight: self.power_weight,
            keep_last_batch: self.keep_last_batch,
            dtype: self.dtype,
            device: self.device,
            test,
            test_tail: self.test_tail,
            train_count: self.train_count,
            val_count: self.val_count,
            val_tail: self.val_tail,
            patience: self.patience,
            eval_every: self.eval_every,
            learned_joints: self
                .learned_joints
                .as_deref()
                .map(|s| parse_joints(s, usize::MAX))
                .transpose()?
                .flatten(),
        };
        r.validate()?;
        Ok(r)
    }
}

/// Loads a dataset through delan-core's one entry point (`.npz`, `.csv`, `.mcap` by
/// extension), printing its warnings: estimated derivatives, a recording cut short.
pub fn load_dataset(path: &Path) -> Result<TrajectoryDataset> {
    delan_core::io::preflight::check_input_file(path)?;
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

fn labels(ts: &[&Trajectory]) -> Vec<String> {
    ts.iter().map(|t| t.label.clone()).collect()
}

fn metrics_json(m: &Metrics) -> serde_json::Value {
    serde_json::to_value(m).expect("metrics serialise")
}

pub fn run_train(args: TrainArgs, registry: &Registry) -> Result<()> {
    // The target is checked and locked before any work, and held until the checkpoint is
    // in place: a second run into the same directory fails at once, naming this one.
    let _lock = delan_core::io::preflight::lock_output_target(
        &args.out,
        args.force,
        delan_core::io::preflight::TargetKind::Dir(&checkpoint::FILES),
        &[&args.data],
    )?;
    let request = args.request()?;
    let data = load_dataset(&args.data)?;
    let bar = ProgressBar::new(args.epochs as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} epochs  {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    let mut trained = request::train(&request, &data, registry, DefaultTest::Labels, &mut |e| {
        bar.set_position(e.epoch as u64);
        if e.epoch % 10 == 0 || e.epoch == e.epochs {
            bar.set_message(format!("loss {:.3e}", e.loss));
        }
        true
    })?;
    bar.finish_and_clear();
    trained.result["checkpoint"] = json!(args.out);
    trained.meta["data"] = json!(args.data);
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
    if let Some(f) = r.get("forward").filter(|f| !f.is_null()) {
        for set in ["train", "test"] {
            let m = &f[set];
            if m.is_null() {
                continue;
            }
            match m.get("error") {
                Some(e) => println!("{:>10}  forward model: {}", set, e.as_str().unwrap_or("?")),
                None => println!(
                    "{:>10}  forward model: acceleration {:.3e}  normalised {:.3e}",
                    set,
                    m["acceleration_mse"].as_f64().unwrap_or(f64::NAN),
                    m["normalized_acceleration_mse"]
                        .as_f64()
                        .unwrap_or(f64::NAN),
                ),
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
    delan_core::request::check_joints(&joints, n)?;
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
    // The rollouts first, on the trajectories; then the samples, after which the dataset
    // goes: eval holds one copy of the data at a time beside the predictions, not two.
    let rollout = match args.rollout {
        None => None,
        Some(steps) => {
            let opts = RolloutOptions {
                steps: steps as usize,
                stride: args.rollout_stride as usize,
                integrator: args.integrator,
                dt: args.dt,
            };
            let mut step = ModelStep::new(&ck.model)?;
            Some(evaluate_rollouts(&mut step, &chosen, &opts).context("--rollout")?)
        }
    };
    let trajectories = labels(&chosen);
    let n_chosen = chosen.len();
    let samples = Samples::from_trajectories(&chosen)
        .with_context(|| format!("evaluating on {}", args.data.display()))?;
    drop(chosen);
    drop(data);
    // A forward FF-NN has no torque metrics; its errors are the forward ones.
    let m = ck
        .model
        .has_inverse()
        .then(|| evaluate(&ck.model, &samples))
        .transpose()?;
    if let Some(m) = &m {
        request::ensure_finite("evaluation", m)?;
    }
    let forward = ck
        .model
        .has_forward()
        .then(|| json!({ "test": request::forward_report(&ck.model, &samples) }));
    let result = json!({
        "model": ck.config.model,
        "checkpoint": args.checkpoint,
        "data": args.data,
        "trajectories": trajectories,
        "test": m.as_ref().map(metrics_json),
        "prior_parameters": prior_report(&ck.model)?,
        "fitted": ck.model.as_baseline().map(|b| b.report()),
        "learned_joints": joints,
        "forward": forward,
        "rollout": rollout,
    });
    if args.json {
        println!("{}", serde_json::to_string(&result)?);
    } else {
        println!(
            "{} ({}) on {} trajectories of {}",
            args.checkpoint.display(),
            ck.config.model.label(),
            n_chosen,
            args.data.display()
        );
        print_metrics(&result);
        if let Some(r) = &rollout {
            println!(
                "   rollout: {} windows ({} diverged), {}",
                r.windows, r.diverged, r.integrator
            );
            for h in &r.horizons {
                println!(
                    "{:>10}  after {:>5} steps: position {:.3e}  velocity {:.3e}{}",
                    "",
                    h.steps,
                    h.q_mse,
                    h.qd_mse,
                    if h.diverged > 0 {
                        format!("  ({} windows diverged by then)", h.diverged)
                    } else {
                        String::new()
                    }
                );
            }
        }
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
    fn no_flags_give_the_requests_defaults() {
        let args = parse(&[]).unwrap();
        assert_eq!(args.request().unwrap(), TrainRequest::default());
        let r = parse(&[
            "--diag-shift",
            "-1",
            "--eps",
            "0.5",
            "--learned-joints",
            "1,0",
        ])
        .unwrap()
        .request()
        .unwrap();
        assert_eq!(
            (r.diag_shift, r.eps, r.learned_joints),
            (Some(-1.0), Some(0.5), Some(vec![1, 0]))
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
        let help = with_option_help(Cli::command()).render_help().to_string();
        let d = delan_core::TrainConfig::default();
        for shown in [
            format!("[default: {}]", d.epochs),
            format!("[default: {}]", d.lr),
            format!("[default: {}]", d.optimizer),
            format!(
                "[default: {}]",
                delan_core::NetworkConfig::defaults(2).activation
            ),
            // Each option's help is the request's.
            "Units per hidden layer.".to_string(),
            "Constant added to l_d before the diagonal activation".to_string(),
        ] {
            assert!(help.contains(&shown), "{shown} missing from:\n{help}");
        }
    }
}
