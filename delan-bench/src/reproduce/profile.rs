//! The profiles of `delan reproduce`: every budget, seed count and claim criterion as data
//! ([`Profile`], [`Criteria`]), the shipped profile files ([`PROFILES`]), reading one by
//! name or path with the SHA-256 that a report names it by ([`Profile::load`]), and the
//! checks that refuse a profile no experiment could run with or judge by. What a run does
//! with its profile (the context, `--plot-only`'s search for the recorded one) is
//! [`super`]'s.
use super::{
    baselines, forward_rollout, friction_prior, long_term, mpc, noise, payload, task_space, tune,
};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The most seeds a profile or `--seeds` may ask for, and the most steps or iterations of a
/// budget: the bounds table's ([`delan_core::bounds`]).
pub use delan_core::bounds::{MAX_SEEDS, MAX_STEPS};

/// How much of each experiment to run, read from a profile file ([`PROFILES`]). `quick`
/// keeps every experiment but with fewer runs and shorter training; `full` follows the
/// thesis where it states its settings; `test` exercises the code paths in seconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    pub name: String,
    /// Runs (seeds) per configuration of the sample-size and online experiments.
    pub seeds: usize,
    /// Gradient steps of every offline training run, whatever the training set size, so
    /// small sets are not under-trained relative to large ones (offline-validation, a
    /// single run, trains four times as long).
    pub offline_steps: usize,
    /// Training set sizes (characters) of `offline-sample-size`.
    pub sample_sizes: Vec<usize>,
    /// Training set sizes of `online-characters`.
    pub online_sizes: Vec<usize>,
    /// Held-out test characters of `online-characters` (training characters are drawn from
    /// the others).
    pub online_test: Vec<String>,
    /// Passes over the training trajectories in the online experiments.
    pub online_iterations: usize,
    /// Lockstep: gradient steps trained after each executed training trajectory.
    pub online_steps: usize,
    /// Passes over cos_0 and cos_1 in `cosine-extrapolation` and `wam-cosine`: two 8 s
    /// trajectories give far fewer samples per pass than the characters.
    pub cosine_iterations: usize,
    /// Cosine velocity scales tested in `cosine-extrapolation` and `wam-cosine`.
    pub velocity_scales: Vec<f64>,
    /// Velocity scales of the cosines that collect the `friction-residual` data.
    pub friction_scales: Vec<f64>,
    /// Offline gradient steps on the WAM data of `friction-residual`.
    pub friction_steps: usize,
    /// Seeds of the `seeding` experiment (at least 20).
    pub seeding_seeds: usize,
    /// Gradient steps of each `seeding` run.
    pub seeding_steps: usize,
    /// DeLaN rows beside the thesis' architecture (the primary row `delan`, which the
    /// claims judge): priors by registry name, each run as `delan-<prior>` with the public
    /// code's SoftPlus hidden layers (`energy`: the first edition's DeLaN).
    pub extra_priors: Vec<String>,
    /// Whether the DeLaN experiments run `delan-softplus` beside the primary row: the
    /// thesis' DeLaN with SoftPlus hidden layers instead of ReLU, everything else equal (the
    /// activation ablation; a labelled extra row, never in a claim's verdict). Results of
    /// profiles without the field have no such row.
    #[serde(default)]
    pub activation_ablation: bool,
    /// Every threshold and factor the claims are judged by (the profile's `[criteria]`
    /// table).
    pub criteria: Criteria,
    /// `friction-prior`: plants, priors, passes, scales and its claims' criteria.
    pub friction_prior: friction_prior::Settings,
    /// `noise`: passes and the noise levels.
    pub noise: noise::Settings,
    /// `task-space`: robots, passes and its claim's criterion.
    pub task_space: task_space::Settings,
    /// `baselines`: model kinds, training characters, passes and scales.
    pub baselines: baselines::Settings,
    /// `long-term`: passes, the factor, the budget and early stopping.
    pub long_term: long_term::Settings,
    /// `payload`: robots, masses, passes before and after, buffer sizes and the recovery
    /// criterion.
    pub payload: payload::Settings,
    /// `mpc` (thesis 5.7): robots, data, the controller, the tuning grid and its criteria.
    pub mpc: mpc::Settings,
    /// `forward-rollout`: the rows' priors, the character validation set, the windows and
    /// the claim's criterion (its WAM data and budgets are `[mpc]`'s).
    pub forward_rollout: forward_rollout::Settings,
    /// The grid of `--tune` (the `[tune]` table).
    #[serde(default)]
    pub tune: tune::Settings,
    /// Online learning rates chosen by `--tune` on validation cosines: robot -> row ->
    /// rate (the `[tuned.<robot>]` tables). A row without one runs at its robot's rate.
    #[serde(default)]
    pub tuned: BTreeMap<String, BTreeMap<String, f64>>,
}

/// The criteria of the claims: each threshold or factor a claim function compares with,
/// fixed in the profile before the runs it judges (REPORT.md lists them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Criteria {
    /// offline-validation: each component's test MSE / variance of the true component must
    /// be below this ("all components match the ground truth closely").
    pub validation_normalised_mse_max: f64,
    /// offline-sample-size: DeLaN's median test MSE must be below the FF-NN's at every
    /// training set size up to this many characters ("small training sets").
    pub sample_size_small_max: usize,
    /// offline-sample-size: the FF-NN / DeLaN ratio of median test MSEs at the smallest
    /// size divided by the ratio at the largest must reach this ("the difference increases
    /// when the training set is reduced").
    pub sample_size_gap_growth_min: f64,
    /// online-characters: PD-only's median error over the worse learned model's, at every
    /// n, must reach this ("one to two orders of magnitude").
    pub pd_factor_min: f64,
    /// online-characters: the larger of DeLaN's median-error ratios n=6 / n=10 and n=10 /
    /// n=6 must be at most this ("the error for n = 6 is similar to the error for n = 10").
    /// Profiles without it (written before the claim) take 2.
    #[serde(default = "similar_factor")]
    pub online_similar_factor_max: f64,
    /// cosine-extrapolation: DeLaN's median error at every scale above 1x must be at most
    /// this times RNE's ("comparable to the analytical solution", 4.2.3).
    pub rne_comparable_factor: f64,
    /// wam-cosine: DeLaN must beat the FF-NN at every velocity scale from this one up
    /// ("higher velocity scales").
    pub wam_high_scale_min: f64,
    /// friction-residual: Spearman's rho(|qd_j|, error) a moving joint must exceed to
    /// count as correlated.
    pub friction_rho_min: f64,
    /// seeding: a diagonal unit is dead when its activation stays below this over every
    /// training sample ("stuck at the offset").
    pub seeding_dead_below: f64,
}

fn similar_factor() -> f64 {
    2.0
}

/// The shipped profiles, `delan-bench/profiles/<name>.toml`: every budget and seed count
/// as data, versioned with the code, fixed before the runs they judge.
pub const PROFILES: [(&str, &str); 3] = [
    ("quick", include_str!("../../profiles/quick.toml")),
    ("full", include_str!("../../profiles/full.toml")),
    ("test", include_str!("../../profiles/test.toml")),
];

/// A profile's (origin, text): a file when `name` ends in `.toml`, else the shipped profile
/// of that name (origin `delan-bench/profiles/<name>.toml`); an unknown name is an error
/// listing the shipped ones. `what` names the kind of profile in messages.
pub(crate) fn profile_text(
    name: &str,
    shipped: &[(&str, &str)],
    what: &str,
) -> Result<(String, String)> {
    if name.ends_with(".toml") {
        let text =
            std::fs::read_to_string(name).with_context(|| format!("reading {what} {name}"))?;
        return Ok((name.to_string(), text));
    }
    match shipped.iter().find(|(n, _)| *n == name) {
        Some((n, text)) => Ok((format!("delan-bench/profiles/{n}.toml"), text.to_string())),
        None => bail!(
            "unknown {what} '{name}' ({}, or a file ending in .toml)",
            shipped
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// SHA-256 of `text`'s bytes, lowercase hex: what a report names its profile by.
pub(crate) fn sha256_hex(text: &str) -> String {
    use sha2::Digest as _;
    sha2::Sha256::digest(text.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Changes made after seeing a result (`delan-bench/profiles/CHANGELOG.md`), copied into
/// REPORT.md.
pub const CHANGELOG: &str = include_str!("../../profiles/CHANGELOG.md");

/// A profile with where it came from and the SHA-256 of its text, so a report names exactly
/// the settings it ran with.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedProfile {
    pub profile: Profile,
    /// `delan-bench/profiles/<name>.toml` (shipped) or the path given.
    pub origin: String,
    /// SHA-256 of the file's bytes, hex.
    pub sha256: String,
}

impl Profile {
    /// A shipped profile by name (`quick`, `full`, `test`), or a profile file of your own
    /// (any argument ending in `.toml`).
    pub fn named(name: &str) -> Result<Self> {
        Ok(Self::load(name)?.profile)
    }

    /// As [`Profile::named`], with the origin and hash of the text.
    pub fn load(name: &str) -> Result<LoadedProfile> {
        let (origin, text) = profile_text(name, &PROFILES, "profile")?;
        let profile: Profile =
            toml::from_str(&text).with_context(|| format!("profile {origin}"))?;
        profile
            .validate()
            .with_context(|| format!("profile {origin}"))?;
        let sha256 = sha256_hex(&text);
        Ok(LoadedProfile {
            profile,
            origin,
            sha256,
        })
    }

    /// Rejects budgets no experiment can run with (zero, or beyond [`MAX_SEEDS`] /
    /// [`MAX_STEPS`]), naming the field.
    pub(super) fn validate(&self) -> Result<()> {
        for (field, v) in [
            ("seeds", self.seeds),
            ("offline_steps", self.offline_steps),
            ("online_iterations", self.online_iterations),
            ("online_steps", self.online_steps),
            ("cosine_iterations", self.cosine_iterations),
            ("friction_steps", self.friction_steps),
            ("seeding_steps", self.seeding_steps),
        ] {
            if v == 0 {
                bail!("{field} must be at least 1");
            }
        }
        if self.seeding_seeds < 20 {
            bail!(
                "seeding_seeds must be at least 20, got {}",
                self.seeding_seeds
            );
        }
        // Upper bounds before any work: a hostile count (seeds = 2^64 - 1, 1e15 steps) would
        // otherwise allocate per run until the process is killed.
        for (field, v, max) in [
            ("seeds", self.seeds, MAX_SEEDS),
            ("seeding_seeds", self.seeding_seeds, MAX_SEEDS),
            ("offline_steps", self.offline_steps, MAX_STEPS),
            ("online_iterations", self.online_iterations, MAX_STEPS),
            ("online_steps", self.online_steps, MAX_STEPS),
            ("cosine_iterations", self.cosine_iterations, MAX_STEPS),
            ("friction_steps", self.friction_steps, MAX_STEPS),
            ("seeding_steps", self.seeding_steps, MAX_STEPS),
        ] {
            if v > max {
                bail!("{field} = {v}: at most {max}");
            }
        }
        for (field, v) in [
            ("sample_sizes", &self.sample_sizes),
            ("online_sizes", &self.online_sizes),
        ] {
            if v.is_empty() || v.contains(&0) {
                bail!("{field} must list training set sizes of at least 1 character");
            }
        }
        for (field, v) in [
            ("velocity_scales", &self.velocity_scales),
            ("friction_scales", &self.friction_scales),
        ] {
            if v.is_empty() || v.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
                bail!("{field} must list positive, finite velocity scales");
            }
        }
        if self.online_test.is_empty() {
            bail!("online_test must name at least one test character");
        }
        for (i, name) in self.extra_priors.iter().enumerate() {
            if name == "thesis" {
                bail!(
                    "extra_priors[{i}] = \"thesis\": the thesis prior is the primary row already"
                );
            }
        }
        self.friction_prior.validate()?;
        self.noise.validate()?;
        self.task_space.validate()?;
        self.baselines.validate()?;
        self.long_term.validate()?;
        self.payload.validate()?;
        self.mpc.validate()?;
        self.forward_rollout.validate()?;
        if !self
            .mpc
            .robots
            .iter()
            .any(|r| r.robot == self.forward_rollout.robot)
        {
            bail!(
                "forward_rollout.robot '{}' is none of [mpc.robots]",
                self.forward_rollout.robot
            );
        }
        self.tune.validate()?;
        for (robot, rows) in &self.tuned {
            if let Some((row, lr)) = rows.iter().find(|(_, l)| !(l.is_finite() && **l > 0.0)) {
                bail!("tuned.{robot}.{row} must be a positive learning rate, got {lr}");
            }
            // A misspelt row would otherwise be ignored and its row run at the robot's rate.
            let known = tune::rows(self, robot);
            if let Some(row) = rows.keys().find(|r| !known.iter().any(|k| k.is(r))) {
                bail!(
                    "tuned.{robot}.{row}: no experiment runs a learned row '{row}' on {robot} \
                     (its learned rows: {})",
                    known
                        .iter()
                        .map(|k| k.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
        }
        self.criteria.validate()
    }
}

impl Criteria {
    /// Rejects criteria no result could meet or every result would, naming the field.
    fn validate(&self) -> Result<()> {
        let c = self;
        for (field, v, ok) in [
            (
                "validation_normalised_mse_max",
                c.validation_normalised_mse_max,
                c.validation_normalised_mse_max > 0.0,
            ),
            (
                "sample_size_gap_growth_min",
                c.sample_size_gap_growth_min,
                c.sample_size_gap_growth_min > 0.0,
            ),
            ("pd_factor_min", c.pd_factor_min, c.pd_factor_min >= 1.0),
            (
                "online_similar_factor_max",
                c.online_similar_factor_max,
                c.online_similar_factor_max >= 1.0,
            ),
            (
                "rne_comparable_factor",
                c.rne_comparable_factor,
                c.rne_comparable_factor >= 1.0,
            ),
            (
                "wam_high_scale_min",
                c.wam_high_scale_min,
                c.wam_high_scale_min > 1.0,
            ),
            (
                "friction_rho_min",
                c.friction_rho_min,
                (-1.0..1.0).contains(&c.friction_rho_min),
            ),
            (
                "seeding_dead_below",
                c.seeding_dead_below,
                c.seeding_dead_below > 0.0,
            ),
        ] {
            if !(v.is_finite() && ok) {
                bail!(
                    "criteria.{field} = {v} is out of range (see the field's comment in \
                     delan-bench/profiles/quick.toml)"
                );
            }
        }
        if c.sample_size_small_max == 0 {
            bail!("criteria.sample_size_small_max must be at least 1");
        }
        Ok(())
    }
}
