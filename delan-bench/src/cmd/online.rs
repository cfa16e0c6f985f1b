//! `delan online`: the thesis' online-learning experiment (sections 3.4 and 4.1) on a
//! simulated robot: PD + feed-forward control at 500 Hz (feed-forward at 200 Hz) while a
//! trainer thread learns the inverse dynamics and hot-swaps each new model into the loop.
use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use delan_control::request::OnlineRequest;
use delan_control::Catalog;
use delan_control::{Clock, ModelKind, OnlineConfig, TrajectoryKind};
use delan_core::train::optim::OptimizerKind;
use delan_core::{Activation, LossKind};

// clap prints these doc comments as --help, where <..> and [..] are placeholders and
// options, not HTML or links.
#[allow(
    rustdoc::invalid_html_tags,
    rustdoc::broken_intra_doc_links,
    rustdoc::private_intra_doc_links
)]
#[derive(Args, Debug)]
pub struct OnlineArgs {
    #[arg(long, default_value_t = defaults().robot, conflicts_with = "urdf")]
    pub robot: String,
    /// A robot of your own: its URDF (with --robot-profile for its gains, learner, cosines
    /// and plant presets).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// The JSON profile of the --urdf robot: name, gravity, base_link, lock, gains, learner,
    /// cosines, plants (each optional; delan_control::robots::RobotProfile).
    #[arg(long, requires = "urdf")]
    pub robot_profile: Option<PathBuf>,
    #[arg(long, default_value_t = defaults().trajectories)]
    pub trajectories: TrajectoryKind,
    /// Training trajectories, comma separated (default: a,b,c,d,g,h or cos_0,cos_1).
    #[arg(long, value_delimiter = ',')]
    pub train: Option<Vec<String>>,
    /// Test trajectories (default: e,q,v or cos_0@2,cos_1@2; `@k` scales a cosine's velocity).
    #[arg(long, value_delimiter = ',')]
    pub test: Option<Vec<String>>,
    #[arg(long, default_value_t = defaults().model)]
    pub model: ModelKind,
    /// A baseline kind's settings as a JSON object (or @FILE), merged over its defaults;
    /// the --<kind>-* flags go on top.
    #[arg(long)]
    pub model_config: Option<String>,
    #[arg(skip)]
    pub baseline_flags: crate::cmd::model_flags::Overrides,
    #[arg(long, default_value_t = defaults().prior)]
    pub prior: String,
    /// The prior's own settings as a JSON object (or @FILE), merged over its defaults and the
    /// robot's mass-matrix settings.
    #[arg(long)]
    pub prior_config: Option<String>,
    #[arg(long)]
    pub allow_allocating_feedforward: bool,
    #[arg(long, default_value_t = defaults().iterations)]
    pub iterations: usize,
    #[arg(long, default_value_t = defaults().seed)]
    pub seed: u64,
    #[arg(long, default_value_t = defaults().clock)]
    pub clock: Clock,
    #[arg(long)]
    pub record: Option<PathBuf>,
    #[arg(long)]
    pub force: bool,
    #[arg(long, default_value_os_t = defaults().data)]
    pub data: PathBuf,
    #[arg(long, default_value_t = defaults().duration)]
    pub duration: f64,
    #[arg(long, default_value_t = defaults().beta)]
    pub beta: f64,
    #[arg(long, default_value_t = defaults().cosine_duration)]
    pub cosine_duration: f64,
    #[arg(long)]
    pub epochs: Option<usize>,
    #[arg(long)]
    pub steps_per_trajectory: Option<usize>,
    #[arg(long)]
    pub width: Option<usize>,
    #[arg(long)]
    pub depth: Option<usize>,
    #[arg(long)]
    pub lr: Option<f64>,
    #[arg(long)]
    pub loss: Option<LossKind>,
    #[arg(long)]
    pub activation: Option<Activation>,
    #[arg(long)]
    pub optimizer: Option<OptimizerKind>,
    #[arg(long)]
    pub batch: Option<usize>,
    #[arg(long)]
    pub weight_decay: Option<f64>,
    #[arg(long)]
    pub sample_stride: Option<usize>,
    /// The joints the learner models, 0-based and comma separated, or `all`; the others get
    /// PD only and must stay still [robot's learner: 0,1,2,3 on the WAM, whose cosines hold
    /// the wrist still; all elsewhere].
    #[arg(long)]
    pub learned_joints: Option<String>,
    #[arg(long, default_value_t = defaults().rne_perturbation)]
    pub rne_perturbation: f64,
    #[arg(long, default_value_t = defaults().plant)]
    pub plant: String,
    #[arg(long)]
    pub plant_inertia_perturbation: Option<f64>,
    /// Plant viscous friction per joint, Nm s/rad (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub friction_viscous: Option<Vec<f64>>,
    /// Plant Coulomb friction per joint, Nm (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub friction_coulomb: Option<Vec<f64>>,
    /// Sensor noise standard deviations q,qd,qdd (rad, rad/s, rad/s^2).
    #[arg(long, value_delimiter = ',')]
    pub noise: Option<Vec<f64>>,
    #[arg(long)]
    pub no_realtime_priority: bool,
    #[arg(long)]
    pub no_pin: bool,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

impl OnlineArgs {
    /// The request these flags describe: `--model-config` (or `@FILE`) with the
    /// `--<kind>-*` flags over it, `--prior-config` read, `--learned-joints` parsed.
    pub fn request(&self) -> Result<OnlineRequest> {
        let mc = crate::cmd::model_flags::parse_model_config(self.model_config.as_deref())?;
        // As for `delan train`: another kind's flags are refused here, a model_config for a
        // model that takes none by the request.
        let model_config =
            crate::cmd::model_flags::merged(self.model.name(), mc, &self.baseline_flags)?;
        Ok(OnlineRequest {
            robot: self.robot.clone(),
            urdf: self.urdf.clone(),
            robot_profile: self.robot_profile.clone(),
            trajectories: self.trajectories,
            train: self.train.clone(),
            test: self.test.clone(),
            model: self.model.clone(),
            model_config,
            prior: self.prior.clone(),
            prior_config: super::train::parse_prior_config(self.prior_config.as_deref())?,
            allow_allocating_feedforward: self.allow_allocating_feedforward,
            iterations: self.iterations,
            seed: self.seed,
            clock: self.clock,
            record: self.record.clone(),
            force: self.force,
            data: self.data.clone(),
            duration: self.duration,
            beta: self.beta,
            cosine_duration: self.cosine_duration,
            epochs: self.epochs,
            steps_per_trajectory: self.steps_per_trajectory,
            width: self.width,
            depth: self.depth,
            lr: self.lr,
            loss: self.loss,
            activation: self.activation,
            optimizer: self.optimizer,
            batch: self.batch,
            weight_decay: self.weight_decay,
            sample_stride: self.sample_stride,
            learned_joints: self
                .learned_joints
                .as_deref()
                .map(|s| super::train::parse_joints(s, usize::MAX))
                .transpose()?
                .flatten(),
            rne_perturbation: self.rne_perturbation,
            plant: self.plant.clone(),
            plant_inertia_perturbation: self.plant_inertia_perturbation,
            friction_viscous: self.friction_viscous.clone(),
            friction_coulomb: self.friction_coulomb.clone(),
            noise: self.noise.clone(),
            no_realtime_priority: self.no_realtime_priority,
            no_pin: self.no_pin,
            // Settings read from @FILE are inputs: --record must not replace them.
            read_files: [&self.prior_config, &self.model_config]
                .into_iter()
                .flatten()
                .filter_map(|a| a.strip_prefix('@'))
                .map(std::path::PathBuf::from)
                .collect(),
        })
    }

    /// The experiment configuration these flags describe, the robot, prior and model kind
    /// from `catalog` ([`OnlineRequest::config`]).
    pub fn config(&self, catalog: &Catalog) -> Result<OnlineConfig> {
        Ok(self.request()?.config(catalog)?)
    }
}

/// `cmd` with the help of every [`OnlineRequest`] option from [`OnlineRequest::OPTIONS`].
pub fn with_option_help(cmd: clap::Command) -> clap::Command {
    super::with_option_help(cmd, OnlineRequest::OPTIONS)
}

/// The run's defaults, stated once: [`OnlineRequest`]'s `Default` (the flags' defaults and
/// `--help` read them from here).
fn defaults() -> OnlineRequest {
    OnlineRequest::default()
}

/// `--robot`'s help: the catalog's robots.
pub fn robot_help(catalog: &Catalog) -> String {
    format!(
        "Robot: {} (a robot of your own: --urdf, or one registered in the catalog)",
        catalog.robot_names()
    )
}

/// The online run `args` describe, without printing: its configuration and its report
/// (`delan online --json` prints the report).
pub fn run_report(
    args: &OnlineArgs,
    catalog: &Catalog,
) -> Result<(OnlineConfig, delan_control::OnlineReport)> {
    // The request's errors name what failed (a setting, a file, the run); no wrapper.
    Ok(args.request()?.run(catalog)?)
}

/// Whether a finished run did what it was asked, after its report is printed: a learned
/// model whose every training attempt failed (none was swapped in), or a tracking error
/// that is not finite (the arm diverged), makes the command fail (issue 32, defect 17),
/// so a script does not take such a run for a result.
fn outcome(cfg: &OnlineConfig, report: &delan_control::OnlineReport) -> Result<()> {
    let failures = &report.trainer_failures;
    if cfg.model.is_learned() && !failures.is_empty() && report.model_swaps == 0 {
        anyhow::bail!(
            "every training attempt failed ({} failures, no model swapped in); the first: {}",
            failures.len(),
            failures[0]
        );
    }
    for (name, phase) in [("train", &report.train), ("test", &report.test)] {
        if !phase.tracking_error.is_finite() {
            anyhow::bail!(
                "the {name} tracking error is {} (the arm diverged)",
                phase.tracking_error
            );
        }
    }
    Ok(())
}

pub fn run(args: OnlineArgs, catalog: &Catalog) -> Result<()> {
    let (cfg, report) = run_report(&args, catalog)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return outcome(&cfg, &report);
    }
    let passes = if cfg.model.is_learned() {
        cfg.iterations
    } else {
        1
    };
    println!(
        "{} on {} ({:?} clock), {passes} pass(es) over {} training trajectories",
        args.model,
        cfg.robot,
        cfg.clock,
        cfg.train.len()
    );
    for (name, phase) in [("train", &report.train), ("test", &report.test)] {
        for (label, e) in &phase.per_trajectory {
            println!("  {name:5} {label:10} tracking error {e:.4e}");
        }
        println!(
            "  {name:5} mean       tracking error {:.4e}",
            phase.tracking_error
        );
    }
    println!(
        "  model swaps {}, snapshots {}, trainer failures {}, deadline misses {}, \
         control overruns {}",
        report.model_swaps,
        report.snapshots_published,
        report.trainer_failures.len(),
        report.realtime.deadline_misses,
        report.realtime.control_overruns
    );
    println!(
        "  {:.1} simulated s in {:.1} wall s: {:.1} sim s / wall s ({:.1} for the loop alone)",
        report.sim_seconds,
        report.wall_seconds,
        report.realtime.sim_seconds_per_wall_second,
        report.realtime.loop_sim_seconds_per_wall_second
    );
    let l = &report.realtime.latency;
    let line = |name: &str, s: &delan_control::metrics::LatencyStats| {
        if s.count > 0 {
            println!(
                "  {name:13} p50 {:.1} us, p90 {:.1}, p99 {:.1}, p99.9 {:.1}, max {:.1} ({} samples)",
                s.p50_us, s.p90_us, s.p99_us, s.p999_us, s.max_us, s.count
            );
        }
    };
    line("control step", &l.control_step);
    line("feed-forward", &l.feedforward);
    line("wake lateness", &l.wake);
    if cfg.clock == Clock::Realtime {
        let u = &report.realtime.loop_usage;
        println!(
            "  SCHED_FIFO {}, memory locked {}, loop CPU {:?}; loop thread: {} page faults, {} \
             preemptions; hypervisor steal {:.2} s (loop CPU {:?} s)",
            report.realtime.realtime_priority,
            report.realtime.memory_locked,
            report.realtime.loop_cpu,
            u.minor_faults + u.major_faults,
            u.involuntary_switches,
            report.realtime.steal_seconds,
            report.realtime.loop_cpu_steal_seconds
        );
        for o in &report.realtime.overruns {
            println!(
                "  overrun: execution {} ({}) step {}: woke {:.1} us late, computed {:.1} us",
                o.execution, o.label, o.step, o.wake_us, o.step_us
            );
        }
    }
    if let Some(path) = &cfg.record {
        println!("  recorded to {}", path.display());
    }
    outcome(&cfg, &report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{CommandFactory, Parser};

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: OnlineArgs,
    }

    #[test]
    fn no_flags_give_the_config_structs_defaults() {
        let catalog = Catalog::builtin();
        let registry = &catalog.registry;
        let cfg = Cli::parse_from(["online"]).args.config(&catalog).unwrap();
        // The bundled robot's learner, prior and nominal plant, everything else
        // OnlineConfig's Default.
        let mut want = OnlineConfig::default();
        let robot = want.resolve_robot(&catalog).unwrap();
        want.learner = robot.learner.clone();
        want.learner.prior = robot.prior(registry, "energy", None).unwrap();
        want.plant = robot.plant("nominal").unwrap();
        assert_eq!(cfg, want);
    }

    #[test]
    fn help_shows_the_defaults_of_the_struct_and_refuses_unknown_choices() {
        let help = with_option_help(Cli::command()).render_help().to_string();
        let d = OnlineConfig::default();
        for shown in [
            format!("[default: {}]", d.iterations),
            format!("[default: {}]", d.cosine_duration),
            format!("[default: {}]", d.clock),
            format!("[default: {}]", d.trajectories),
        ] {
            assert!(help.contains(&shown), "{shown} missing from:\n{help}");
        }
        let e = Cli::try_parse_from(["online", "--clock", "sometimes"])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("unknown clock 'sometimes'"), "{e}");
    }
}
