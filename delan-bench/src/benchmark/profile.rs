//! A benchmark profile: the task suite, the reference rows, the tuning grid and the seeds,
//! fixed in a TOML file before any run it scores (`delan-bench/profiles/bench-*.toml`).
use crate::reproduce::{MAX_SEEDS, MAX_STEPS};
use anyhow::{bail, Context, Result};
use delan_control::{Catalog, NoiseSpec};
use delan_core::Activation;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The shipped profiles: `bench-quick` (minutes on 2 cores), `bench-full` (the scorecard to
/// publish, ten seeds), `bench-test` (seconds, for CI; its numbers mean nothing).
pub const PROFILES: [(&str, &str); 3] = [
    (
        "bench-quick",
        include_str!("../../profiles/bench-quick.toml"),
    ),
    ("bench-full", include_str!("../../profiles/bench-full.toml")),
    ("bench-test", include_str!("../../profiles/bench-test.toml")),
];

/// The settings of one benchmark.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchProfile {
    pub name: String,
    /// Scored runs per row and task (model seeds 0..seeds; the character draw of the
    /// data-efficiency tasks too). Rows are paired by seed.
    pub seeds: usize,
    /// The reference rows beside the priors under test: `ffnn`, a prior's registry name
    /// (a DeLaN row), or a registered model kind (`gpr`).
    pub references: Vec<String>,
    /// Hidden-layer activation of the FF-NN rows, as `--activation` takes it (the thesis'
    /// `relu`).
    pub ffnn_activation: String,
    /// Hidden-layer activation of every DeLaN row (the public code's `softplus`).
    pub delan_activation: String,
    /// Mini-batch size of every network row.
    pub batch: usize,
    /// The torque loss of every network row (`normalized`: each joint's squared error over
    /// its training-set variance, so the joints of a 7-dof arm weigh alike).
    pub loss: delan_core::LossKind,
    /// Early stopping on the validation trajectories: evaluations without improvement
    /// before a run stops (the best weights are restored either way).
    pub patience: usize,
    /// The learning-rate grid every network row is tuned over.
    pub tune: TuneSettings,
    /// Settings of model-kind rows, by kind (`[kinds.gpr]`), merged over the kind's
    /// registry defaults.
    #[serde(default)]
    pub kinds: BTreeMap<String, serde_json::Value>,
    /// Data efficiency on the shipped 2-dof character data.
    pub characters: CharacterTask,
    /// Tasks on cosine trajectories generated from a bundled robot, by task name.
    pub cosines: BTreeMap<String, CosineTask>,
    /// Online tracking tasks, by name (`online-<name>` in the scorecard).
    #[serde(default)]
    pub online: BTreeMap<String, OnlineTask>,
}

/// `[online.<task>]`: the lockstep control loop on `robot` (its PD gains and plant preset):
/// the row learns while the training trajectories are executed `iterations` times, then
/// the `test` ones are executed with learning stopped; the score is their mean tracking
/// error (thesis 4.1). The learning rate is chosen the same way on `validation` instead of
/// `test`. Trajectories: character labels, or the robot's cosines (`cos_2`, `cos_3@2`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnlineTask {
    pub robot: String,
    pub trajectories: delan_control::TrajectoryKind,
    /// `nominal` or one of the robot's plant presets.
    pub plant: String,
    pub train: Vec<String>,
    pub validation: Vec<String>,
    pub test: Vec<String>,
    pub iterations: usize,
    /// Gradient steps after each executed training trajectory.
    pub steps_per_trajectory: usize,
    pub width: usize,
    pub depth: usize,
    #[serde(default)]
    pub kinds: BTreeMap<String, serde_json::Value>,
    #[serde(default)]
    pub skip: Vec<String>,
}

impl OnlineTask {
    fn validate(&self) -> Result<()> {
        check_steps("steps_per_trajectory", self.steps_per_trajectory)?;
        check_steps("iterations", self.iterations)?;
        check_net("", self.width, self.depth)?;
        let base = |l: &String| l.split('@').next().unwrap_or(l).to_string();
        for (what, set) in [
            ("train", &self.train),
            ("validation", &self.validation),
            ("test", &self.test),
        ] {
            if set.is_empty() {
                bail!("{what} must name at least one trajectory");
            }
        }
        // A test trajectory at another speed is still the same path: held out by name.
        for v in self.validation.iter().chain(&self.train) {
            if let Some(t) = self.test.iter().find(|t| base(t) == base(v)) {
                bail!("'{t}' is a test trajectory and also trained or validated on ('{v}')");
            }
        }
        if let Some(t) = self
            .validation
            .iter()
            .find(|v| self.train.iter().any(|t| base(t) == base(v)))
        {
            bail!("'{t}' is both a training and a validation trajectory");
        }
        Ok(())
    }
}

/// `[tune]`: each network row's learning rate is the grid point with the lowest geometric
/// mean validation nMSE over `seeds` tuning runs (seeds [`super::rows::TUNE_SEED`] + k,
/// none of them a scored seed), on the task's validation trajectories only.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TuneSettings {
    pub lrs: Vec<f64>,
    pub seeds: usize,
}

/// `[characters]`: test torque nMSE after training on `sizes` characters of the shipped
/// 2-dof data, drawn per seed from the characters that are neither validation nor test.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CharacterTask {
    pub sizes: Vec<usize>,
    /// Characters that choose the learning rate and stop training early.
    pub validation: Vec<String>,
    /// Characters scored, never trained or tuned on.
    pub test: Vec<String>,
    /// Gradient steps of every run, whatever the set size.
    pub steps: usize,
    pub width: usize,
    pub depth: usize,
    /// Rows (by name) this task does not run, with the reason in the profile's comment.
    #[serde(default)]
    pub skip: Vec<String>,
}

/// `[cosines.<task>]`: cosine trajectories of `robot` (thesis 4.1's form, frequencies
/// here) executed by a plant, torques from its inverse dynamics
/// `tau = M(q) qdd + c(q, qd) + g(q) + tau_f(qd)` along the exact trajectory, the measured
/// (q, qd, qdd) with the stated sensor noise. Trained at velocity scale 1, scored at every
/// scale of `scales` (extrapolation above 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CosineTask {
    pub robot: String,
    /// `nominal` or one of the robot's plant presets (`wam-like`: friction and perturbed
    /// inertias).
    pub plant: String,
    /// Sensor noise on the measured q, qd and qdd (none: exact).
    #[serde(default)]
    pub noise: Option<NoiseSpec>,
    /// Seed of the plant's inertia perturbation and of the noise: the data are the same
    /// for every row and seed.
    pub data_seed: u64,
    /// Cosine centres mid-range, amplitude (upper - lower) / divisor.
    pub divisor: f64,
    /// Base velocity scale (the robots' online cosines use 0.1) and duration, s.
    pub beta: f64,
    pub duration: f64,
    /// Sample period of the data, s.
    pub dt: f64,
    /// Trajectory name -> frequencies, one per joint (or drawn: `generated`).
    #[serde(default)]
    pub frequencies: BTreeMap<String, Vec<f64>>,
    #[serde(default)]
    pub train: Vec<String>,
    #[serde(default)]
    pub validation: Vec<String>,
    #[serde(default)]
    pub test: Vec<String>,
    /// Instead of the lists above: this many trajectories per set, frequencies drawn.
    #[serde(default)]
    pub generated: Option<Generated>,
    /// Model-kind settings of this task, merged over the profile's `[kinds.<kind>]` (a
    /// larger data set may need the sparse GP).
    #[serde(default)]
    pub kinds: BTreeMap<String, serde_json::Value>,
    /// Velocity scales scored on the test trajectories; the first must be 1.
    pub scales: Vec<f64>,
    pub steps: usize,
    pub width: usize,
    pub depth: usize,
    /// Passive rollouts scored for energy conservation (0: none): this many test states,
    /// `rollout_steps` RK4 steps of `dt` each under zero torque. Only meaningful on a
    /// frictionless plant, where the true motion conserves energy.
    #[serde(default)]
    pub rollouts: usize,
    #[serde(default)]
    pub rollout_steps: usize,
    #[serde(default)]
    pub skip: Vec<String>,
}

/// `[cosines.<task>.generated]`: `train`, `validation` and `test` trajectories (named
/// `train-00`, `val-00`, `test-00`, ...) whose frequencies are drawn uniformly from
/// [low, high] per joint by a ChaCha8 generator seeded with `seed`, in that order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Generated {
    pub train: usize,
    pub validation: usize,
    pub test: usize,
    pub joints: usize,
    pub seed: u64,
    pub low: f64,
    pub high: f64,
}

impl Generated {
    /// Fills `task`'s lists and frequencies.
    fn expand(&self, task: &mut CosineTask) -> Result<()> {
        if !task.frequencies.is_empty()
            || !task.train.is_empty()
            || !task.validation.is_empty()
            || !task.test.is_empty()
        {
            bail!("give either `generated` or the frequencies and train / validation / test lists");
        }
        if !(self.low.is_finite()
            && self.high.is_finite()
            && 0.0 < self.low
            && self.low <= self.high)
        {
            bail!(
                "generated: need 0 < low <= high, got {} and {}",
                self.low,
                self.high
            );
        }
        if self.train + self.validation + self.test > 10_000 || self.joints > 64 {
            bail!("generated: at most 10,000 trajectories of at most 64 joints");
        }
        let drawn = delan_control::robots::CosineFamily::draw_frequencies(
            &[
                ("train", self.train),
                ("val", self.validation),
                ("test", self.test),
            ],
            self.joints,
            self.low,
            self.high,
            self.seed,
        );
        for (name, w) in drawn {
            task.frequencies.insert(name.clone(), w);
            match name.split('-').next() {
                Some("train") => task.train.push(name),
                Some("val") => task.validation.push(name),
                _ => task.test.push(name),
            }
        }
        Ok(())
    }
}

/// A profile with where it came from and the SHA-256 of its bytes.
#[derive(Clone, Debug)]
pub struct Loaded {
    pub profile: BenchProfile,
    pub origin: String,
    pub sha256: String,
}

impl BenchProfile {
    /// A shipped profile by name, or a file ending in `.toml`.
    pub fn load(name: &str) -> Result<Loaded> {
        let (origin, text) = crate::reproduce::profile_text(name, &PROFILES, "benchmark profile")?;
        let mut profile: BenchProfile =
            toml::from_str(&text).with_context(|| format!("parsing profile {origin}"))?;
        for (name, task) in &mut profile.cosines {
            if let Some(g) = task.generated.clone() {
                g.expand(task)
                    .with_context(|| format!("{origin}: cosines.{name}.generated"))?;
            }
        }
        profile.validate().with_context(|| origin.clone())?;
        let sha256 = crate::reproduce::sha256_hex(&text);
        Ok(Loaded {
            profile,
            origin,
            sha256,
        })
    }

    /// The FF-NN rows' activation.
    pub fn ffnn_activation(&self) -> Result<Activation> {
        self.ffnn_activation
            .parse()
            .map_err(|e| anyhow::anyhow!("ffnn_activation: {e}"))
    }

    /// The DeLaN rows' activation.
    pub fn delan_activation(&self) -> Result<Activation> {
        self.delan_activation
            .parse()
            .map_err(|e| anyhow::anyhow!("delan_activation: {e}"))
    }

    /// Rejects a profile no run can score with, naming the field.
    pub fn validate(&self) -> Result<()> {
        self.ffnn_activation()?;
        self.delan_activation()?;
        if self.seeds == 0 || self.seeds > MAX_SEEDS {
            bail!("seeds must be 1 to {MAX_SEEDS}, got {}", self.seeds);
        }
        if self.references.is_empty() {
            bail!("references must name at least one row");
        }
        if self.batch == 0 {
            bail!("batch must be at least 1");
        }
        let t = &self.tune;
        if t.lrs.is_empty() || t.lrs.iter().any(|l| !(l.is_finite() && *l > 0.0)) {
            bail!("tune.lrs must list positive, finite rates, got {:?}", t.lrs);
        }
        if t.seeds == 0 || t.seeds > MAX_SEEDS {
            bail!("tune.seeds must be 1 to {MAX_SEEDS}, got {}", t.seeds);
        }
        let c = &self.characters;
        check_steps("characters.steps", c.steps)?;
        check_net("characters", c.width, c.depth)?;
        if c.sizes.is_empty() || c.sizes.contains(&0) {
            bail!("characters.sizes must list set sizes of at least 1");
        }
        if c.validation.is_empty() || c.test.is_empty() {
            bail!("characters.validation and characters.test must each name a character");
        }
        if let Some(l) = c.validation.iter().find(|l| c.test.contains(l)) {
            bail!("characters: '{l}' is both a validation and a test character");
        }
        for (name, task) in &self.cosines {
            task.validate().with_context(|| format!("cosines.{name}"))?;
        }
        for (name, task) in &self.online {
            task.validate().with_context(|| format!("online.{name}"))?;
        }
        Ok(())
    }

    /// Every name of the profile against the catalog, before any run.
    pub fn check_names(&self, catalog: &Catalog) -> Result<()> {
        for (name, task) in &self.cosines {
            let robot = catalog
                .robot(&task.robot)
                .with_context(|| format!("cosines.{name}.robot"))?;
            plant_preset(robot, &task.plant).with_context(|| format!("cosines.{name}.plant"))?;
            let n = robot.model()?.nv();
            if let Some((t, w)) = task.frequencies.iter().find(|(_, w)| w.len() > n) {
                bail!(
                    "cosines.{name}: trajectory '{t}' has {} frequencies, {} has {n} joints",
                    w.len(),
                    task.robot
                );
            }
        }
        for (name, task) in &self.online {
            let robot = catalog
                .robot(&task.robot)
                .with_context(|| format!("online.{name}.robot"))?;
            plant_preset(robot, &task.plant).with_context(|| format!("online.{name}.plant"))?;
        }
        for kind in self.kinds.keys() {
            catalog
                .registry
                .model_entry(kind)
                .with_context(|| format!("[kinds.{kind}]"))?;
        }
        Ok(())
    }
}

impl CosineTask {
    fn validate(&self) -> Result<()> {
        check_steps("steps", self.steps)?;
        check_net("", self.width, self.depth)?;
        for (what, v) in [
            ("divisor", self.divisor),
            ("beta", self.beta),
            ("duration", self.duration),
            ("dt", self.dt),
        ] {
            if !(v.is_finite() && v > 0.0) {
                bail!("{what} must be positive and finite, got {v}");
            }
        }
        if self.duration / self.dt > 1e6 {
            bail!(
                "duration / dt = {} samples per trajectory: at most 1e6",
                self.duration / self.dt
            );
        }
        if self.scales.first() != Some(&1.0) {
            bail!(
                "scales must start at 1 (the training scale), got {:?}",
                self.scales
            );
        }
        if self.scales.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            bail!("scales must be positive and finite, got {:?}", self.scales);
        }
        let sets = [
            ("train", &self.train),
            ("validation", &self.validation),
            ("test", &self.test),
        ];
        for (what, set) in sets {
            if set.is_empty() {
                bail!("{what} must name at least one trajectory");
            }
            if let Some(t) = set.iter().find(|t| !self.frequencies.contains_key(*t)) {
                bail!("{what}: no trajectory '{t}' in frequencies");
            }
        }
        for (i, (a, x)) in sets.iter().enumerate() {
            for (b, y) in &sets[i + 1..] {
                if let Some(t) = x.iter().find(|t| y.contains(t)) {
                    bail!("trajectory '{t}' is in both {a} and {b}");
                }
            }
        }
        if self.rollouts > 0 {
            check_steps("rollout_steps", self.rollout_steps)?;
        }
        if let Some(n) = &self.noise {
            for (what, v) in [
                ("q_std", n.q_std),
                ("qd_std", n.qd_std),
                ("qdd_std", n.qdd_std),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    bail!("noise.{what} must be finite and non-negative, got {v}");
                }
            }
        }
        Ok(())
    }
}

/// A task's plant by name: `nominal` (the URDF, frictionless, exact sensors) or one of the
/// robot's presets; an unknown name is the robot's error, which lists its presets.
pub fn plant_preset(
    robot: &delan_control::robots::Robot,
    name: &str,
) -> Result<delan_control::PlantConfig> {
    Ok(match name {
        "nominal" => delan_control::PlantConfig::default(),
        preset => robot.plant(preset)?,
    })
}

fn check_steps(what: &str, steps: usize) -> Result<()> {
    if steps == 0 || steps > MAX_STEPS {
        bail!("{what} must be 1 to {MAX_STEPS}, got {steps}");
    }
    Ok(())
}

fn check_net(task: &str, width: usize, depth: usize) -> Result<()> {
    if width == 0 || depth == 0 || width > 4096 || depth > 64 {
        bail!("{task}.width / depth must be 1..=4096 / 1..=64, got {width} / {depth}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_profiles_load_and_name_only_what_the_catalog_has() {
        let catalog = Catalog::builtin();
        for (name, _) in PROFILES {
            let l = BenchProfile::load(name).unwrap();
            assert_eq!(l.profile.name, name);
            assert_eq!(l.sha256.len(), 64);
            l.profile.check_names(&catalog).unwrap();
        }
        // Ten seeds in the published profile, at least three in the quick one (the
        // bootstrap's minimum to say anything).
        assert_eq!(BenchProfile::load("bench-full").unwrap().profile.seeds, 10);
        assert!(BenchProfile::load("bench-quick").unwrap().profile.seeds >= 3);
    }

    #[test]
    fn generated_cosines_are_seeded_disjoint_and_in_range() {
        let p = BenchProfile::load("bench-quick").unwrap().profile;
        let t = &p.cosines["panda"];
        assert_eq!(
            (t.train.len(), t.validation.len(), t.test.len()),
            (24, 2, 4)
        );
        assert_eq!(
            (t.train[0].as_str(), t.test[3].as_str()),
            ("train-00", "test-03")
        );
        assert_eq!(t.frequencies.len(), 30);
        assert!(t
            .frequencies
            .values()
            .all(|w| w.len() == 7 && w.iter().all(|x| (1.0..=7.0).contains(x))));
        // Another seed, other frequencies; the same seed, the same.
        let again = BenchProfile::load("bench-quick").unwrap().profile;
        assert_eq!(again.cosines["panda"].frequencies, t.frequencies);
        assert_ne!(p.cosines["wam"].frequencies, t.frequencies);
        // Lists and `generated` together are refused, naming the task.
        let text = PROFILES[0].1.replace(
            "[cosines.panda.generated]",
            "train = [\"a\"]\n\n[cosines.panda.generated]",
        );
        let path = std::env::temp_dir().join(format!("bench-both-{}.toml", std::process::id()));
        std::fs::write(&path, text).unwrap();
        let e = BenchProfile::load(path.to_str().unwrap()).unwrap_err();
        assert!(
            format!("{e:#}").contains("cosines.panda.generated: give either"),
            "{e:#}"
        );
        std::fs::remove_file(&path).unwrap();
    }
}
