//! `delan online`: the thesis' online-learning experiment (sections 3.4 and 4.1) on a
//! simulated robot: PD + feed-forward control at 500 Hz (feed-forward at 200 Hz) while a
//! trainer thread learns the inverse dynamics and hot-swaps each new model into the loop.
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use delan_control::Catalog;
use delan_control::{
    Clock, FrictionSpec, ModelKind, NoiseSpec, OnlineConfig, PlantConfig, TrajectoryKind,
};
use delan_core::train::optim::OptimizerKind;
use delan_core::{Activation, LossKind};

#[derive(Args, Debug)]
pub struct OnlineArgs {
    /// Robot of the catalog (`delan online --help` lists them).
    #[arg(long, default_value = "two-link", conflicts_with = "urdf")]
    pub robot: String,
    /// A robot of your own: its URDF (with --robot-profile for its gains, learner, cosines
    /// and plant presets).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// The JSON profile of the --urdf robot: name, gravity, base_link, lock, gains, learner,
    /// cosines, plants (each optional; delan_control::robots::RobotProfile).
    #[arg(long, requires = "urdf")]
    pub robot_profile: Option<PathBuf>,
    /// Trajectory family: characters (dataset) or cosine (thesis 4.1).
    #[arg(long, default_value_t = defaults().trajectories)]
    pub trajectories: TrajectoryKind,
    /// Training trajectories, comma separated (default: a,b,c,d,g,h or cos_0,cos_1).
    #[arg(long, value_delimiter = ',')]
    pub train: Option<Vec<String>>,
    /// Test trajectories (default: e,q,v or cos_0@2,cos_1@2; `@k` scales a cosine's velocity).
    #[arg(long, value_delimiter = ',')]
    pub test: Option<Vec<String>>,
    /// Feed-forward model: delan, ffnn, rne, pd, or a registered kind (gpr, svr, lwpr, ...).
    #[arg(long, default_value_t = defaults().model)]
    pub model: ModelKind,
    /// A baseline kind's settings as a JSON object (or @FILE), merged over its defaults;
    /// the --<kind>-* flags go on top.
    #[arg(long)]
    pub model_config: Option<String>,
    /// The --<kind>-* flags given (filled in by the command line, not a flag itself).
    #[arg(skip)]
    pub baseline_flags: crate::cmd::model_flags::Overrides,
    /// DeLaN prior (the registered names are listed in `delan online --help`).
    #[arg(long, default_value = "energy")]
    pub prior: String,
    /// The prior's own settings as a JSON object (or @FILE), merged over its defaults and the
    /// robot's mass-matrix settings.
    #[arg(long)]
    pub prior_config: Option<String>,
    /// Realtime: run a prior without a compiled path (its predictor allocates) anyway.
    #[arg(long)]
    pub allow_allocating_feedforward: bool,
    /// Passes over the training trajectories.
    #[arg(long, default_value_t = defaults().iterations)]
    pub iterations: usize,
    #[arg(long, default_value_t = defaults().seed)]
    pub seed: u64,
    /// lockstep (deterministic) or realtime (wall-clock pace, asynchronous training).
    #[arg(long, default_value_t = defaults().clock)]
    pub clock: Clock,
    /// Record the run to this MCAP file (written to a temporary file beside it and renamed
    /// into place when the run has finished).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Replace an existing --record file.
    #[arg(long)]
    pub force: bool,
    /// Character dataset.
    #[arg(long, default_value_os_t = defaults().data)]
    pub data: PathBuf,
    /// Character duration after rescaling, s.
    #[arg(long, default_value_t = defaults().character.duration)]
    pub duration: f64,
    /// Cosine velocity scale beta at 1x.
    #[arg(long, default_value_t = defaults().cosine_beta)]
    pub beta: f64,
    /// Cosine trajectory length, s.
    #[arg(long, default_value_t = defaults().cosine_duration)]
    pub cosine_duration: f64,
    /// Lockstep: epochs per executed training trajectory [robot's learner: 20].
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Lockstep: about this many gradient steps per executed training trajectory instead of
    /// a number of epochs.
    #[arg(long)]
    pub steps_per_trajectory: Option<usize>,
    /// Hidden units per layer [robot's learner: 64].
    #[arg(long)]
    pub width: Option<usize>,
    /// Hidden layers [robot's learner: 2].
    #[arg(long)]
    pub depth: Option<usize>,
    /// Learning rate [robot's learner: 1e-3 for the two-link arm, 1e-2 for the WAM].
    #[arg(long)]
    pub lr: Option<f64>,
    /// Training loss: mse or normalized (each joint's squared error over its torque variance,
    /// the public JAX code's loss) [robot's learner: mse].
    #[arg(long)]
    pub loss: Option<LossKind>,
    /// Hidden activation: relu, softplus[:beta], tanh, cos, linear [robot's learner:
    /// softplus].
    #[arg(long)]
    pub activation: Option<Activation>,
    /// adam, amsgrad or adamw [robot's learner: adam].
    #[arg(long)]
    pub optimizer: Option<OptimizerKind>,
    /// Minibatch size [robot's learner: 256].
    #[arg(long)]
    pub batch: Option<usize>,
    /// L2 weight decay of the learner [robot's learner: 1e-5].
    #[arg(long)]
    pub weight_decay: Option<f64>,
    /// Hand every k-th control step to the trainer [robot's learner: 5, i.e. 100 Hz].
    #[arg(long)]
    pub sample_stride: Option<usize>,
    /// The joints the learner models, 0-based and comma separated, or `all`; the others get
    /// PD only and must stay still [robot's learner: 0,1,2,3 on the WAM, whose cosines hold
    /// the wrist still; all elsewhere].
    #[arg(long)]
    pub learned_joints: Option<String>,
    /// Relative error of the RNE model's masses and inertias (0: the simulated robot's).
    #[arg(long, default_value_t = defaults().rne_perturbation)]
    pub rne_perturbation: f64,
    /// The simulated robot under control: nominal (the URDF, frictionless, exact sensors) or
    /// one of the robot's plant presets (the WAM's wam-like: WAM friction and 10 % inertia
    /// perturbation, see robots::wam7::wam_like). The flags below override the preset's parts.
    #[arg(long, default_value = "nominal")]
    pub plant: String,
    /// Relative standard deviation of the plant's link masses and inertias (seeded by --seed).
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
    /// Realtime: do not ask for SCHED_FIFO for the loop thread nor lock memory (mlockall).
    #[arg(long)]
    pub no_realtime_priority: bool,
    /// Realtime: do not pin the loop thread to one CPU and the trainer to the others.
    #[arg(long)]
    pub no_pin: bool,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

impl OnlineArgs {
    /// The experiment configuration these flags describe, the robot, prior and model kind
    /// from `catalog`.
    pub fn config(&self, catalog: &Catalog) -> Result<OnlineConfig> {
        let registry = &catalog.registry;
        let trajectories = self.trajectories;
        let (train, test) = OnlineConfig::default_labels(trajectories);
        let mut cfg = OnlineConfig {
            robot: self.robot.clone(),
            trajectories,
            train: self.train.clone().unwrap_or(train),
            test: self.test.clone().unwrap_or(test),
            model: self.model.clone(),
            iterations: self.iterations,
            seed: self.seed,
            clock: self.clock,
            record: self.record.clone(),
            data: self.data.clone(),
            cosine_beta: self.beta,
            cosine_duration: self.cosine_duration,
            rne_perturbation: self.rne_perturbation,
            ..OnlineConfig::default()
        };
        cfg.robot_file = self
            .urdf
            .as_ref()
            .map(|urdf| delan_control::robots::RobotFile {
                urdf: urdf.clone(),
                profile: self.robot_profile.clone(),
            });
        let robot = cfg.resolve_robot(catalog)?;
        cfg.robot.clone_from(&robot.name);
        cfg.learner = robot.learner.clone();
        cfg.character.duration = self.duration;
        // Only the flags given override the robot's learner.
        let l = &mut cfg.learner;
        if let Some(v) = self.epochs {
            l.epochs_per_trajectory = v;
        }
        if self.steps_per_trajectory.is_some() {
            l.steps_per_trajectory = self.steps_per_trajectory;
        }
        if let Some(v) = self.width {
            l.network.width = v;
        }
        if let Some(v) = self.depth {
            l.network.depth = v;
        }
        if let Some(v) = self.lr {
            l.training.lr = v;
        }
        if let Some(v) = self.batch {
            l.training.batch_size = v;
        }
        if let Some(v) = self.loss {
            l.training.loss = v;
        }
        if let Some(v) = self.activation {
            l.network.activation = v;
        }
        if let Some(v) = self.optimizer {
            l.training.optimizer = v;
        }
        if let Some(v) = self.weight_decay {
            l.training.weight_decay = v;
        }
        if let Some(v) = self.sample_stride {
            l.sample_stride = v;
        }
        if let Some(v) = &self.learned_joints {
            // The robot's joint count is checked with the rest of the configuration.
            l.joints = super::train::parse_joints(v, usize::MAX)?;
        }
        let user = super::train::parse_prior_config(self.prior_config.as_deref())?;
        l.prior = robot.prior(registry, &self.prior, user.as_ref())?;
        match &cfg.model {
            ModelKind::Baseline(kind) => {
                let kind = registry.model_entry(kind)?.name;
                let mc = crate::cmd::model_flags::parse_model_config(self.model_config.as_deref())?;
                l.baseline = crate::cmd::model_flags::resolve(
                    registry,
                    kind,
                    mc.as_ref(),
                    &self.baseline_flags,
                )?;
            }
            other if self.model_config.is_some() || !self.baseline_flags.is_empty() => {
                anyhow::bail!(
                    "--model-config and the --<kind>-* flags set a baseline kind's settings, not --model {other}'s"
                );
            }
            _ => {}
        }
        cfg.realtime_priority = !self.no_realtime_priority;
        cfg.realtime_pin = !self.no_pin;
        cfg.allow_allocating_feedforward = self.allow_allocating_feedforward;
        cfg.plant = self.plant_config(&robot)?;
        cfg.validate(catalog)?;
        Ok(cfg)
    }
}

impl OnlineArgs {
    /// The plant: the preset, then the individual flags.
    fn plant_config(&self, robot: &delan_control::robots::Robot) -> Result<PlantConfig> {
        let mut plant = robot.plant(&self.plant)?;
        if let Some(x) = self.plant_inertia_perturbation {
            plant.inertia_perturbation = x;
        }
        if self.friction_viscous.is_some() || self.friction_coulomb.is_some() {
            let n = self
                .friction_viscous
                .as_ref()
                .or(self.friction_coulomb.as_ref())
                .map_or(0, Vec::len);
            let base = plant.friction.take().unwrap_or(FrictionSpec {
                viscous: vec![0.0; n],
                coulomb: vec![0.0; n],
            });
            plant.friction = Some(FrictionSpec {
                viscous: self.friction_viscous.clone().unwrap_or(base.viscous),
                coulomb: self.friction_coulomb.clone().unwrap_or(base.coulomb),
            });
        }
        if let Some(v) = &self.noise {
            let [q_std, qd_std, qdd_std] = v[..] else {
                anyhow::bail!("--noise takes three numbers q,qd,qdd, got {}", v.len());
            };
            plant.noise = Some(NoiseSpec {
                q_std,
                qd_std,
                qdd_std,
            });
        }
        Ok(plant)
    }
}

/// The run's defaults, stated once: [`OnlineConfig`]'s `Default` (the flags' defaults and
/// `--help` read them from here).
fn defaults() -> OnlineConfig {
    OnlineConfig::default()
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
    let cfg = args.config(catalog)?;
    if cfg.trajectories == TrajectoryKind::Characters {
        delan_core::io::artifact::check_input_file(&cfg.data)?;
    }
    if let Some(path) = &cfg.record {
        delan_core::io::artifact::check_output_target(
            path,
            args.force,
            delan_core::io::artifact::TargetKind::File,
        )?;
    }
    let report = delan_control::run_online(&cfg, catalog).context("online run failed")?;
    Ok((cfg, report))
}

pub fn run(args: OnlineArgs, catalog: &Catalog) -> Result<()> {
    let (cfg, report) = run_report(&args, catalog)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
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
    Ok(())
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
        let help = Cli::command().render_help().to_string();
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
