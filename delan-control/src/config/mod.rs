//! Configuration of an online experiment: robot, gains, rates, trajectories, feed-forward
//! model, learner and clock. Serde-serialisable so runs are reproducible from JSON.
mod checks;

use crate::error::{config_err, Result};
use crate::trajectory::CharacterSpec;
use delan_core::train::optim::OptimizerKind;
use delan_core::train::TrainConfig;
use delan_core::{
    Activation, Features, LossKind, MassMatrixConfig, ModelName, NetworkConfig, PriorConfig,
};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::path::PathBuf;
use std::str::FromStr;

/// PD gains of tau = Kp (q_d - q) + Kd (qd_d - qd) + tau_ff, one entry per joint.
/// Unknown fields (`ki`) are errors: a gain that is ignored is worse than a refused one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    pub kp: Vec<f64>,
    pub kd: Vec<f64>,
}

impl Gains {
    /// Lengths must equal `n` and values be finite and non-negative.
    pub fn validate(&self, n: usize) -> Result<()> {
        if self.kp.len() != n || self.kd.len() != n {
            return config_err(format!(
                "gains have {} / {} entries, the robot {n} joints",
                self.kp.len(),
                self.kd.len()
            ));
        }
        if self
            .kp
            .iter()
            .chain(&self.kd)
            .any(|g| !(g.is_finite() && *g >= 0.0))
        {
            return config_err("gains must be finite and non-negative");
        }
        Ok(())
    }
}

fn yes() -> bool {
    true
}

/// How time passes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// Deterministic: the simulation runs as fast as it can and the trainer runs a fixed
    /// number of epochs after each executed training trajectory before the next one starts.
    Lockstep,
    /// The loop keeps wall-clock pace (500 Hz) and training runs truly asynchronously.
    Realtime,
}

impl FromStr for Clock {
    type Err = crate::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "lockstep" => Ok(Self::Lockstep),
            "realtime" | "real-time" => Ok(Self::Realtime),
            other => config_err(format!("unknown clock '{other}' (lockstep, realtime)")),
        }
    }
}

impl std::fmt::Display for Clock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Lockstep => "lockstep",
            Self::Realtime => "realtime",
        })
    }
}

/// The feed-forward model tau_ff = f^-1(q_d, qd_d, qdd_d). Written as its name in
/// configurations and reports (`pd`, `rne`, `delan`, `ffnn`, or a registered baseline kind).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum ModelKind {
    /// No feed-forward: PD only.
    Pd,
    /// Analytical RNE of the simulated robot (parameters perturbed by
    /// [`OnlineConfig::rne_perturbation`]).
    Rne,
    /// DeLaN learned online.
    Delan,
    /// The FF-NN baseline learned online.
    Ffnn,
    /// A registered model kind (`gpr`, `svr`, `lwpr`, `rne-residual`, ...) in its online
    /// form; the name is checked against the registry when the run starts.
    Baseline(String),
}

impl ModelKind {
    /// True for the models trained online.
    pub fn is_learned(&self) -> bool {
        matches!(self, Self::Delan | Self::Ffnn | Self::Baseline(_))
    }

    /// The trained model's name ([`ModelName`]); `None` for PD and RNE, which are fixed.
    pub fn learned(&self) -> Option<ModelName> {
        match self {
            Self::Pd | Self::Rne => None,
            Self::Delan => Some(ModelName::Delan),
            Self::Ffnn => Some(ModelName::Ffnn),
            Self::Baseline(k) => Some(ModelName::Kind(k.clone())),
        }
    }

    /// The name it is written as.
    pub fn name(&self) -> &str {
        match self {
            Self::Pd => "pd",
            Self::Rne => "rne",
            Self::Delan => "delan",
            Self::Ffnn => "ffnn",
            Self::Baseline(k) => k,
        }
    }
}

impl std::fmt::Display for ModelKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl From<ModelName> for ModelKind {
    fn from(m: ModelName) -> Self {
        match m {
            ModelName::Delan => Self::Delan,
            ModelName::Ffnn => Self::Ffnn,
            ModelName::Kind(k) => Self::Baseline(k),
        }
    }
}

impl From<ModelKind> for String {
    fn from(k: ModelKind) -> String {
        k.name().to_string()
    }
}

impl TryFrom<String> for ModelKind {
    type Error = crate::Error;
    fn try_from(s: String) -> Result<Self> {
        s.parse()
    }
}

impl FromStr for ModelKind {
    type Err = crate::Error;
    fn from_str(s: &str) -> Result<Self> {
        let key = s.trim().to_ascii_lowercase();
        match key.as_str() {
            "pd" | "none" => Ok(Self::Pd),
            "rne" | "analytic" | "analytical" => Ok(Self::Rne),
            "" => config_err("empty model name (delan, ffnn, rne, pd, or a registered kind)"),
            k if k.contains(char::is_whitespace) => {
                config_err(format!("model name '{k}' contains spaces"))
            }
            // The trained models are delan-core's names.
            _ => Ok(key.parse::<ModelName>()?.into()),
        }
    }
}

/// Which family the trajectory labels name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrajectoryKind {
    /// Characters of the dataset (labels a, b, ...).
    Characters,
    /// Thesis cosines (labels cos_0, cos_1, optionally `cos_0@2` for twice the velocity
    /// scale).
    Cosine,
}

impl FromStr for TrajectoryKind {
    type Err = crate::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "characters" | "character" | "chars" => Ok(Self::Characters),
            "cosine" | "cosines" | "cos" => Ok(Self::Cosine),
            other => config_err(format!(
                "unknown trajectories '{other}' (characters, cosine)"
            )),
        }
    }
}

impl std::fmt::Display for TrajectoryKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Characters => "characters",
            Self::Cosine => "cosine",
        })
    }
}

/// The online learner's network: its sizes, hidden activation and (DeLaN's) trunk input. The
/// number of joints is not here: it is the robot's, or [`LearnerConfig::joints`]'.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LearnerNetwork {
    /// Units per hidden layer.
    pub width: usize,
    /// Number of hidden layers.
    pub depth: usize,
    /// Hidden activation.
    pub activation: Activation,
    /// DeLaN's trunk input.
    pub features: Features,
}

impl Default for LearnerNetwork {
    /// Two hidden layers of 64 SoftPlus units on raw q ([`NetworkConfig::defaults`]).
    fn default() -> Self {
        let d = NetworkConfig::defaults(2);
        Self {
            width: d.width,
            depth: d.depth,
            activation: d.activation,
            features: Features::Raw,
        }
    }
}

impl LearnerNetwork {
    /// The network of an `n_dof`-joint model of these sizes, checked.
    pub fn network_config(&self, n_dof: usize) -> delan_core::Result<NetworkConfig> {
        NetworkConfig::new(n_dof, self.width, self.depth, self.activation)
    }
}

/// The online learner's optimisation: each online epoch is one pass of the trainer with
/// these settings ([`LearnerTraining::train_config`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LearnerTraining {
    /// Step size of the optimiser.
    pub lr: f64,
    /// Coupled L2 weight decay (thesis eq. 3.10).
    pub weight_decay: f64,
    /// Samples per minibatch.
    pub batch_size: usize,
    /// Training loss: plain MSE, or MSE normalised by each joint's torque variance.
    pub loss: LossKind,
    /// Adam (thesis eq. 3.10, coupled L2 decay), AMSGrad or AdamW.
    pub optimizer: OptimizerKind,
}

impl Default for LearnerTraining {
    /// A larger rate and smaller batches than offline training ([`TrainConfig::default`]):
    /// the online set starts with one trajectory and each trajectory gets a few epochs.
    fn default() -> Self {
        Self {
            lr: 1e-3,
            weight_decay: TrainConfig::default().weight_decay,
            batch_size: 256,
            loss: LossKind::Mse,
            optimizer: TrainConfig::default().optimizer,
        }
    }
}

impl LearnerTraining {
    /// The trainer's settings of one online epoch, seeded by `seed`; the partial last batch
    /// is kept (online sets are small at first, and dropping it would skip them).
    pub fn train_config(&self, seed: u64) -> TrainConfig {
        TrainConfig {
            epochs: 1,
            batch_size: self.batch_size,
            lr: self.lr,
            weight_decay: self.weight_decay,
            optimizer: self.optimizer,
            loss: self.loss,
            drop_last: false,
            seed,
            ..TrainConfig::default()
        }
    }
}

/// The online learner: its network, its optimisation, DeLaN's prior, and how the online
/// loop feeds it. The network and training parts are flattened, so a learner reads and
/// writes as one flat table (`width`, `lr`, ... beside `prior`). Fields not given keep
/// [`LearnerConfig::default`]; unknown fields (`widht`) are errors naming them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "LearnerFields")]
pub struct LearnerConfig {
    #[serde(flatten)]
    pub network: LearnerNetwork,
    #[serde(flatten)]
    pub training: LearnerTraining,
    /// Lockstep: epochs trained after each executed training trajectory.
    pub epochs_per_trajectory: usize,
    /// Lockstep: instead of a fixed number of epochs, about this many gradient steps after
    /// each executed training trajectory, whatever the number of samples so far. A trainer
    /// running beside the robot gets a fixed time per trajectory, not a fixed number of
    /// passes, so this is the closer stand-in for the realtime clock.
    pub steps_per_trajectory: Option<usize>,
    /// f64 training (else f32).
    pub f64: bool,
    /// Hand every k-th control step to the trainer (1: all). 500 Hz samples are highly
    /// redundant; the default 5 (100 Hz, still four times the dataset's 25 Hz) trains about
    /// as well for a fifth of the cost.
    pub sample_stride: usize,
    /// DeLaN's prior: a registry name and its settings (the mass-matrix parametrisation
    /// among them).
    pub prior: PriorConfig,
    /// A baseline kind's settings, merged over the kind's defaults (`null`: the defaults).
    pub baseline: serde_json::Value,
    /// The joints the learner models, 0-based and increasing (`None`: all). The model sees
    /// and predicts only these joints' q, qd, qdd and tau; the others get no feed-forward
    /// and are held by the PD controller alone. With the other joints held still (the
    /// thesis' WAM cosines keep the wrist still, sec. 4.1), the moving joints form a smaller
    /// rigid-body system with the still links as payload, so the Lagrangian prior holds for
    /// them; asking one model to produce the still joints' ~1e-3 Nm holding torques as
    /// q-derivatives of energies the shoulder dominates is what made DeLaN's wrist drift.
    /// A run refuses a trajectory that moves a joint outside this set.
    pub joints: Option<Vec<usize>>,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            network: LearnerNetwork::default(),
            training: LearnerTraining::default(),
            epochs_per_trajectory: 20,
            steps_per_trajectory: None,
            f64: false,
            sample_stride: 5,
            prior: PriorConfig::energy(MassMatrixConfig::default()),
            baseline: serde_json::Value::Null,
            joints: None,
        }
    }
}

/// [`LearnerConfig`] as it is read: the same fields, flat. serde's `deny_unknown_fields`
/// does nothing on a struct with `#[serde(flatten)]` fields (the flattened parts take what
/// they know and the rest is dropped), so reading goes through this flat twin, which can
/// refuse unknown fields. Writing stays flattened, giving the same flat table; a field
/// added to [`LearnerNetwork`] or [`LearnerTraining`] must be added here too, or reading
/// back what was written fails (the round-trip tests catch it).
#[derive(Deserialize)]
#[serde(default, deny_unknown_fields)]
struct LearnerFields {
    width: usize,
    depth: usize,
    activation: Activation,
    features: Features,
    lr: f64,
    weight_decay: f64,
    batch_size: usize,
    loss: LossKind,
    optimizer: OptimizerKind,
    epochs_per_trajectory: usize,
    steps_per_trajectory: Option<usize>,
    f64: bool,
    sample_stride: usize,
    prior: PriorConfig,
    baseline: serde_json::Value,
    joints: Option<Vec<usize>>,
}

impl Default for LearnerFields {
    /// [`LearnerConfig::default`], flat.
    fn default() -> Self {
        let LearnerConfig {
            network: n,
            training: t,
            epochs_per_trajectory,
            steps_per_trajectory,
            f64,
            sample_stride,
            prior,
            baseline,
            joints,
        } = LearnerConfig::default();
        Self {
            width: n.width,
            depth: n.depth,
            activation: n.activation,
            features: n.features,
            lr: t.lr,
            weight_decay: t.weight_decay,
            batch_size: t.batch_size,
            loss: t.loss,
            optimizer: t.optimizer,
            epochs_per_trajectory,
            steps_per_trajectory,
            f64,
            sample_stride,
            prior,
            baseline,
            joints,
        }
    }
}

impl From<LearnerFields> for LearnerConfig {
    fn from(f: LearnerFields) -> Self {
        Self {
            network: LearnerNetwork {
                width: f.width,
                depth: f.depth,
                activation: f.activation,
                features: f.features,
            },
            training: LearnerTraining {
                lr: f.lr,
                weight_decay: f.weight_decay,
                batch_size: f.batch_size,
                loss: f.loss,
                optimizer: f.optimizer,
            },
            epochs_per_trajectory: f.epochs_per_trajectory,
            steps_per_trajectory: f.steps_per_trajectory,
            f64: f.f64,
            sample_stride: f.sample_stride,
            prior: f.prior,
            baseline: f.baseline,
            joints: f.joints,
        }
    }
}

impl LearnerConfig {
    /// The trainer's settings of one online epoch ([`LearnerTraining::train_config`]).
    pub fn train_config(&self, seed: u64) -> TrainConfig {
        self.training.train_config(seed)
    }

    /// The joints the learner models on a robot with `n` joints: [`LearnerConfig::joints`],
    /// or all of them.
    pub fn learned_joints(&self, n: usize) -> Vec<usize> {
        self.joints.clone().unwrap_or_else(|| (0..n).collect())
    }

    /// Checks [`LearnerConfig::joints`] against a robot with `n` joints: not empty, each
    /// index below `n`, strictly increasing.
    pub fn validate_joints(&self, n: usize) -> Result<()> {
        let Some(j) = &self.joints else {
            return Ok(());
        };
        if j.is_empty() {
            return config_err("learner.joints is empty: the learner must model a joint");
        }
        if let Some(&bad) = j.iter().find(|&&i| i >= n) {
            return config_err(format!(
                "learner.joints names joint {bad}, the robot has joints 0..{n}"
            ));
        }
        if let Some(w) = j.windows(2).find(|w| w[0] >= w[1]) {
            return config_err(format!(
                "learner.joints must be strictly increasing, got {} before {}",
                w[0], w[1]
            ));
        }
        Ok(())
    }

    /// Lockstep epochs after a training trajectory when `samples` have been collected.
    pub fn lockstep_epochs(&self, samples: usize) -> usize {
        match self.steps_per_trajectory {
            Some(steps) => {
                let per_epoch = samples.div_ceil(self.training.batch_size.max(1)).max(1);
                steps.div_ceil(per_epoch).max(1)
            }
            None => self.epochs_per_trajectory,
        }
    }
}

/// The simulated robot that is controlled (the "real" plant), as opposed to the models.
/// Unknown fields are errors naming them (here and in [`FrictionSpec`], [`NoiseSpec`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// Relative standard deviation of the plant's link masses and rotational inertias,
    /// seeded by the run seed; 0 = the nominal URDF. The RNE feed-forward keeps using the
    /// nominal URDF (plus its own `rne_perturbation`), so with this > 0 the engineered model
    /// is imperfect.
    ///
    /// Each link's mass and its inertia tensor about the centre of mass get one common factor
    /// 1 + sigma N(0, 1), clamped to [0.2, 5] (as [`crate::feedforward::Rne::perturbed`]), so
    /// every perturbed inertia stays positive definite and satisfies the triangle inequality.
    /// The factors come from the run seed's ChaCha stream [`PLANT_INERTIA_STREAM`], the RNE
    /// model's from stream 0, so the two perturbations are independent.
    pub inertia_perturbation: f64,
    /// Joint friction of the plant (viscous Nm s/rad and Coulomb Nm per joint); None = frictionless.
    pub friction: Option<FrictionSpec>,
    /// Sensor noise on measured q, qd, qdd (standard deviations); None = exact sensors.
    ///
    /// The noise corrupts what the loop records and the learner trains on (and so the
    /// tracking error, which is computed from the measured positions); the PD feedback reads
    /// the simulator's true state.
    pub noise: Option<NoiseSpec>,
}

/// Per-joint friction of the plant,
/// `tau_f = viscous qd + (coulomb + s exp(-(qd / v_s)^2)) tanh(qd / 0.01 rad/s)` with the
/// Stribeck term `s`, `v_s` optional ([`delan_sim::Friction`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionSpec {
    /// Viscous coefficients, Nm s/rad, one per joint.
    pub viscous: Vec<f64>,
    /// Coulomb levels, Nm, one per joint.
    pub coulomb: Vec<f64>,
    /// Stribeck friction: static friction above the Coulomb level near rest. Absent: none
    /// (and absent from what a plant without it writes, so older results read the same).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stribeck: Option<StribeckSpec>,
}

/// The Stribeck term of a plant's friction ([`delan_sim::Stribeck`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StribeckSpec {
    /// Excess static friction `s`, Nm, one per joint (static level coulomb + s).
    pub levels: Vec<f64>,
    /// Stribeck velocity `v_s` > 0, rad/s: the excess decays as exp(-(qd / v_s)^2).
    pub velocity: f64,
}

impl FrictionSpec {
    /// The simulator's friction of the joints `joints` (indices into this spec's vectors,
    /// in the simulated model's order), with the default smoothing velocity.
    ///
    /// # Panics
    /// If an index is out of range (the spec was validated for fewer joints).
    pub fn simulator(&self, joints: &[usize]) -> delan_sim::Friction {
        let pick = |v: &[f64]| joints.iter().map(|&i| v[i]).collect::<Vec<f64>>();
        delan_sim::Friction {
            viscous: pick(&self.viscous),
            coulomb: pick(&self.coulomb),
            velocity_eps: delan_sim::friction::DEFAULT_VELOCITY_EPS,
            stribeck: self.stribeck.as_ref().map(|s| delan_sim::Stribeck {
                levels: pick(&s.levels),
                velocity: s.velocity,
            }),
        }
    }
}

/// Standard deviations of zero-mean Gaussian noise on the measured q (rad), qd (rad/s) and
/// qdd (rad/s^2), seeded by the run seed (ChaCha stream [`PLANT_NOISE_STREAM`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseSpec {
    pub q_std: f64,
    pub qd_std: f64,
    pub qdd_std: f64,
}

/// ChaCha stream of the run seed that perturbs the plant's inertias (the RNE model uses 0).
pub const PLANT_INERTIA_STREAM: u64 = 1;
/// ChaCha stream of the run seed that seeds the sensor noise.
pub const PLANT_NOISE_STREAM: u64 = 2;

impl PlantConfig {
    /// Whether this is the nominal, frictionless, exactly measured plant.
    pub fn is_nominal(&self) -> bool {
        self.inertia_perturbation == 0.0 && self.friction.is_none() && self.noise.is_none()
    }

    /// Rejects a plant no run can simulate: non-finite or negative numbers, and friction
    /// whose lengths differ from the robot's `n` joints. Messages name the field.
    pub fn validate(&self, n: usize) -> Result<()> {
        let check = |what: &str, v: f64| -> Result<()> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                config_err(format!("{what} = {v} must be finite and non-negative"))
            }
        };
        check("plant.inertia_perturbation", self.inertia_perturbation)?;
        if let Some(f) = &self.friction {
            for (name, v) in [("viscous", &f.viscous), ("coulomb", &f.coulomb)] {
                if v.len() != n {
                    return config_err(format!(
                        "plant.friction.{name} has {} entries, the robot has {n} joints",
                        v.len()
                    ));
                }
                for (i, x) in v.iter().enumerate() {
                    check(&format!("plant.friction.{name}[{i}]"), *x)?;
                }
            }
            if let Some(st) = &f.stribeck {
                if st.levels.len() != n {
                    return config_err(format!(
                        "plant.friction.stribeck.levels has {} entries, the robot has {n} joints",
                        st.levels.len()
                    ));
                }
                for (i, x) in st.levels.iter().enumerate() {
                    check(&format!("plant.friction.stribeck.levels[{i}]"), *x)?;
                }
                if !(st.velocity.is_finite() && st.velocity > 0.0) {
                    return config_err(format!(
                        "plant.friction.stribeck.velocity = {} must be finite and positive",
                        st.velocity
                    ));
                }
            }
        }
        if let Some(s) = &self.noise {
            check("plant.noise.q_std", s.q_std)?;
            check("plant.noise.qd_std", s.qd_std)?;
            check("plant.noise.qdd_std", s.qdd_std)?;
        }
        Ok(())
    }
}

/// An online experiment (thesis 4.1): execute the training trajectories `iterations` times
/// while learning, then the test (and the training) trajectories with training stopped.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OnlineConfig {
    /// Robot name: a robot of the run's [`crate::Catalog`], or the name of the robot
    /// of [`OnlineConfig::robot_file`].
    pub robot: String,
    pub trajectories: TrajectoryKind,
    pub train: Vec<String>,
    pub test: Vec<String>,
    pub model: ModelKind,
    /// Passes over the training trajectories.
    pub iterations: usize,
    pub seed: u64,
    pub clock: Clock,
    /// Write an MCAP recording here.
    pub record: Option<PathBuf>,
    /// Control (torque) rate, Hz.
    pub control_hz: f64,
    /// Desired-state and feed-forward refresh rate, Hz; also the feed-forward deadline 1/f.
    pub feedforward_hz: f64,
    /// None: the robot's ([`crate::robots::Robot::gains`]).
    pub gains: Option<Gains>,
    pub learner: LearnerConfig,
    pub character: CharacterSpec,
    /// The character dataset (.npz).
    pub data: PathBuf,
    /// Cosine velocity scale beta at "1x". The thesis does not state it; with beta = 1 the
    /// 2-dof arm's second joint would reach 50 rad/s, so 1x is taken as beta = 0.1.
    pub cosine_beta: f64,
    /// Cosine trajectory length, s.
    pub cosine_duration: f64,
    /// Relative standard deviation of the RNE model's masses and inertias (0: exact).
    pub rne_perturbation: f64,
    /// Check the feed-forward deadline also in lockstep (wall-clock dependent, so off by
    /// default to keep lockstep runs deterministic).
    pub lockstep_deadline: bool,
    /// Realtime: run the loop thread under SCHED_FIFO and lock the process's memory
    /// (mlockall) where permitted.
    pub realtime_priority: bool,
    /// Realtime with two or more CPUs: pin the loop thread to the last allowed CPU and the
    /// trainer to the others.
    #[serde(default = "yes")]
    pub realtime_pin: bool,
    /// The simulated robot under control (default: the nominal URDF, frictionless, exact
    /// sensors). Configs written before it existed parse with the default.
    #[serde(default)]
    pub plant: PlantConfig,
    /// Realtime: run a learned model whose predictor allocates (a prior without a compiled
    /// path) anyway; its feed-forward calls may then miss their deadline.
    #[serde(default)]
    pub allow_allocating_feedforward: bool,
    /// A robot of your own (a URDF and an optional profile) instead of the bundled `robot`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot_file: Option<RobotFile>,
}

impl Default for OnlineConfig {
    fn default() -> Self {
        Self {
            robot: "two-link".into(),
            trajectories: TrajectoryKind::Characters,
            train: ["a", "b", "c", "d", "g", "h"].map(String::from).to_vec(),
            test: delan_core::dataset::DEFAULT_TEST_LABELS
                .map(String::from)
                .to_vec(),
            model: ModelKind::Delan,
            iterations: 5,
            seed: 0,
            clock: Clock::Lockstep,
            record: None,
            control_hz: 500.0,
            feedforward_hz: 200.0,
            gains: None,
            learner: LearnerConfig::default(),
            character: CharacterSpec::default(),
            data: PathBuf::from("data/character_data.npz"),
            cosine_beta: 0.1,
            cosine_duration: 8.0,
            rne_perturbation: 0.0,
            lockstep_deadline: false,
            realtime_priority: true,
            realtime_pin: true,
            plant: PlantConfig::default(),
            allow_allocating_feedforward: false,
            robot_file: None,
        }
    }
}

impl OnlineConfig {
    /// Default (train, test) labels of a trajectory family: six training
    /// characters with the public code's test characters e, q, v; for cosines, both at 1x for
    /// training and at twice the velocity for testing (thesis 4.2.3).
    pub fn default_labels(kind: TrajectoryKind) -> (Vec<String>, Vec<String>) {
        let v = |s: &[&str]| s.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        match kind {
            TrajectoryKind::Characters => (v(&["a", "b", "c", "d", "g", "h"]), v(&["e", "q", "v"])),
            TrajectoryKind::Cosine => (v(&["cos_0", "cos_1"]), v(&["cos_0@2", "cos_1@2"])),
        }
    }
}

/// A robot of your own as a run names it (`--urdf FILE --robot-profile FILE`): the files are
/// read again by [`crate::Catalog::resolve_robot`], so a configuration stays a few paths, not a URDF.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotFile {
    /// The URDF.
    pub urdf: PathBuf,
    /// Its profile ([`crate::robots::RobotProfile`]); `None`: no gains, cosines or presets, the default
    /// learner.
    #[serde(default)]
    pub profile: Option<PathBuf>,
}

/// The largest memory an online run may plan to hold, bytes: 2 GiB, a twelfth of the
/// project's 24 GiB machines (the default two-link experiment, nine trajectories and five
/// passes, fits trajectories of about 37 minutes each).
pub const MAX_RUN_MEMORY_BYTES: u64 = 2 << 30;
/// Velocity scales `@k` a cosine label may carry (the thesis goes to 3x).
pub const COSINE_SCALE_RANGE: (f64, f64) = (0.01, 10.0);
/// The largest cosine beta: at beta 1 the 2-dof arm's second joint already reaches 50 rad/s.
pub const MAX_COSINE_BETA: f64 = 1.0;

/// A cosine label `name` or `name@scale` (`@2x` also) as (name, velocity scale), with the
/// scale finite and in [`COSINE_SCALE_RANGE`]. Whether the robot has a cosine of that name is
/// [`OnlineConfig::validate`]'s check (each robot names its own).
pub fn cosine_label(label: &str) -> Result<(&str, f64)> {
    let (name, scale) = match label.split_once('@') {
        Some((n, s)) => (
            n,
            s.trim_end_matches('x')
                .parse::<f64>()
                .map_err(|_| crate::Error::Config(format!("bad velocity scale in '{label}'")))?,
        ),
        None => (label, 1.0),
    };
    let (lo, hi) = COSINE_SCALE_RANGE;
    if !(scale.is_finite() && (lo..=hi).contains(&scale)) {
        return config_err(format!(
            "velocity scale {scale} in '{label}' is outside [{lo}, {hi}]"
        ));
    }
    Ok((name, scale))
}

/// The peak memory of a run by what holds it, bytes ([`OnlineConfig::memory_estimate`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MemoryEstimate {
    /// Control steps of one executed trajectory.
    pub steps_per_trajectory: f64,
    /// The desired trajectories, all held for the whole run.
    pub references: f64,
    /// The execution being run.
    pub execution: f64,
    /// Every training sample the trainer keeps.
    pub training_samples: f64,
    /// Per-step latency records of every execution.
    pub latency: f64,
    /// One summary per execution in the report.
    pub summaries: f64,
}

impl MemoryEstimate {
    /// The sum, bytes.
    pub fn total(&self) -> f64 {
        self.references + self.execution + self.training_samples + self.latency + self.summaries
    }

    /// The error for a run that does not fit: the estimate by part, the limit, and the
    /// longest trajectory duration this configuration could hold.
    fn refusal(&self, cfg: &OnlineConfig) -> String {
        let gib = |b: f64| b / (1u64 << 30) as f64;
        // Everything but the summaries is proportional to the steps per trajectory.
        let per_step = (self.total() - self.summaries) / self.steps_per_trajectory;
        let limit = MAX_RUN_MEMORY_BYTES as f64;
        let max_steps = ((limit - self.summaries) / per_step).floor() - 1.0;
        let what = match cfg.trajectories {
            TrajectoryKind::Characters => "character duration",
            TrajectoryKind::Cosine => "cosine duration",
        };
        let hint = if max_steps >= 2.0 {
            format!(
                "this configuration holds trajectories of at most {:.0} s ({what})",
                max_steps / cfg.control_hz
            )
        } else {
            "fewer iterations or trajectories are needed whatever the duration".to_string()
        };
        format!(
            "the run would hold {:.2} GiB in memory ({:.0} control steps per trajectory: \
             references {:.2} GiB, one execution {:.2} GiB, training samples {:.2} GiB, \
             latency records {:.2} GiB, summaries {:.2} GiB), more than the limit of {:.0} \
             GiB; {hint}",
            gib(self.total()),
            self.steps_per_trajectory,
            gib(self.references),
            gib(self.execution),
            gib(self.training_samples),
            gib(self.latency),
            gib(self.summaries),
            gib(limit),
        )
    }
}
