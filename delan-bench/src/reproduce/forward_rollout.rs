//! `forward-rollout` (issue 30): how far each learned forward model's rollout drifts from
//! the measured motion. A window of a held-out test trajectory is replayed through the
//! model's forward dynamics qdd = f(q, qd, tau) from its measured initial state under its
//! measured torques (held over each sample period), integrated by RK4 (the public code's
//! integrator) with the samples' step, and compared with the measured state after
//! k = 1, 10, ..., `steps` steps ([`delan_core::rollout::evaluate_rollouts`], the windows of
//! `delan eval --rollout`):
//!
//! ```text
//! e_q(k)  = mean_w sum_j (q_hat_j(k) - q_j(k))^2      (rad^2)
//! e_qd(k) = mean_w sum_j (qd_hat_j(k) - qd_j(k))^2    ((rad/s)^2)
//! ```
//!
//! the squared Euclidean norm of the joint-space error, averaged over every window w of the
//! test trajectories. A window whose state stops being finite within k steps has an
//! infinite error, so a run with one such window scores +inf at k (its count is reported
//! per horizon, never dropped); the rows are compared by the median over seeds, with a
//! paired seed-bootstrap 95 % interval ([`super::stats`]).
//!
//! Rows, each trained on the data set's training trajectories at its own learning rate:
//!
//! - `delan`: the thesis' DeLaN (the primary row: thesis prior, ReLU hidden layers), trained
//!   on the torque (its natural inverse fit), its forward model derived from H, c, g;
//! - `delan-energy`, `delan-friction`: the additional priors (SoftPlus hidden layers, as
//!   everywhere), inverse fit;
//! - `delan-hamiltonian`: the structured Hamiltonian prior, trained on the acceleration (the
//!   forward fit). Its natural direction is the forward one: the prior parametrises M^-1, so
//!   qdd = M^-1 (tau - c - g) needs no solve while its torque needs one with M^-1, and the
//!   HNN it transcribes is fitted to the state derivative;
//! - `ffnn-forward`: an FF-NN of the same size trained on forward data, (q, qd, tau) -> qdd;
//! - `aba-true`: delan-sim's ABA of the data's own rigid body (and friction): the floor the
//!   sampling itself sets (a torque held over each sample, RK4's step), run once.
//!
//! Each learned row's rate is chosen from `[mpc]`'s grid on validation trajectories by its
//! own training objective (mpc's [`fit_scored`]), with mpc's tuning seed, which no scored run
//! uses; every row gets the same grid. Data sets: the 2-dof characters (`--data`), trained
//! on every character but offline-validation's test characters and this experiment's
//! validation characters; and the WAM plant exactly as mpc builds it (`[mpc]`'s robot of
//! that name: its cosines, friction and inertia perturbation, training, validation and test
//! cosines apart). Budgets (gradient steps, width, depth, rate grid) are `[mpc]`'s.
use super::common::{learner_untuned, two_link_model};
use super::mpc::{self, chosen_rate, fit_scored, samples, TuneScore, TUNE_SEED};
use super::plot::{self, colors, Panel, Series};
use super::report::{Claim, Test};
use super::row::Row;
use super::stats::{band_point, by_seed, median, median_at, paired_bootstrap, sig, Criterion};
use super::Ctx;
use anyhow::{bail, Context, Result};
use delan_core::rollout::{evaluate_rollouts, ForwardStep, Integrator, ModelStep};
use delan_core::rollout::{RolloutMetrics, RolloutOptions};
use delan_core::train::Fit;
use delan_core::{ModelConfig, NetworkConfig, Samples, Trajectory};
use delan_sim::Friction;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

/// The profile's `[forward_rollout]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// The robot of `[mpc.robots]` whose plant, cosines and budgets the second data set is.
    pub robot: String,
    /// Priors of the DeLaN rows beside the primary row's thesis prior.
    pub priors: Vec<String>,
    /// Characters held out of training to choose the rates on (none a test character).
    pub validation: Vec<String>,
    /// Steps of a window, the longest horizon: errors after 1, 10, ..., `steps` steps.
    pub steps: usize,
    /// A window starts every this many samples.
    pub stride: usize,
    pub integrator: Integrator,
    /// Claim, per data set: FF-NN / DeLaN median position error after `steps` steps must
    /// be above this.
    pub ratio_min: f64,
}

impl Settings {
    /// Rejects settings the experiment cannot run or judge, naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.steps == 0 || self.steps > 10_000 || self.stride == 0 {
            bail!("forward_rollout.steps must be 1 to 10,000 and stride at least 1");
        }
        if self.priors.iter().any(|p| p == "thesis") {
            bail!("forward_rollout.priors: the thesis prior is the primary row already");
        }
        if self.validation.is_empty() {
            bail!("forward_rollout.validation must name at least one character");
        }
        if let Some(c) = self
            .validation
            .iter()
            .find(|c| super::splits::OFFLINE_VALIDATION_TEST.contains(&c.as_str()))
        {
            bail!("forward_rollout.validation: '{c}' is a test character");
        }
        if !(self.ratio_min.is_finite() && self.ratio_min > 0.0) {
            bail!("forward_rollout.ratio_min must be positive");
        }
        Ok(())
    }
}

/// One row of the experiment.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum RolloutRow {
    /// A DeLaN row of the learning experiments' vocabulary (`delan`, `delan-<prior>`).
    Delan(Row),
    /// `ffnn-forward`: the FF-NN trained on the acceleration.
    FfnnForward,
    /// `aba-true`: ABA of the data's own rigid body.
    AbaTrue,
}

impl RolloutRow {
    /// The rows of `s`, in table order: the primary DeLaN, the priors', the FF-NN, the
    /// truth.
    fn all(s: &Settings) -> Vec<RolloutRow> {
        std::iter::once(RolloutRow::Delan(Row::Delan))
            .chain(s.priors.iter().map(|p| RolloutRow::Delan(Row::delan(p))))
            .chain([RolloutRow::FfnnForward, RolloutRow::AbaTrue])
            .collect()
    }

    /// The training objective: the forward fit for the FF-NN and the Hamiltonian prior
    /// (whose direct map is the forward one), the inverse fit for the Lagrangian priors.
    fn fit(&self) -> Fit {
        match self {
            RolloutRow::Delan(r) if r.is("delan-hamiltonian") => Fit::Forward,
            RolloutRow::Delan(_) => Fit::Inverse,
            _ => Fit::Forward,
        }
    }

    fn learns(&self) -> bool {
        *self != RolloutRow::AbaTrue
    }

    fn color(&self) -> plot::RGBColor {
        match self {
            RolloutRow::Delan(r) => colors::row(r),
            RolloutRow::FfnnForward => colors::FFNN,
            RolloutRow::AbaTrue => colors::TRUTH,
        }
    }

    /// The legend's name: the row and its fit.
    fn label(&self) -> String {
        match self {
            RolloutRow::Delan(r) => format!(
                "{} ({})",
                plot::row_label(r),
                if self.fit() == Fit::Inverse {
                    "inverse fit"
                } else {
                    "forward fit"
                }
            ),
            RolloutRow::FfnnForward => "FF-NN forward".into(),
            RolloutRow::AbaTrue => "ABA true".into(),
        }
    }
}

impl std::fmt::Display for RolloutRow {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RolloutRow::Delan(r) => write!(f, "{r}"),
            RolloutRow::FfnnForward => f.write_str("ffnn-forward"),
            RolloutRow::AbaTrue => f.write_str("aba-true"),
        }
    }
}

/// The errors of one run after `steps` steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Horizon {
    pub steps: usize,
    /// e_q and e_qd over the windows still finite then; None if none was.
    pub q_mse: Option<f64>,
    pub qd_mse: Option<f64>,
    /// Windows whose state stopped being finite within `steps` steps.
    pub diverged: usize,
}

/// One row on one data set with one seed (`aba-true`: once, seed 0).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RolloutRun {
    pub data: String,
    pub row: String,
    pub seed: u64,
    /// The learning rate it trained with (learned rows).
    pub lr: Option<f64>,
    pub train_seconds: f64,
    pub windows: usize,
    pub horizons: Vec<Horizon>,
}

impl RolloutRun {
    /// e_q (`velocity` false) or e_qd after `steps` steps: +inf if a window diverged by
    /// then (its error is not finite, so neither is the mean over all windows).
    fn error(&self, steps: usize, velocity: bool) -> Option<f64> {
        let h = self.horizons.iter().find(|h| h.steps == steps)?;
        if h.diverged > 0 {
            return Some(f64::INFINITY);
        }
        let e = if velocity { h.qd_mse } else { h.q_mse };
        Some(e.unwrap_or(f64::INFINITY))
    }
}

/// One data set's description in the results.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DataInfo {
    pub name: String,
    pub train: Vec<String>,
    pub validation: Vec<String>,
    pub test: Vec<String>,
    /// Sample period of the test trajectories, s (the rollout's step).
    pub dt: f64,
}

/// The `forward-rollout` experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ForwardRollout {
    pub settings: Settings,
    /// `[mpc]`'s budgets and data settings, which this experiment ran with.
    pub mpc: mpc::Settings,
    pub seeds: usize,
    pub data: Vec<DataInfo>,
    /// Each row's model configuration per data set, (data, row, config).
    pub configs: Vec<(String, String, ModelConfig)>,
    pub tuning: Vec<TuneScore>,
    pub runs: Vec<RolloutRun>,
}

/// A data set ready to train on and replay.
struct DataSet {
    name: String,
    train: Samples,
    validation: Samples,
    test: Vec<Trajectory>,
    /// The data's own rigid body and friction, for `aba-true`.
    truth: (delan_sim::Model, Option<Friction>),
    info: DataInfo,
    /// Per learned row (in [`RolloutRow::all`] order), its model configuration.
    configs: Vec<(RolloutRow, ModelConfig)>,
}

fn labels(t: &[&Trajectory]) -> Vec<String> {
    t.iter().map(|t| t.label.clone()).collect()
}

/// `config` with `[mpc]`'s width and depth, so both data sets train networks of one size.
fn sized(mut config: ModelConfig, s: &mpc::Settings) -> ModelConfig {
    if let ModelConfig::Delan { network, .. }
    | ModelConfig::Ffnn { network }
    | ModelConfig::FfnnForward { network } = &mut config
    {
        network.width = s.width;
        network.depth = s.depth;
    }
    config
}

/// The characters: offline-validation's test characters, this experiment's validation
/// characters, the rest trained on; the models those of the offline 2-dof experiments.
fn characters(ctx: &Ctx, s: &Settings, m: &mpc::Settings, rows: &[RolloutRow]) -> Result<DataSet> {
    let test_names = super::splits::OFFLINE_VALIDATION_TEST;
    let (rest, test) = ctx.data.split_by_labels(&test_names)?;
    let (train, validation): (Vec<&Trajectory>, Vec<&Trajectory>) = rest
        .into_iter()
        .partition(|t| !s.validation.contains(&t.label));
    if validation.len() != s.validation.len() {
        bail!(
            "forward_rollout.validation: {:?} not all in {}",
            s.validation,
            ctx.data_path.display()
        );
    }
    let mut configs = Vec::new();
    for row in rows.iter().filter(|r| r.learns()) {
        let config = match row {
            RolloutRow::Delan(r) => two_link_model(&ctx.catalog, r)?,
            _ => match two_link_model(&ctx.catalog, &Row::Ffnn)? {
                ModelConfig::Ffnn { network } => ModelConfig::FfnnForward { network },
                other => bail!("the 2-dof FF-NN is {other:?}"),
            },
        };
        configs.push((row.clone(), sized(config, m)));
    }
    let dt = test
        .first()
        .and_then(|t| t.t.as_ref())
        .map_or(f64::NAN, |t| t[1] - t[0]);
    let arm = ctx.catalog.robot("two-link")?.model()?;
    Ok(DataSet {
        name: "characters".into(),
        train: Samples::from_trajectories(&train)?,
        validation: Samples::from_trajectories(&validation)?,
        info: DataInfo {
            name: "characters".into(),
            train: labels(&train),
            validation: labels(&validation),
            test: labels(&test),
            dt,
        },
        test: test.into_iter().cloned().collect(),
        truth: (arm, None),
        configs,
    })
}

/// The WAM plant as mpc builds it; the models those of mpc (the robot learner's features
/// and mass-matrix settings), each row's prior and hidden layers as in the online
/// experiments ([`learner_untuned`]).
fn plant(ctx: &Ctx, s: &Settings, m: &mpc::Settings, rows: &[RolloutRow]) -> Result<DataSet> {
    let r = m
        .robots
        .iter()
        .find(|r| r.robot == s.robot)
        .with_context(|| format!("forward_rollout.robot '{}' is not in [mpc.robots]", s.robot))?;
    let setup = mpc::Setup::new(ctx, m, r)?;
    let n = setup.n();
    let mut configs = Vec::new();
    for row in rows.iter().filter(|r| r.learns()) {
        let learner_row = match row {
            RolloutRow::Delan(r) => r.clone(),
            _ => Row::Ffnn,
        };
        let l = learner_untuned(&ctx.catalog, &ctx.profile, &s.robot, &learner_row)?;
        let network = NetworkConfig {
            n_dof: n,
            width: m.width,
            depth: m.depth,
            activation: l.network.activation,
        };
        let config = match row {
            RolloutRow::Delan(_) => ModelConfig::Delan {
                network,
                features: l.network.features,
                prior: l.prior,
            },
            _ => ModelConfig::FfnnForward { network },
        };
        configs.push((row.clone(), config));
    }
    let refs = |t: &[Trajectory]| t.iter().map(|t| t.label.clone()).collect::<Vec<_>>();
    Ok(DataSet {
        name: setup.robot.name.clone(),
        train: samples(&setup.train)?,
        validation: samples(&setup.validation)?,
        info: DataInfo {
            name: setup.robot.name.clone(),
            train: refs(&setup.train),
            validation: refs(&setup.validation),
            test: refs(&setup.test),
            dt: m.data_dt,
        },
        test: setup.test.clone(),
        truth: (setup.model.clone(), setup.friction.clone()),
        configs,
    })
}

#[derive(Debug)]
struct TuneJob {
    data: usize,
    row: RolloutRow,
    lr: f64,
}

/// The seed last: tools/manifest.py reads a run's seed from the end of its item's text.
#[derive(Debug)]
struct RunJob {
    data: usize,
    row: RolloutRow,
    lr: Option<f64>,
    seed: u64,
}

impl DataSet {
    fn config(&self, row: &RolloutRow) -> Result<&ModelConfig> {
        self.configs
            .iter()
            .find(|(r, _)| r == row)
            .map(|(_, c)| c)
            .with_context(|| format!("no model configuration for {row}"))
    }
}

/// Tunes every learned row's rate on validation, then trains every row and seed and
/// replays the test windows through it.
pub fn run(ctx: &Ctx) -> Result<ForwardRollout> {
    let s = ctx.profile.forward_rollout.clone();
    s.validate()?;
    let m = ctx.profile.mpc.clone();
    m.validate()?;
    let rows = RolloutRow::all(&s);
    let sets = [
        characters(ctx, &s, &m, &rows).context("forward-rollout: the characters")?,
        plant(ctx, &s, &m, &rows).with_context(|| format!("forward-rollout: {}", s.robot))?,
    ];
    let learned: Vec<&RolloutRow> = rows.iter().filter(|r| r.learns()).collect();
    let mut tune_jobs = Vec::new();
    for data in 0..sets.len() {
        for row in &learned {
            for &lr in &m.lrs {
                tune_jobs.push(TuneJob {
                    data,
                    row: (*row).clone(),
                    lr,
                });
            }
        }
    }
    let tuning: Vec<TuneScore> = ctx.par_map(
        "forward-rollout: learning rates on validation",
        &tune_jobs,
        |j| {
            let d = &sets[j.data];
            let score = fit_scored(
                ctx,
                d.config(&j.row)?,
                j.row.fit(),
                (&d.train, &d.validation),
                m.steps,
                j.lr,
                TUNE_SEED,
            )
            .map(|(_, v)| v)
            .unwrap_or(None);
            Ok(TuneScore {
                robot: d.name.clone(),
                row: j.row.to_string(),
                lr: j.lr,
                score,
            })
        },
    )?;
    let mut jobs = Vec::new();
    for (data, d) in sets.iter().enumerate() {
        jobs.push(RunJob {
            data,
            row: RolloutRow::AbaTrue,
            seed: 0,
            lr: None,
        });
        for seed in 0..ctx.profile.seeds as u64 {
            for row in &learned {
                jobs.push(RunJob {
                    data,
                    row: (*row).clone(),
                    seed,
                    lr: chosen_rate(&tuning, &d.name, &row.to_string()),
                });
            }
        }
    }
    let opts = RolloutOptions {
        steps: s.steps,
        stride: s.stride,
        integrator: s.integrator,
        dt: None,
    };
    let runs = ctx.par_map(
        "forward-rollout: rows replaying the test windows",
        &jobs,
        |j| {
            let d = &sets[j.data];
            let t0 = Instant::now();
            let test: Vec<&Trajectory> = d.test.iter().collect();
            let (metrics, train_seconds) = match &j.row {
                RolloutRow::AbaTrue => {
                    let mut step = mpc::rigid(d.truth.0.clone(), &d.truth.1);
                    (replay(&mut step, &test, &opts)?, 0.0)
                }
                row => {
                    let lr = j.lr.context("a learned row has a chosen rate")?;
                    let (model, _) = fit_scored(
                        ctx,
                        d.config(row)?,
                        row.fit(),
                        (&d.train, &d.validation),
                        m.steps,
                        lr,
                        j.seed,
                    )
                    .with_context(|| format!("training {row} on {}", d.name))?;
                    let train_seconds = t0.elapsed().as_secs_f64();
                    (
                        replay(&mut ModelStep::new(&model)?, &test, &opts)?,
                        train_seconds,
                    )
                }
            };
            Ok(RolloutRun {
                data: d.name.clone(),
                row: j.row.to_string(),
                seed: j.seed,
                lr: j.lr,
                train_seconds,
                windows: metrics.windows,
                horizons: metrics
                    .horizons
                    .iter()
                    .map(|h| Horizon {
                        steps: h.steps,
                        q_mse: h.q_mse.is_finite().then_some(h.q_mse),
                        qd_mse: h.qd_mse.is_finite().then_some(h.qd_mse),
                        diverged: h.diverged,
                    })
                    .collect(),
            })
        },
    )?;
    let configs = sets
        .iter()
        .flat_map(|d| {
            d.configs
                .iter()
                .map(|(r, c)| (d.name.clone(), r.to_string(), c.clone()))
        })
        .collect();
    Ok(ForwardRollout {
        settings: s,
        mpc: m,
        seeds: ctx.profile.seeds,
        data: sets.into_iter().map(|d| d.info).collect(),
        configs,
        tuning,
        runs,
    })
}

fn replay(
    step: &mut dyn ForwardStep,
    test: &[&Trajectory],
    opts: &RolloutOptions,
) -> Result<RolloutMetrics> {
    evaluate_rollouts(step, test, opts).context("replaying the test windows")
}

/// The horizons of the results: 1, 10, ..., `steps`.
fn horizons(f: &ForwardRollout) -> Vec<usize> {
    delan_core::rollout::eval::horizons(f.settings.steps)
}

/// e_q or e_qd after `steps` steps per seed for (data, row); `aba-true`'s one run stands
/// for every seed (it is deterministic).
fn per_seed(
    f: &ForwardRollout,
    data: &str,
    row: &RolloutRow,
    steps: usize,
    velocity: bool,
) -> Vec<f64> {
    let name = row.to_string();
    by_seed(f.seeds, |seed| {
        let seed = if row.learns() { seed } else { 0 };
        f.runs
            .iter()
            .find(|r| r.data == data && r.row == name && r.seed == seed)
            .and_then(|r| r.error(steps, velocity))
    })
}

/// Windows that diverged by `steps` steps, summed over the row's runs, and the windows
/// replayed.
fn diverged(f: &ForwardRollout, data: &str, row: &RolloutRow, steps: usize) -> (usize, usize) {
    let name = row.to_string();
    f.runs
        .iter()
        .filter(|r| r.data == data && r.row == name)
        .fold((0, 0), |(d, w), r| {
            let h = r.horizons.iter().find(|h| h.steps == steps);
            (d + h.map_or(r.windows, |h| h.diverged), w + r.windows)
        })
}

fn rows_of(f: &ForwardRollout) -> Vec<RolloutRow> {
    RolloutRow::all(&f.settings)
}

/// Per data set, e_q and e_qd over the horizon per row: the median and 5-95 % of the
/// seeds, on a log axis (diverged runs capped at 1e6).
pub fn plot(f: &ForwardRollout, path: &Path) -> Result<()> {
    let hs = horizons(f);
    let mut panels = Vec::new();
    for d in &f.data {
        for (what, velocity, unit) in [
            ("position", false, "rad^2"),
            ("velocity", true, "(rad/s)^2"),
        ] {
            let series = rows_of(f)
                .iter()
                .map(|row| {
                    let pts: Vec<_> = hs
                        .iter()
                        .enumerate()
                        .map(|(i, &k)| {
                            let v: Vec<f64> = per_seed(f, &d.name, row, k, velocity)
                                .into_iter()
                                .map(|v| v.min(1e6))
                                .collect();
                            band_point(i as f64, &v)
                        })
                        .collect();
                    let floor = |v: f64| v.max(1e-14);
                    let s = Series::line(
                        row.label(),
                        row.color(),
                        pts.iter().map(|p| (p.0, floor(p.1))).collect(),
                    )
                    .with_markers();
                    if row.learns() {
                        s.with_band(pts.iter().map(|p| (p.0, floor(p.2), floor(p.3))).collect())
                    } else {
                        s.dashed()
                    }
                })
                .collect();
            panels.push(Panel {
                title: format!("{}: {what} error (capped at 1e6)", d.name),
                x_label: format!("steps of {} s", sig(d.dt)),
                y_label: format!("mean sum_j error_j^2, {unit}"),
                log_y: true,
                series,
                categories: hs.iter().map(|k| k.to_string()).collect(),
                ..Panel::default()
            });
        }
    }
    plot::line_figure(
        path,
        &format!(
            "Rollout error of the forward models ({}), test windows under measured torques; median, 5-95 % of {} seeds",
            f.settings.integrator, f.seeds
        ),
        &panels,
        2,
        (640, 460),
    )
}

/// The median over seeds with its paired-bootstrap interval, "m [lo, hi]".
fn cell(v: &[f64], seeds: usize) -> String {
    let iv = paired_bootstrap(seeds, |pick| median_at(v, pick));
    format!("{} [{}, {}]", sig(iv.estimate), sig(iv.low), sig(iv.high))
}

/// The section of REPORT.md: the rows' settings and, per data set, the errors after each
/// horizon per row (median over seeds [95 % interval]) with the diverged windows.
pub fn table(f: &ForwardRollout) -> String {
    let hs = horizons(f);
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Errors: e_q(k) = mean over the test windows of sum_j (q_hat_j - q_j)^2 after k \
         steps (rad^2), e_qd(k) likewise for the velocities ((rad/s)^2); windows of {} steps \
         every {} samples, {} with the samples' step, the measured torque held over each. A \
         run with a window diverged (state not finite) by k steps scores +inf at k. Cells: \
         median over {} seeds [paired-bootstrap 95 % interval]; `aba-true` is one \
         deterministic run. Rates chosen from {:?} on the validation trajectories by each \
         row's own objective (torque MSE for the inverse fit, acceleration MSE for the \
         forward fit), tuning seed {TUNE_SEED}; {} gradient steps, batch 512.\n",
        f.settings.steps, f.settings.stride, f.settings.integrator, f.seeds, f.mpc.lrs, f.mpc.steps
    );
    for d in &f.data {
        let _ = writeln!(
            md,
            "**{}** (dt {} s): trained on {}; validation {}; test {}.\n",
            d.name,
            sig(d.dt),
            d.train.join(", "),
            d.validation.join(", "),
            d.test.join(", ")
        );
        for (data, row, config) in f.configs.iter().filter(|c| c.0 == d.name) {
            let lr = f
                .runs
                .iter()
                .find(|r| &r.data == data && &r.row == row)
                .and_then(|r| r.lr)
                .map_or("none".to_string(), sig);
            let fit = rows_of(f)
                .into_iter()
                .find(|r| &r.to_string() == row)
                .map(|r| r.fit());
            let _ = writeln!(
                md,
                "- `{row}`: {:?} fit, lr {lr}, {}",
                fit.unwrap_or_default(),
                serde_json::to_string(config).unwrap_or_default()
            );
        }
        let _ = writeln!(
            md,
            "- `aba-true`: delan-sim's ABA of the data's rigid body{}.\n",
            if d.name == "characters" {
                " (two-link, which reproduces the characters' torques)"
            } else {
                " with the plant's friction"
            }
        );
        let head: Vec<String> = hs
            .iter()
            .map(|k| format!("e_q({k})"))
            .chain(hs.iter().map(|k| format!("e_qd({k})")))
            .collect();
        let _ = writeln!(
            md,
            "| row | {} | diverged windows by {} steps |\n|---|{}---|",
            head.join(" | "),
            hs.iter()
                .map(|k| k.to_string())
                .collect::<Vec<_>>()
                .join(" / "),
            "---|".repeat(head.len())
        );
        for row in rows_of(f) {
            let cells: Vec<String> = [false, true]
                .iter()
                .flat_map(|&v| hs.iter().map(move |&k| (k, v)).collect::<Vec<_>>())
                .map(|(k, v)| cell(&per_seed(f, &d.name, &row, k, v), f.seeds))
                .collect();
            let div: Vec<String> = hs
                .iter()
                .map(|&k| diverged(f, &d.name, &row, k).0.to_string())
                .collect();
            let (_, windows) = diverged(f, &d.name, &row, f.settings.steps);
            let _ = writeln!(
                md,
                "| {row} | {} | {} of {windows} |",
                cells.join(" | "),
                div.join(" / ")
            );
        }
        md.push('\n');
    }
    md
}

/// Per data set: the thesis' DeLaN (inverse fit) has a lower position error after `steps`
/// steps than the forward-trained FF-NN, FF-NN / DeLaN of the seeds' medians above
/// `ratio_min`; cannot be judged when the true model's own replay diverges (the windows,
/// not the models, would decide).
pub fn claims(f: &ForwardRollout) -> Vec<Claim> {
    let s = &f.settings;
    let k = s.steps;
    let delan = RolloutRow::Delan(Row::Delan);
    let mut out = Vec::new();
    for d in &f.data {
        let v = |row: &RolloutRow| per_seed(f, &d.name, row, k, false);
        let (x, y) = (v(&RolloutRow::FfnnForward), v(&delan));
        let ratio = paired_bootstrap(f.seeds, move |pick| {
            median_at(&x, pick) / median_at(&y, pick)
        });
        let truth = median(&v(&RolloutRow::AbaTrue));
        let (truth_div, _) = diverged(f, &d.name, &RolloutRow::AbaTrue, k);
        let gate = (!truth.is_finite() || truth_div > 0).then(|| {
            format!(
                "the true model's own replay of {} has e_q({k}) {} with {truth_div} windows \
                 diverged: the windows, not the models, would decide",
                d.name,
                sig(truth)
            )
        });
        let measured = format!(
            "{}, median over {} seeds of e_q({k}) (rad^2; diverged windows of all seeds): {}",
            d.name,
            f.seeds,
            rows_of(f)
                .iter()
                .map(|r| {
                    let (dv, w) = diverged(f, &d.name, r, k);
                    format!("{} {} ({dv} of {w})", r, sig(median(&v(r))))
                })
                .collect::<Vec<_>>()
                .join("; ")
        );
        out.extend(Claim::gated(
            vec![Claim::judged(
                "forward-rollout",
                &format!(
                    "{}: the forward model derived from an inverse-trained DeLaN (thesis prior) drifts less over {k} steps than an FF-NN trained on forward data (5.7)",
                    d.name
                ),
                measured,
                vec![Test::new(
                    format!("FF-NN forward / DeLaN e_q({k})"),
                    ratio,
                    Criterion::Above(s.ratio_min),
                )],
            )],
            gate,
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> Settings {
        super::super::Profile::named("test")
            .unwrap()
            .forward_rollout
    }

    /// Runs of every row on one data set, three seeds, e_q(k) = base(row) * k^2 (the
    /// growth of a constant acceleration error), `ffnn` diverging on `ffnn_diverges` seeds.
    fn result(ffnn: f64, delan: f64, ffnn_diverges: usize) -> ForwardRollout {
        let s = settings();
        let mut runs = Vec::new();
        let hs = delan_core::rollout::eval::horizons(s.steps);
        for row in RolloutRow::all(&s) {
            let base = match &row {
                RolloutRow::FfnnForward => ffnn,
                RolloutRow::Delan(Row::Delan) => delan,
                RolloutRow::AbaTrue => 1e-9,
                _ => 1.0,
            };
            for seed in 0..3u64 {
                let div = row == RolloutRow::FfnnForward && (seed as usize) < ffnn_diverges;
                runs.push(RolloutRun {
                    data: "characters".into(),
                    row: row.to_string(),
                    seed,
                    lr: Some(1e-3),
                    train_seconds: 0.0,
                    windows: 10,
                    horizons: hs
                        .iter()
                        .map(|&k| Horizon {
                            steps: k,
                            q_mse: Some(base * (1.0 + 0.01 * seed as f64) * (k * k) as f64),
                            qd_mse: Some(base),
                            diverged: if div && k == s.steps { 2 } else { 0 },
                        })
                        .collect(),
                });
            }
        }
        ForwardRollout {
            settings: s,
            mpc: super::super::Profile::named("test").unwrap().mpc,
            seeds: 3,
            data: vec![DataInfo {
                name: "characters".into(),
                train: vec![],
                validation: vec![],
                test: vec![],
                dt: 0.04,
            }],
            configs: vec![],
            tuning: vec![],
            runs,
        }
    }

    #[test]
    fn the_claim_follows_the_ratio_and_a_diverged_window_is_an_infinite_error() {
        let c = claims(&result(4.0, 1.0, 0));
        assert_eq!(c.len(), 1);
        super::super::report::assert_verdicts(&c, true);
        let c = claims(&result(0.5, 1.0, 0));
        super::super::report::assert_verdicts(&c, false);
        // The FF-NN better on the finite windows but diverging on every seed: its 100-step
        // error is infinite, so DeLaN wins, and the table and claim count the windows.
        let f = result(0.5, 1.0, 3);
        super::super::report::assert_verdicts(&claims(&f), true);
        let k = f.settings.steps;
        assert_eq!(
            per_seed(&f, "characters", &RolloutRow::FfnnForward, k, false),
            [f64::INFINITY; 3]
        );
        assert_eq!(
            diverged(&f, "characters", &RolloutRow::FfnnForward, k),
            (6, 30)
        );
        assert_eq!(
            diverged(&f, "characters", &RolloutRow::FfnnForward, 1),
            (0, 30)
        );
        super::super::report::assert_measured(&claims(&f)[0], "ffnn-forward inf (6 of 30)");
        assert!(table(&f).contains("| 0 / 0 / 6 of 30 |"), "{}", table(&f));
        // Diverging on two seeds of three: the resamples that draw the finite seed twice
        // read 0.5, so the seeds cannot tell.
        let c = claims(&result(0.5, 1.0, 2));
        assert_eq!(c[0].verdict(), super::super::report::Verdict::Inconclusive);
        // A truth that diverges gates the claim.
        let mut g = result(4.0, 1.0, 0);
        for r in g.runs.iter_mut().filter(|r| r.row == "aba-true") {
            r.horizons.last_mut().unwrap().diverged = 1;
        }
        assert!(claims(&g)[0].set_up_failed.is_some());
    }

    #[test]
    fn rows_and_fits() {
        let s = settings();
        let rows = RolloutRow::all(&s);
        let names: Vec<String> = rows.iter().map(|r| r.to_string()).collect();
        assert_eq!(
            names,
            [
                "delan",
                "delan-energy",
                "delan-friction",
                "delan-hamiltonian",
                "ffnn-forward",
                "aba-true"
            ]
        );
        let fits: Vec<Fit> = rows
            .iter()
            .filter(|r| r.learns())
            .map(|r| r.fit())
            .collect();
        assert_eq!(
            fits,
            [
                Fit::Inverse,
                Fit::Inverse,
                Fit::Inverse,
                Fit::Forward,
                Fit::Forward
            ]
        );
        assert!(!RolloutRow::AbaTrue.learns());
        let mut bad = settings();
        bad.validation = vec!["a".into()];
        assert!(bad.validate().is_err());
        let mut bad = settings();
        bad.priors.push("thesis".into());
        assert!(bad.validate().is_err());
    }
}
