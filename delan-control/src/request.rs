//! One online-run request ([`OnlineRequest`]): the robot, the trajectories, the feed-forward
//! model and its learner, the plant, as one serde type with a default for every option.
//! `delan online`'s flags and Python's `delan.online(**options)` both produce it, and
//! [`OnlineRequest::config`] turns it into the run's [`OnlineConfig`] against a catalog, so
//! the command line and Python read the same names, defaults and checks. Where an option is
//! unset (`None`), the robot's own setting holds (its learner, its plant preset).
//!
//! ```
//! use delan_control::request::OnlineRequest;
//! let catalog = delan_control::Catalog::builtin();
//! let req: OnlineRequest = serde_json::from_value(serde_json::json!({
//!     "robot": "two-link", "model": "pd", "iterations": 1, "lr": 3e-3
//! }))?;
//! let cfg = req.config(&catalog)?;
//! assert_eq!((cfg.iterations, cfg.learner.training.lr), (1, 3e-3));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
use crate::config::{
    Clock, FrictionSpec, ModelKind, NoiseSpec, OnlineConfig, PlantConfig, TrajectoryKind,
};
use crate::error::{config_err, Result};
use crate::robots::{Robot, RobotFile};
use crate::runner::OnlineReport;
use crate::Catalog;
use delan_core::request::{text, OptionDoc};
use delan_core::train::optim::OptimizerKind;
use delan_core::{Activation, LossKind};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::PathBuf;

/// An online run as its options: `OnlineRequest::default()` is `delan online` without
/// flags; unknown fields are refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OnlineRequest {
    pub robot: String,
    pub urdf: Option<PathBuf>,
    pub robot_profile: Option<PathBuf>,
    pub trajectories: TrajectoryKind,
    pub train: Option<Vec<String>>,
    pub test: Option<Vec<String>>,
    pub model: ModelKind,
    pub model_config: Option<Value>,
    pub prior: String,
    pub prior_config: Option<Value>,
    pub allow_allocating_feedforward: bool,
    pub iterations: usize,
    pub seed: u64,
    pub clock: Clock,
    pub record: Option<PathBuf>,
    pub force: bool,
    pub data: PathBuf,
    pub duration: f64,
    pub beta: f64,
    pub cosine_duration: f64,
    pub epochs: Option<usize>,
    pub steps_per_trajectory: Option<usize>,
    pub width: Option<usize>,
    pub depth: Option<usize>,
    pub lr: Option<f64>,
    pub loss: Option<LossKind>,
    #[serde(with = "text::option")]
    pub activation: Option<Activation>,
    pub optimizer: Option<OptimizerKind>,
    pub batch: Option<usize>,
    pub weight_decay: Option<f64>,
    pub sample_stride: Option<usize>,
    pub learned_joints: Option<Vec<usize>>,
    pub rne_perturbation: f64,
    pub plant: String,
    pub plant_inertia_perturbation: Option<f64>,
    pub friction_viscous: Option<Vec<f64>>,
    pub friction_coulomb: Option<Vec<f64>>,
    pub noise: Option<Vec<f64>>,
    pub no_realtime_priority: bool,
    pub no_pin: bool,
    /// Not an option: files the caller read settings from (the CLI's `--prior-config @FILE`
    /// and `--model-config @FILE`), inputs of the run that `record` must not replace.
    #[serde(skip)]
    pub read_files: Vec<PathBuf>,
}

impl Default for OnlineRequest {
    /// [`OnlineConfig`]'s `Default`, the robot's learner and the nominal plant.
    fn default() -> Self {
        let d = OnlineConfig::default();
        Self {
            robot: d.robot,
            urdf: None,
            robot_profile: None,
            trajectories: d.trajectories,
            train: None,
            test: None,
            model: d.model,
            model_config: None,
            prior: "energy".into(),
            prior_config: None,
            allow_allocating_feedforward: d.allow_allocating_feedforward,
            iterations: d.iterations,
            seed: d.seed,
            clock: d.clock,
            record: None,
            force: false,
            data: d.data,
            duration: d.character.duration,
            beta: d.cosine_beta,
            cosine_duration: d.cosine_duration,
            epochs: None,
            steps_per_trajectory: None,
            width: None,
            depth: None,
            lr: None,
            loss: None,
            activation: None,
            optimizer: None,
            batch: None,
            weight_decay: None,
            sample_stride: None,
            learned_joints: None,
            rne_perturbation: d.rne_perturbation,
            plant: "nominal".into(),
            plant_inertia_perturbation: None,
            friction_viscous: None,
            friction_coulomb: None,
            noise: None,
            no_realtime_priority: !d.realtime_priority,
            no_pin: !d.realtime_pin,
            read_files: Vec::new(),
        }
    }
}

const fn doc(name: &'static str, help: &'static str) -> OptionDoc {
    OptionDoc { name, help }
}

impl OnlineRequest {
    /// Every option with its help, in the order of the fields (a test checks that each field
    /// has one): `delan online --help` and Python's `help(delan.online)` read them here.
    pub const OPTIONS: &'static [OptionDoc] = &[
        doc("robot", "Robot of the catalog (`delan online --help` lists them)."),
        doc("urdf", "A robot of your own: its URDF (with robot_profile for its gains, learner, cosines and plant presets)."),
        doc("robot_profile", "The JSON profile of the urdf robot: name, gravity, base_link, lock, gains, learner, cosines, plants (each optional)."),
        doc("trajectories", "Trajectory family: characters (dataset) or cosine (thesis 4.1)."),
        doc("train", "Training trajectories (default: a,b,c,d,g,h or cos_0,cos_1)."),
        doc("test", "Test trajectories (default: e,q,v or cos_0@2,cos_1@2; `@k` scales a cosine's velocity)."),
        doc("model", "Feed-forward model: delan, ffnn, rne, pd, or a registered kind (gpr, svr, lwpr, ...)."),
        doc("model_config", "A baseline kind's settings (a JSON object), merged over its defaults."),
        doc("prior", "DeLaN prior: a registered name."),
        doc("prior_config", "The prior's own settings (a JSON object), merged over its defaults and the robot's mass-matrix settings."),
        doc("allow_allocating_feedforward", "Realtime: run a prior without a compiled path (its predictor allocates) anyway."),
        doc("iterations", "Passes over the training trajectories."),
        doc("seed", "Seed of the learner, the plant's perturbation and the noise."),
        doc("clock", "lockstep (deterministic) or realtime (wall-clock pace, asynchronous training)."),
        doc("record", "Record the run to this MCAP file (written beside it and renamed into place at the end)."),
        doc("force", "Replace an existing record file."),
        doc("data", "Character dataset."),
        doc("duration", "Character duration after rescaling, s."),
        doc("beta", "Cosine velocity scale beta at 1x."),
        doc("cosine_duration", "Cosine trajectory length, s."),
        doc("epochs", "Lockstep: epochs per executed training trajectory [robot's learner: 20]."),
        doc("steps_per_trajectory", "Lockstep: about this many gradient steps per executed training trajectory instead of a number of epochs."),
        doc("width", "Hidden units per layer [robot's learner: 64]."),
        doc("depth", "Hidden layers [robot's learner: 2]."),
        doc("lr", "Learning rate [robot's learner: 1e-3 for the two-link arm, 1e-2 for the WAM]."),
        doc("loss", "Training loss: mse or normalized (each joint's squared error over its torque variance) [robot's learner: mse]."),
        doc("activation", "Hidden activation: relu, softplus[:beta], tanh, cos, linear [robot's learner: softplus]."),
        doc("optimizer", "adam, amsgrad or adamw [robot's learner: adam]."),
        doc("batch", "Minibatch size [robot's learner: 256]."),
        doc("weight_decay", "L2 weight decay of the learner [robot's learner: 1e-5]."),
        doc("sample_stride", "Hand every k-th control step to the trainer [robot's learner: 5, i.e. 100 Hz]."),
        doc("learned_joints", "The joints the learner models, 0-based; the others get PD only and must stay still [robot's learner: 0,1,2,3 on the WAM; all elsewhere]."),
        doc("rne_perturbation", "Relative error of the RNE model's masses and inertias (0: the simulated robot's)."),
        doc("plant", "The simulated robot under control: nominal, or one of the robot's plant presets (the WAM's wam-like); the options below override the preset's parts."),
        doc("plant_inertia_perturbation", "Relative standard deviation of the plant's link masses and inertias (seeded by seed)."),
        doc("friction_viscous", "Plant viscous friction per joint, Nm s/rad."),
        doc("friction_coulomb", "Plant Coulomb friction per joint, Nm."),
        doc("noise", "Sensor noise standard deviations q, qd, qdd (rad, rad/s, rad/s^2)."),
        doc("no_realtime_priority", "Realtime: do not ask for SCHED_FIFO for the loop thread nor lock memory (mlockall)."),
        doc("no_pin", "Realtime: do not pin the loop thread to one CPU and the trainer to the others."),
    ];

    /// The request `options` describe, each over the defaults
    /// ([`delan_core::request::from_options`]).
    pub fn from_options(options: &serde_json::Map<String, Value>) -> Result<Self> {
        Ok(delan_core::request::from_options(options, Self::OPTIONS)?)
    }

    /// The experiment configuration this request describes, the robot, prior and model
    /// kind from `catalog`; only the options given override the robot's learner and plant.
    pub fn config(&self, catalog: &Catalog) -> Result<OnlineConfig> {
        let registry = &catalog.registry;
        if self.robot_profile.is_some() && self.urdf.is_none() {
            return config_err("robot_profile describes a urdf robot: give urdf too");
        }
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
        cfg.robot_file = self.urdf.as_ref().map(|urdf| RobotFile {
            urdf: urdf.clone(),
            profile: self.robot_profile.clone(),
        });
        let robot = cfg.resolve_robot(catalog)?;
        cfg.robot.clone_from(&robot.name);
        cfg.learner = robot.learner.clone();
        cfg.character.duration = self.duration;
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
        if let Some(j) = &self.learned_joints {
            // The robot's joint count is checked with the rest of the configuration.
            delan_core::request::check_joints(j, usize::MAX)?;
            l.joints = Some(j.clone());
        }
        if self.prior_config.as_ref().is_some_and(|v| !v.is_object()) {
            return config_err("prior_config must be a JSON object");
        }
        l.prior = robot.prior(registry, &self.prior, self.prior_config.as_ref())?;
        match &cfg.model {
            ModelKind::Baseline(kind) => {
                let kind = registry.model_entry(kind)?.name;
                l.baseline = registry.resolve_model(kind, self.model_config.as_ref())?;
            }
            other if self.model_config.is_some() => {
                return config_err(format!(
                    "model_config sets a baseline kind's settings, not model {other}'s"
                ));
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

    /// The plant: the preset, then the individual options.
    fn plant_config(&self, robot: &Robot) -> Result<PlantConfig> {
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
                stribeck: None,
            });
            plant.friction = Some(FrictionSpec {
                viscous: self.friction_viscous.clone().unwrap_or(base.viscous),
                coulomb: self.friction_coulomb.clone().unwrap_or(base.coulomb),
                stribeck: base.stribeck,
            });
        }
        if let Some(v) = &self.noise {
            let [q_std, qd_std, qdd_std] = v[..] else {
                return config_err(format!(
                    "noise takes three numbers q, qd, qdd, got {}",
                    v.len()
                ));
            };
            plant.noise = Some(NoiseSpec {
                q_std,
                qd_std,
                qdd_std,
            });
        }
        Ok(plant)
    }

    /// Runs the request: its configuration, the input and output files checked before any
    /// work (the character dataset readable, `record` a file delan may write or, with
    /// `force`, replace), then [`crate::run_online`].
    pub fn run(&self, catalog: &Catalog) -> Result<(OnlineConfig, OnlineReport)> {
        self.run_with(catalog, crate::Hooks::default())
    }

    /// [`Self::run`] with `hooks` (a cancel flag for Ctrl-C: [`crate::Hooks::cancel`]).
    pub fn run_with(
        &self,
        catalog: &Catalog,
        mut hooks: crate::Hooks,
    ) -> Result<(OnlineConfig, OnlineReport)> {
        let cfg = self.config(catalog)?;
        if cfg.trajectories == TrajectoryKind::Characters {
            delan_core::io::preflight::check_input_file(&cfg.data)?;
        }
        if let Some(path) = &cfg.record {
            // Every file the run reads is an input the recording must not replace.
            let mut inputs: Vec<&std::path::Path> = Vec::new();
            if cfg.trajectories == TrajectoryKind::Characters {
                inputs.push(&cfg.data);
            }
            inputs.extend(self.urdf.as_deref());
            inputs.extend(self.robot_profile.as_deref());
            inputs.extend(self.read_files.iter().map(PathBuf::as_path));
            // Checked, locked, checked again under the lock (as every checkpoint and
            // dataset writer does); the recorder holds this lock to the end.
            hooks.record_lock = Some(delan_core::io::preflight::lock_output_target(
                path,
                self.force,
                delan_core::io::preflight::TargetKind::File,
                &inputs,
            )?);
        }
        let report = crate::run_online_with(&cfg, catalog, hooks)?;
        Ok((cfg, report))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_field_has_its_help() {
        let (missing, extra) =
            delan_core::request::undocumented::<OnlineRequest>(OnlineRequest::OPTIONS);
        assert!(
            missing.is_empty() && extra.is_empty(),
            "{missing:?} {extra:?}"
        );
    }

    #[test]
    fn no_options_give_the_config_structs_defaults() {
        let catalog = Catalog::builtin();
        let cfg = OnlineRequest::default().config(&catalog).unwrap();
        // The bundled robot's learner, prior and nominal plant, everything else
        // OnlineConfig's Default.
        let mut want = OnlineConfig::default();
        let robot = want.resolve_robot(&catalog).unwrap();
        want.learner = robot.learner.clone();
        want.learner.prior = robot.prior(&catalog.registry, "energy", None).unwrap();
        want.plant = robot.plant("nominal").unwrap();
        assert_eq!(cfg, want);
    }

    #[test]
    fn bad_options_are_named() {
        let opts = |v: Value| OnlineRequest::from_options(v.as_object().unwrap());
        let e = opts(serde_json::json!({"robt": "wam7"}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown option(s) robt"), "{e}");
        let e = opts(serde_json::json!({"clock": "sometimes"}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("clock") && e.contains("sometimes"), "{e}");
        let catalog = Catalog::builtin();
        let e = opts(serde_json::json!({"noise": [0.1]}))
            .unwrap()
            .config(&catalog)
            .unwrap_err()
            .to_string();
        assert!(e.contains("noise takes three numbers"), "{e}");
        let e = opts(serde_json::json!({"model": "pd", "model_config": {}}))
            .unwrap()
            .config(&catalog)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not model pd's"), "{e}");
    }
}
