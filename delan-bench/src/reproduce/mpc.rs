//! `mpc` (thesis 5.7, "Deriving and Using the Forward Model"): a model-predictive
//! controller (MPPI, [`delan_control::mpc`]) tracks held-out cosines on the simulated
//! robots, planning with one forward model per row:
//!
//! - `delan-inverse`: DeLaN trained on inverse data only (torque loss), its forward model
//!   derived from H, c, g (thesis eq. 3.9): the experiment the thesis proposes;
//! - `delan-combined`: the same DeLaN trained with the torque and the acceleration loss;
//! - `ffnn-forward`: an FF-NN of the same size trained on forward data, (q, qd, tau) -> qdd;
//! - `aba-true`: delan-sim's ABA with the plant's own parameters (and friction): the
//!   controller's floor;
//! - `aba-perturbed`: ABA with every link's mass and inertia off by a seeded factor
//!   1 + `perturbation` N(0, 1) (friction as the plant's): the engineer's model.
//!
//! Data come from the plant, never from the controller: cosines with frequencies drawn per
//! robot (training, validation and test sets apart), the exact (q, qd, qdd) and the plant's
//! torque along them. Each learned row's learning rate is chosen from the profile's grid on
//! the validation trajectories by its own training objective (torque MSE for the inverse
//! fit, acceleration MSE for the forward and combined fits), with a tuning seed no scored
//! run uses. The MPPI settings are the profile's, the same for every row (chosen with the
//! true model before any learned row ran; see the profile's comment). Every row runs every
//! seed; the MPPI noise of a (seed, reference, scale) is the same for every row, so rows
//! pair by seed. Scored: the tracking error on the plant's true state, mean over the
//! control instants of sum_j (q_j - q*_j)^2, averaged over the test references, at each
//! velocity scale (2x: faster than anything trained on); and the control cost, mean
//! sum_j tau_j^2.
use super::plot::{self, colors, Panel, Series};
use super::report::{Claim, Test};
use super::row::MpcRow;
use super::stats::{band_point, by_seed, median, median_at, paired_bootstrap, sig, Criterion};
use super::Ctx;
use anyhow::{bail, Context, Result};
use candle_core::DType;
use delan_control::config::PLANT_INERTIA_STREAM;
use delan_control::mpc::{track, Mppi, MppiConfig, TrackReport};
use delan_control::rigid_step::RigidStep;
use delan_control::robots::{perturb_inertias, CosineFamily, Robot};
use delan_control::trajectory::Reference;
use delan_core::predictor::Predictor;
use delan_core::rollout::ForwardStep;
use delan_core::train::metrics::{evaluate, evaluate_forward};
use delan_core::train::{Fit, LossKind, TrainConfig};
use delan_core::{Model, ModelConfig, NetworkConfig, Samples, Trajectory};
use delan_sim::{Friction, Simulator, SimulatorConfig};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// One robot of the experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSettings {
    /// A robot of the catalog.
    pub robot: String,
    /// `nominal` or one of the robot's plant presets (`wam-like`).
    pub plant: String,
    /// Joints locked at 0 (the WAM's wrist, which the thesis holds still).
    #[serde(default)]
    pub lock: Vec<String>,
    /// Velocity scale of the cosines at 1x.
    pub beta: f64,
    /// The controller.
    pub mppi: MppiConfig,
}

/// The profile's `[mpc]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    pub robots: Vec<RobotSettings>,
    /// Velocity scales of the tracked references; the first must be 1.
    pub scales: Vec<f64>,
    /// Training, validation and test (tracked) trajectories per robot.
    pub train: usize,
    pub validation: usize,
    pub test: usize,
    /// Frequencies drawn uniformly from [low, high] per joint, seeded by `data_seed` (which
    /// also seeds the plant's inertia perturbation).
    pub low: f64,
    pub high: f64,
    pub data_seed: u64,
    /// Length of a training trajectory and its sample period, s.
    pub duration: f64,
    pub data_dt: f64,
    /// Length of a tracked reference, s.
    pub reference_duration: f64,
    /// The plant's integration step, s (the control period must be a multiple).
    pub plant_dt: f64,
    /// Gradient steps, hidden width and depth of every learned row (batches of 512).
    pub steps: usize,
    pub width: usize,
    pub depth: usize,
    /// Learning rates tried for every learned row on the validation trajectories.
    pub lrs: Vec<f64>,
    /// MPPI's noise per joint: this times the joint's training-torque standard deviation.
    pub noise: f64,
    /// Relative standard deviation of `aba-perturbed`'s masses and inertias.
    pub perturbation: f64,
    /// Claim "usable": DeLaN-inverse's error at 1x at most this times aba-perturbed's.
    pub usable_factor: f64,
    /// Set-up: aba-true's error at 1x must be below this (rad^2), or the controller, not
    /// the models, decides the rows.
    pub true_model_max: f64,
}

/// The rows, in table order.
pub(crate) const ROWS: [MpcRow; 5] = MpcRow::ALL;

/// The tuning seed of the learning-rate choice: no scored run uses it (forward-rollout's
/// choice too).
pub(crate) const TUNE_SEED: u64 = 1_000_000;
/// ChaCha stream of `aba-perturbed`'s factors (the plant's own are stream
/// [`PLANT_INERTIA_STREAM`] of the data seed).
const MODEL_PERTURBATION_STREAM: u64 = 0x6d70_6331;
/// One trace is kept per (robot, row, seed 0) for the figure: every this many instants.
const TRACE_EVERY: usize = 2;

impl Settings {
    /// Rejects settings the experiment cannot run or judge, naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.robots.is_empty() {
            bail!("mpc.robots must name at least one robot");
        }
        for (i, r) in self.robots.iter().enumerate() {
            r.mppi
                .validate()
                .with_context(|| format!("mpc.robots[{i}] ({})", r.robot))?;
            if !(r.beta.is_finite() && r.beta > 0.0) {
                bail!("mpc.robots[{i}].beta must be positive, got {}", r.beta);
            }
        }
        if self.scales.first() != Some(&1.0)
            || self.scales.iter().any(|s| !(s.is_finite() && *s > 0.0))
        {
            bail!(
                "mpc.scales must start at 1 and be positive, got {:?}",
                self.scales
            );
        }
        if self.train == 0 || self.validation == 0 || self.test == 0 {
            bail!("mpc.train, validation and test must each be at least 1");
        }
        if self.train + self.validation + self.test > 1000 {
            bail!("mpc: at most 1,000 trajectories per robot");
        }
        if !(self.low.is_finite()
            && 0.0 < self.low
            && self.low <= self.high
            && self.high.is_finite())
        {
            bail!(
                "mpc: need 0 < low <= high, got {} and {}",
                self.low,
                self.high
            );
        }
        for (f, v) in [
            ("duration", self.duration),
            ("data_dt", self.data_dt),
            ("reference_duration", self.reference_duration),
            ("plant_dt", self.plant_dt),
            ("noise", self.noise),
            ("usable_factor", self.usable_factor),
            ("true_model_max", self.true_model_max),
        ] {
            if !(v.is_finite() && v > 0.0) {
                bail!("mpc.{f} must be positive and finite, got {v}");
            }
        }
        if !(self.perturbation.is_finite() && self.perturbation >= 0.0) {
            bail!(
                "mpc.perturbation must be finite and >= 0, got {}",
                self.perturbation
            );
        }
        if self.steps == 0 || self.steps > super::MAX_STEPS {
            bail!(
                "mpc.steps must be 1 to {}, got {}",
                super::MAX_STEPS,
                self.steps
            );
        }
        if self.width == 0 || self.depth == 0 || self.width > 4096 || self.depth > 64 {
            bail!("mpc.width / depth must be 1..=4096 / 1..=64");
        }
        if self.lrs.is_empty() || self.lrs.iter().any(|l| !(l.is_finite() && *l > 0.0)) {
            bail!("mpc.lrs must list positive learning rates");
        }
        Ok(())
    }
}

/// One tracked reference of a run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Tracked {
    pub scale: f64,
    pub report: TrackReport,
}

/// One row on one robot with one seed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MpcRun {
    pub robot: String,
    pub row: String,
    pub seed: u64,
    /// The learning rate it trained with (learned rows).
    pub lr: Option<f64>,
    pub train_seconds: f64,
    pub tracked: Vec<Tracked>,
}

/// A learning rate's validation score for one learned row.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TuneScore {
    pub robot: String,
    pub row: String,
    pub lr: f64,
    /// Validation torque MSE (inverse fit) or acceleration MSE (forward, combined); None
    /// if training failed.
    pub score: Option<f64>,
}

/// The `mpc` experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Mpc {
    pub settings: Settings,
    pub seeds: usize,
    pub tuning: Vec<TuneScore>,
    pub runs: Vec<MpcRun>,
}

/// A robot's plant and data (forward-rollout's WAM data too).
pub(crate) struct Setup {
    pub(crate) robot: Robot,
    /// The plant's rigid body (inertias perturbed as its preset says, from the data seed).
    pub(crate) model: delan_sim::Model,
    pub(crate) friction: Option<Friction>,
    pub(crate) train: Vec<Trajectory>,
    pub(crate) validation: Vec<Trajectory>,
    /// The test cosines at 1x as the plant's data (the references' trajectories, each
    /// `duration` long): what forward-rollout replays.
    pub(crate) test: Vec<Trajectory>,
    /// The test references at every scale, (scale, reference).
    references: Vec<(f64, Reference)>,
    /// MPPI's noise per joint.
    sigma: Vec<f64>,
}

impl Setup {
    /// The plant of `r` and its training, validation and test cosines, drawn as `s` says.
    pub(crate) fn new(ctx: &Ctx, s: &Settings, r: &RobotSettings) -> Result<Self> {
        let mut robot = ctx.catalog.robot(&r.robot)?.clone();
        let full = robot.model()?;
        for j in &r.lock {
            robot.urdf.options = std::mem::take(&mut robot.urdf.options).lock(j.clone());
        }
        let nominal = robot.model()?;
        let n = nominal.nv();
        let preset = match r.plant.as_str() {
            "nominal" => delan_control::PlantConfig::default(),
            name => robot.plant(name)?,
        };
        let model = robot.perturbed_model(
            preset.inertia_perturbation,
            s.data_seed,
            PLANT_INERTIA_STREAM,
        )?;
        // The preset's friction per joint of the full robot, kept for the joints left free.
        let index: Vec<usize> = nominal
            .joints()
            .iter()
            .map(|j| {
                full.joints()
                    .iter()
                    .position(|f| f.name == j.name)
                    .with_context(|| format!("joint {} of the locked model", j.name))
            })
            .collect::<Result<_>>()?;
        let friction = preset.friction.map(|f| f.simulator(&index));
        let family = CosineFamily {
            centre: robot.cosines()?.centre.clone(),
            frequencies: CosineFamily::draw_frequencies(
                &[("train", s.train), ("val", s.validation), ("test", s.test)],
                n,
                s.low,
                s.high,
                s.data_seed,
            ),
        };
        let (lower, upper) = (nominal.lower_limits(), nominal.upper_limits());
        let spec = |name: &str, scale: f64| family.spec(name, r.beta * scale, &lower, &upper);
        let set = |prefix: &str| -> Result<Vec<Trajectory>> {
            family
                .names()
                .into_iter()
                .filter(|n| n.starts_with(prefix))
                .map(|name| {
                    Ok(spec(name, 1.0)?.plant_trajectory(
                        &model,
                        friction.as_ref(),
                        s.duration,
                        s.data_dt,
                        name.to_string(),
                    )?)
                })
                .collect()
        };
        let train = set("train-")?;
        let validation = set("val-")?;
        let test = set("test-")?;
        let mut references = Vec::new();
        for &scale in &s.scales {
            for name in family
                .names()
                .into_iter()
                .filter(|n| n.starts_with("test-"))
            {
                let mut reference =
                    spec(name, scale)?.exact_reference(s.reference_duration, r.mppi.dt)?;
                reference.label = format!("{name}@{scale}");
                references.push((scale, reference));
            }
        }
        let samples = samples(&train)?;
        let sigma = (0..n)
            .map(|j| {
                let v: Vec<f64> = samples.tau.iter().skip(j).step_by(n).copied().collect();
                let m = v.iter().sum::<f64>() / v.len() as f64;
                let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
                // A joint the data never load still gets some noise to plan with.
                s.noise * sd.max(1e-3)
            })
            .collect();
        Ok(Self {
            robot,
            model,
            friction,
            train,
            validation,
            test,
            references,
            sigma,
        })
    }

    pub(crate) fn n(&self) -> usize {
        self.model.nv()
    }

    /// The row's untrained model configuration: the robot learner's prior, activation and
    /// features for DeLaN, the same network for the FF-NN.
    fn config(&self, s: &Settings, row: MpcRow) -> Result<(ModelConfig, Fit)> {
        let l = &self.robot.learner;
        let network = NetworkConfig {
            n_dof: self.n(),
            width: s.width,
            depth: s.depth,
            activation: l.network.activation,
        };
        let delan = ModelConfig::Delan {
            network,
            features: l.network.features,
            prior: l.prior.clone(),
        };
        Ok(match row {
            MpcRow::DelanInverse => (delan, Fit::Inverse),
            MpcRow::DelanCombined => (delan, Fit::Combined),
            MpcRow::FfnnForward => (ModelConfig::FfnnForward { network }, Fit::Forward),
            other => bail!("mpc: '{other}' is not a learned row"),
        })
    }
}

pub(crate) fn samples(t: &[Trajectory]) -> Result<Samples> {
    let refs: Vec<&Trajectory> = t.iter().collect();
    Ok(Samples::from_trajectories(&refs)?)
}

/// Trains `row` on the robot's training trajectories: the model and its validation score.
fn train_row(
    ctx: &Ctx,
    s: &Settings,
    setup: &Setup,
    row: MpcRow,
    lr: f64,
    seed: u64,
) -> Result<(Model, Option<f64>)> {
    let (config, fit) = setup.config(s, row)?;
    fit_scored(
        ctx,
        &config,
        fit,
        (&samples(&setup.train)?, &samples(&setup.validation)?),
        s.steps,
        lr,
        seed,
    )
    .with_context(|| format!("training {row} on {}", setup.robot.name))
}

/// A fresh model of `config` trained by `fit` on `sets.0` for `steps` gradient steps
/// (batches of 512, the normalised loss), and its validation score on `sets.1` by the same
/// objective: the torque MSE mean_b sum_j (tau_hat - tau)_j^2 for the inverse fit, the
/// acceleration MSE mean_b sum_j (qdd_hat - qdd)_j^2 for the forward and combined fits
/// (None if it is not finite). What mpc and forward-rollout choose each row's rate by.
pub(crate) fn fit_scored(
    ctx: &Ctx,
    config: &ModelConfig,
    fit: Fit,
    sets: (&Samples, &Samples),
    steps: usize,
    lr: f64,
    seed: u64,
) -> Result<(Model, Option<f64>)> {
    let (train, val) = sets;
    let model = Model::new(config, &ctx.catalog.registry, DType::F32, seed)?;
    let cfg = TrainConfig {
        epochs: super::common::epochs_for_steps(steps, train.len(), 512),
        batch_size: 512,
        lr,
        loss: LossKind::Normalized,
        fit,
        seed,
        ..TrainConfig::default()
    };
    delan_core::train(&model, train, None, &cfg, &mut |_| {})?;
    let score = match fit {
        Fit::Inverse => evaluate(&model, val).map(|m| m.torque_mse),
        _ => evaluate_forward(&model, val).map(|m| m.acceleration_mse),
    };
    Ok((model, score.ok().filter(|v| v.is_finite())))
}

/// The rate of `row` on `robot` with the lowest validation score, a failed run scoring
/// +inf (ties: the first in the grid); None if the row was not tuned there.
pub(crate) fn chosen_rate(tuning: &[TuneScore], robot: &str, row: &str) -> Option<f64> {
    tuning
        .iter()
        .filter(|t| t.robot == robot && t.row == row)
        .min_by(|a, b| {
            a.score
                .unwrap_or(f64::INFINITY)
                .total_cmp(&b.score.unwrap_or(f64::INFINITY))
        })
        .map(|t| t.lr)
}

#[derive(Debug)]
struct TuneJob {
    robot: usize,
    row: MpcRow,
    lr: f64,
}

#[derive(Debug)]
struct RunJob {
    robot: usize,
    row: MpcRow,
    seed: u64,
    lr: Option<f64>,
}

/// Tunes every learned row's rate on validation, then runs every row and seed.
pub fn run(ctx: &Ctx) -> Result<Mpc> {
    let s = ctx.profile.mpc.clone();
    s.validate()?;
    let setups: Vec<Setup> = s
        .robots
        .iter()
        .map(|r| Setup::new(ctx, &s, r).with_context(|| format!("mpc robot {}", r.robot)))
        .collect::<Result<_>>()?;
    let learned = &ROWS[..3];
    let mut tune_jobs = Vec::new();
    for robot in 0..setups.len() {
        for &row in learned {
            for &lr in &s.lrs {
                tune_jobs.push(TuneJob { robot, row, lr });
            }
        }
    }
    let tuning: Vec<TuneScore> =
        ctx.par_map("mpc: learning rates on validation", &tune_jobs, |j| {
            let setup = &setups[j.robot];
            let score = train_row(ctx, &s, setup, j.row, j.lr, TUNE_SEED)
                .map(|(_, v)| v)
                .unwrap_or(None);
            Ok(TuneScore {
                robot: setup.robot.name.clone(),
                row: j.row.to_string(),
                lr: j.lr,
                score,
            })
        })?;
    let mut jobs = Vec::new();
    for (robot, setup) in setups.iter().enumerate() {
        for seed in 0..ctx.profile.seeds as u64 {
            for row in ROWS {
                let lr = if learned.contains(&row) {
                    chosen_rate(&tuning, &setup.robot.name, row.name())
                } else {
                    None
                };
                jobs.push(RunJob {
                    robot,
                    row,
                    seed,
                    lr,
                });
            }
        }
    }
    let runs = ctx.par_map("mpc: rows tracking the test cosines", &jobs, |j| {
        run_one(ctx, &s, &setups[j.robot], &s.robots[j.robot], j)
    })?;
    Ok(Mpc {
        settings: s,
        seeds: ctx.profile.seeds,
        tuning,
        runs,
    })
}

fn run_one(
    ctx: &Ctx,
    s: &Settings,
    setup: &Setup,
    r: &RobotSettings,
    j: &RunJob,
) -> Result<MpcRun> {
    let t0 = Instant::now();
    let mut step: Box<dyn ForwardStep> = match j.row {
        MpcRow::AbaTrue => Box::new(rigid(setup.model.clone(), &setup.friction)),
        MpcRow::AbaPerturbed => {
            let mut m = setup.model.clone();
            perturb_inertias(&mut m, s.perturbation, j.seed, MODEL_PERTURBATION_STREAM)?;
            Box::new(rigid(m, &setup.friction))
        }
        row => {
            let lr = j.lr.context("a learned row has a chosen rate")?;
            let (model, _) = train_row(ctx, s, setup, row, lr, j.seed)?;
            Box::new(Predictor::<f64>::new(&model)?)
        }
    };
    let train_seconds = t0.elapsed().as_secs_f64();
    let limits: Vec<f64> = setup.model.joints().iter().map(|j| j.effort).collect();
    let mut tracked = Vec::new();
    for (k, (scale, reference)) in setup.references.iter().enumerate() {
        let mut sc = SimulatorConfig::new(s.plant_dt);
        if let Some(f) = &setup.friction {
            sc = sc.friction(f.clone());
        }
        let mut plant = Simulator::new(setup.model.clone(), sc)?;
        // The same noise for every row at this (seed, reference).
        let mut mppi = Mppi::new(&r.mppi, &setup.sigma, &limits, j.seed * 1000 + k as u64)?;
        let keep = if j.seed == 0 && k % s.test == 0 {
            TRACE_EVERY
        } else {
            0
        };
        let report = track(&mut plant, step.as_mut(), &mut mppi, reference, keep)
            .with_context(|| format!("{} tracking {}", j.row, reference.label))?;
        tracked.push(Tracked {
            scale: *scale,
            report,
        });
    }
    Ok(MpcRun {
        robot: setup.robot.name.clone(),
        row: j.row.to_string(),
        seed: j.seed,
        lr: j.lr,
        train_seconds,
        tracked,
    })
}

/// delan-sim's ABA of `model`, with `friction` if the plant has it: the plant's own
/// forward dynamics qdd = M^-1 (tau - c - g - tau_f(qd)).
pub(crate) fn rigid(model: delan_sim::Model, friction: &Option<Friction>) -> RigidStep {
    let step = RigidStep::new(model);
    match friction {
        Some(f) => step.with_friction(f.clone()),
        None => step,
    }
}

/// A run's score at `scale`: the mean over its references of `field`, +inf if any
/// diverged.
fn score(run: &MpcRun, scale: f64, field: fn(&TrackReport) -> Option<f64>) -> f64 {
    let v: Vec<f64> = run
        .tracked
        .iter()
        .filter(|t| t.scale == scale)
        .map(|t| field(&t.report).unwrap_or(f64::INFINITY))
        .collect();
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn q_err(r: &TrackReport) -> Option<f64> {
    r.q_mse
}

fn effort(r: &TrackReport) -> Option<f64> {
    r.effort
}

/// `field` at `scale` per seed for (robot, row).
fn per_seed(
    m: &Mpc,
    robot: &str,
    row: MpcRow,
    scale: f64,
    field: fn(&TrackReport) -> Option<f64>,
) -> Vec<f64> {
    by_seed(m.seeds, |seed| {
        m.runs
            .iter()
            .find(|r| r.robot == robot && r.row == row.name() && r.seed == seed)
            .map(|r| score(r, scale, field))
    })
}

fn robots(m: &Mpc) -> Vec<String> {
    m.settings.robots.iter().map(|r| r.robot.clone()).collect()
}

/// Per robot: the tracking error and the control cost over the velocity scale per row
/// (median and 5-95 % of the seeds), and joint 0 of the first test reference at 1x as
/// tracked by each row (seed 0).
pub fn plot(m: &Mpc, path: &Path) -> Result<()> {
    let mut panels = Vec::new();
    for robot in robots(m) {
        for (what, field, unit) in [
            (
                "tracking error",
                q_err as fn(&TrackReport) -> Option<f64>,
                "rad^2",
            ),
            ("control cost", effort, "(N m)^2"),
        ] {
            let series = ROWS
                .iter()
                .map(|row| {
                    let pts: Vec<_> = m
                        .settings
                        .scales
                        .iter()
                        .map(|&x| {
                            let v: Vec<f64> = per_seed(m, &robot, *row, x, field)
                                .into_iter()
                                .map(|v| v.min(1e6))
                                .collect();
                            band_point(x, &v)
                        })
                        .collect();
                    let s = Series::line(
                        row.name(),
                        row_color(*row),
                        pts.iter().map(|p| (p.0, p.1.max(1e-9))).collect(),
                    )
                    .with_markers();
                    if !row.learns() {
                        s.dashed()
                    } else {
                        s.with_band(
                            pts.iter()
                                .map(|p| (p.0, p.2.max(1e-9), p.3.max(1e-9)))
                                .collect(),
                        )
                    }
                })
                .collect();
            panels.push(Panel {
                title: format!("{robot}: {what} (capped at 1e6)"),
                x_label: "velocity scale".into(),
                y_label: format!("{what}, {unit}"),
                log_y: true,
                series,
                ..Panel::default()
            });
        }
        let mut traces = Vec::new();
        for row in ROWS {
            let Some(t) = m
                .runs
                .iter()
                .find(|r| r.robot == robot && r.row == row.name() && r.seed == 0)
                .and_then(|r| r.tracked.first())
            else {
                continue;
            };
            let rep = &t.report;
            let n = rep.q.len() / rep.t.len().max(1);
            if traces.is_empty() {
                traces.push(
                    Series::line(
                        "reference",
                        colors::TRUTH,
                        rep.t
                            .iter()
                            .zip(rep.q_ref.iter().step_by(n.max(1)))
                            .map(|(a, b)| (*a, *b))
                            .collect(),
                    )
                    .dashed(),
                );
            }
            traces.push(Series::line(
                row.name(),
                row_color(row),
                rep.t
                    .iter()
                    .zip(rep.q.iter().step_by(n.max(1)))
                    .map(|(a, b)| (*a, *b))
                    .collect(),
            ));
        }
        panels.push(Panel {
            title: format!("{robot}: joint 0 on {} (seed 0)", first_label(m, &robot)),
            x_label: "t, s".into(),
            y_label: "q_0, rad".into(),
            log_y: false,
            series: traces,
            ..Panel::default()
        });
    }
    plot::line_figure(
        path,
        &format!(
            "MPPI with learned and rigid-body forward models (thesis 5.7); median, 5-95 % of {} seeds",
            m.seeds
        ),
        &panels,
        3,
        (640, 460),
    )
}

fn first_label(m: &Mpc, robot: &str) -> String {
    m.runs
        .iter()
        .find(|r| r.robot == robot)
        .and_then(|r| r.tracked.first())
        .map(|t| t.report.label.clone())
        .unwrap_or_default()
}

fn row_color(row: MpcRow) -> plot::RGBColor {
    match row {
        MpcRow::DelanInverse => colors::DELAN,
        MpcRow::DelanCombined => colors::ORANGE,
        MpcRow::FfnnForward => colors::FFNN,
        MpcRow::AbaTrue => colors::TRUTH,
        MpcRow::AbaPerturbed => colors::RNE,
    }
}

/// Per robot, gated on the true model tracking within `true_model_max` at 1x: the derived
/// forward model is usable (DeLaN-inverse within `usable_factor` of the perturbed rigid
/// body at 1x); it beats the forward-trained FF-NN at every scale; the combined loss
/// improves on it at every scale.
pub fn claims(m: &Mpc) -> Vec<Claim> {
    let s = &m.settings;
    let mut out = Vec::new();
    for robot in robots(m) {
        let v = |row: MpcRow, scale: f64| per_seed(m, &robot, row, scale, q_err);
        let truth = median(&v(MpcRow::AbaTrue, 1.0));
        // Not below (rather than at or above): a NaN median also fails the gate.
        let below = truth < s.true_model_max;
        let gate = (!below).then(|| {
            format!(
                "MPPI with the true model (aba-true) tracks {robot} at 1x with error {} rad^2, \
                 not below {}: the controller, not the models, would decide",
                sig(truth),
                sig(s.true_model_max)
            )
        });
        let ratio = |a: MpcRow, b: MpcRow, scale: f64| {
            let (x, y) = (v(a, scale), v(b, scale));
            paired_bootstrap(m.seeds, move |pick| {
                median_at(&x, pick) / median_at(&y, pick)
            })
        };
        let table = |row: MpcRow| {
            s.scales
                .iter()
                .map(|&x| format!("{x}x {}", sig(median(&v(row, x)))))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let measured = format!(
            "{robot}, median over {} seeds of the tracking error (rad^2): DeLaN inverse {}; DeLaN combined {}; FF-NN forward {}; ABA true {}; ABA {}%-perturbed {}",
            m.seeds,
            table(MpcRow::DelanInverse),
            table(MpcRow::DelanCombined),
            table(MpcRow::FfnnForward),
            table(MpcRow::AbaTrue),
            s.perturbation * 100.0,
            table(MpcRow::AbaPerturbed),
        );
        let usable = Claim::judged(
            "mpc",
            &format!(
                "{robot}: the forward model derived from an inverse-trained DeLaN is usable for model-predictive control: its tracking error at 1x is at most {}x the {}%-perturbed rigid-body model's (5.7)",
                sig(s.usable_factor),
                s.perturbation * 100.0
            ),
            measured.clone(),
            vec![Test::new(
                "DeLaN inverse / ABA perturbed at 1x",
                ratio(MpcRow::DelanInverse, MpcRow::AbaPerturbed, 1.0),
                Criterion::AtMost(s.usable_factor),
            )],
        );
        let versatile = Claim::judged(
            "mpc",
            &format!("{robot}: the inverse-trained DeLaN's forward model tracks at least as well as an FF-NN trained on forward data, at every velocity scale (5.7: \"another major advantage of DeLaN\")"),
            measured.clone(),
            s.scales
                .iter()
                .map(|&x| {
                    Test::new(
                        format!("DeLaN inverse / FF-NN forward at {x}x"),
                        ratio(MpcRow::DelanInverse, MpcRow::FfnnForward, x),
                        Criterion::AtMost(1.0),
                    )
                })
                .collect(),
        );
        let combined = Claim::judged(
            "mpc",
            &format!("{robot}: training DeLaN with the combined (torque + acceleration) loss tracks at least as well as the inverse loss alone, at every velocity scale"),
            measured,
            s.scales
                .iter()
                .map(|&x| {
                    Test::new(
                        format!("DeLaN combined / DeLaN inverse at {x}x"),
                        ratio(MpcRow::DelanCombined, MpcRow::DelanInverse, x),
                        Criterion::AtMost(1.0),
                    )
                })
                .collect(),
        );
        out.extend(Claim::gated(vec![usable, versatile, combined], gate));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> Settings {
        toml::from_str::<super::super::Profile>(super::super::PROFILES[2].1)
            .expect("the test profile parses")
            .mpc
    }

    fn report(q: Option<f64>) -> TrackReport {
        TrackReport {
            label: "x".into(),
            control_steps: 10,
            q_mse: q,
            qd_mse: q,
            effort: Some(1.0),
            plan_failures: 0,
            diverged_at: None,
            plan_ms: 0.0,
            t: Vec::new(),
            q: Vec::new(),
            q_ref: Vec::new(),
        }
    }

    /// Runs with these errors per row at 1x and 2x, three seeds.
    fn mpc(errors: &[(MpcRow, f64, Option<f64>)]) -> Mpc {
        let mut s = settings();
        s.robots.truncate(1);
        s.scales = vec![1.0, 2.0];
        let robot = s.robots[0].robot.clone();
        let runs = errors
            .iter()
            .flat_map(|(row, e1, e2)| {
                let robot = robot.clone();
                (0..3).map(move |seed| MpcRun {
                    robot: robot.clone(),
                    row: row.to_string(),
                    seed,
                    lr: None,
                    train_seconds: 0.0,
                    tracked: vec![
                        Tracked {
                            scale: 1.0,
                            report: report(Some(*e1 * (1.0 + 0.01 * seed as f64))),
                        },
                        Tracked {
                            scale: 2.0,
                            report: report(e2.map(|e| e * (1.0 + 0.01 * seed as f64))),
                        },
                    ],
                })
            })
            .collect();
        Mpc {
            settings: s,
            seeds: 3,
            tuning: Vec::new(),
            runs,
        }
    }

    #[test]
    fn verdicts_follow_the_ratios_and_a_diverged_run_loses() {
        let m = mpc(&[
            (MpcRow::DelanInverse, 2e-3, Some(1e-2)),
            (MpcRow::DelanCombined, 1e-3, Some(5e-3)),
            (MpcRow::FfnnForward, 4e-3, None),
            (MpcRow::AbaTrue, 1e-4, Some(2e-4)),
            (MpcRow::AbaPerturbed, 1.5e-3, Some(3e-3)),
        ]);
        let c = claims(&m);
        assert_eq!(c.len(), 3);
        assert!(
            c.iter().all(|c| c.held && c.set_up_failed.is_none()),
            "{c:#?}"
        );
        // DeLaN-inverse 4x the perturbed model: not usable at the test profile's factor.
        let m = mpc(&[
            (
                MpcRow::DelanInverse,
                6e-3 * settings().usable_factor,
                Some(1e-2),
            ),
            (MpcRow::DelanCombined, 1e-2, Some(5e-2)),
            (MpcRow::FfnnForward, 4e-3, Some(1e-3)),
            (MpcRow::AbaTrue, 1e-4, Some(2e-4)),
            (MpcRow::AbaPerturbed, 1.5e-3, Some(3e-3)),
        ]);
        let c = claims(&m);
        assert!(c.iter().all(|c| !c.held), "{c:#?}");
    }

    #[test]
    fn a_controller_that_fails_with_the_true_model_cannot_judge() {
        let bad = settings().true_model_max * 2.0;
        let m = mpc(&[
            (MpcRow::DelanInverse, 2e-3, Some(1e-2)),
            (MpcRow::DelanCombined, 1e-3, Some(5e-3)),
            (MpcRow::FfnnForward, 4e-3, Some(1e-2)),
            (MpcRow::AbaTrue, bad, Some(bad)),
            (MpcRow::AbaPerturbed, 1.5e-3, Some(3e-3)),
        ]);
        let c = claims(&m);
        assert!(c.iter().all(|c| c.set_up_failed.is_some()), "{c:#?}");
    }

    #[test]
    fn settings_are_checked() {
        assert!(settings().validate().is_ok());
        let mut s = settings();
        s.scales = vec![2.0];
        assert!(s.validate().is_err());
        let mut s = settings();
        s.lrs.clear();
        assert!(s.validate().is_err());
        let mut s = settings();
        s.robots[0].mppi.samples = 1;
        let e = format!("{:#}", s.validate().unwrap_err());
        assert!(e.contains("mppi.samples"), "{e}");
    }
}
