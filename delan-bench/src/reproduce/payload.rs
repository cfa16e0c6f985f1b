//! `payload` (thesis 5.5): adaptation to changed dynamics. The robot learns online on its
//! cosines (cos_0, cos_1 at 1x); after `before` passes a mass is added to its end effector
//! (the 2-dof arm's `tip`, the WAM's `wam_toolplate`: a point-like mass, a solid sphere of
//! 5 cm radius, set through the plant's link-inertia API before the pass) and learning goes
//! on for `after` passes. Measured per model: the tracking error of every pass, and the
//! passes until it is back within `recovery_factor` (the thesis' "a level similar to the
//! error before the weight was added"; 1.2x) of its last pre-payload pass, for each
//! training-buffer size (the learner keeps only the newest samples; the thesis: "a larger
//! size would require more time until all samples are replaced", "a smaller training set
//! may limit the overall power"). The RNE model keeps the nominal robot, without the
//! payload: the engineered model that cannot adapt. Beside it, `rne-payload` is the oracle:
//! RNE of the plant's own model, the payload included from the pass it is added, the best
//! feed-forward there is. On the WAM the learners model all seven joints here (elsewhere
//! the first four, which the cosines move): a wrist payload loads the wrist joints, which a
//! four-joint learner leaves to PD alone.
//!
//! The buffered learner trains the same gradient steps per executed trajectory whatever its
//! buffer size (an epoch over a buffer smaller than everything collected draws as many
//! batches as an epoch over everything would), so the sizes differ in what is remembered,
//! not in compute.
use super::common::learner;
use super::plot::{self, colors, Panel, Series};
use super::report::{Claim, Test};
use super::row::Row;
use super::stats::{by_seed, median, median_at as stat, paired_bootstrap, sig, Criterion};
use super::Ctx;
use anyhow::{bail, Context, Result};
use candle_core::DType;
use delan_control::online::{EpochOutput, Learner, NetworkLearner};
use delan_control::plant::Plant;
use delan_control::{Clock, Hooks, LearnerConfig, ModelKind, OnlineConfig, TrajectoryKind};
use delan_core::nn::params::Initializer;
use delan_core::predictor::Predictor;
use delan_core::train::{Objective, Trainer};
use delan_core::{InverseDynamics as _, Model, Registry, Samples};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::{Arc, Mutex};

/// The profile's `[payload]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// Robots (`two-link`, `wam7`) and the payload added to each, kg.
    pub robots: Vec<String>,
    pub masses: Vec<f64>,
    /// Passes before the payload is added, and with it.
    pub before: usize,
    pub after: usize,
    /// Training-buffer sizes, samples (at least 2).
    pub buffers: Vec<usize>,
    /// "Back to its pre-payload level": a pass's error at most this factor times the last
    /// pass before the payload.
    pub recovery_factor: f64,
}

/// The massless end-effector link of each robot that takes the payload.
fn payload_link(robot: &str) -> Result<&'static str> {
    Ok(match robot {
        "two-link" => "tip",
        "wam7" => "wam_toolplate",
        other => bail!("payload: no end-effector link known for robot '{other}' (two-link, wam7)"),
    })
}

/// RNE of the plant's current model: the before-pass hook hands it the plant's model after
/// each change, so from the payload pass on it knows the payload exactly.
struct Oracle {
    rne: delan_control::feedforward::Rne,
    next: Arc<Mutex<Option<delan_sim::Model>>>,
}

impl delan_control::feedforward::FeedForward for Oracle {
    fn inverse(
        &mut self,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        tau: &mut [f64],
    ) -> delan_control::Result<()> {
        // try_lock: the hook writes between passes, never while the loop runs.
        if let Some(m) = self.next.try_lock().ok().and_then(|mut g| g.take()) {
            self.rne = delan_control::feedforward::Rne::new(m);
        }
        self.rne.inverse(q, qd, qdd, tau)
    }
}

/// The payload's radius, m (a solid sphere: I = 2/5 m r^2 about each axis).
const RADIUS: f64 = 0.05;

impl Settings {
    /// Rejects settings the experiment cannot run or judge with, naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.robots.is_empty() || self.robots.len() != self.masses.len() {
            bail!(
                "payload.robots and payload.masses must be non-empty and of one length, got {} and {}",
                self.robots.len(),
                self.masses.len()
            );
        }
        for r in &self.robots {
            payload_link(r)?;
        }
        if let Some(m) = self.masses.iter().find(|m| !(m.is_finite() && **m > 0.0)) {
            bail!("payload.masses must be positive and finite, got {m}");
        }
        if self.before == 0 || self.after == 0 {
            bail!("payload.before and payload.after must be at least 1");
        }
        if self.buffers.len() < 2 || self.buffers.iter().any(|b| *b < 2) {
            bail!("payload.buffers must list at least two sizes of at least 2 samples");
        }
        if self.buffers.windows(2).any(|w| w[0] >= w[1]) {
            bail!("payload.buffers must increase, got {:?}", self.buffers);
        }
        if !(self.recovery_factor.is_finite() && self.recovery_factor >= 1.0) {
            bail!(
                "payload.recovery_factor must be >= 1, got {}",
                self.recovery_factor
            );
        }
        Ok(())
    }
}

/// DeLaN or the FF-NN keeping only the newest `window` samples.
pub(crate) struct Buffered {
    model: Model,
    trainer: Trainer,
    window: usize,
    collected: usize,
    samples: Option<Samples>,
    /// The buffer repeated to `collected` rows (what one epoch trains on).
    epoch_set: Option<(Samples, Objective)>,
}

/// The last `k` rows of `s`.
fn tail(s: &Samples, k: usize) -> Samples {
    let n = s.n_dof;
    let from = s.len().saturating_sub(k) * n;
    Samples {
        n_dof: n,
        q: s.q[from..].to_vec(),
        qd: s.qd[from..].to_vec(),
        qdd: s.qdd[from..].to_vec(),
        tau: s.tau[from..].to_vec(),
        truth: None,
    }
}

/// `s` repeated to `rows` rows (whole copies, then the first rows of one more).
fn repeated(s: &Samples, rows: usize) -> Result<Samples> {
    let mut out = tail(s, s.len());
    while out.len() < rows {
        let missing = rows - out.len();
        let next = if missing >= s.len() {
            tail(s, s.len())
        } else {
            let n = s.n_dof;
            let r = 0..missing * n;
            Samples {
                n_dof: n,
                q: s.q[r.clone()].to_vec(),
                qd: s.qd[r.clone()].to_vec(),
                qdd: s.qdd[r.clone()].to_vec(),
                tau: s.tau[r].to_vec(),
                truth: None,
            }
        };
        out.append(&next)?;
    }
    Ok(out)
}

impl Buffered {
    /// A freshly initialised learner of `kind` for `n_dof` joints (the online learner's
    /// network and optimiser, [`NetworkLearner::model_config`]).
    pub fn new(
        kind: ModelKind,
        n_dof: usize,
        cfg: &LearnerConfig,
        seed: u64,
        window: usize,
        registry: &Registry,
    ) -> delan_control::Result<Self> {
        let mc = NetworkLearner::model_config(kind, n_dof, cfg)?;
        let dtype = if cfg.f64 { DType::F64 } else { DType::F32 };
        let model = Model::build(&mc, registry, dtype, Initializer::new(seed))?;
        let trainer = Trainer::new(&model, &cfg.train_config(seed))?;
        Ok(Self {
            model,
            trainer,
            window,
            collected: 0,
            samples: None,
            epoch_set: None,
        })
    }
}

impl Learner for Buffered {
    fn add_samples(&mut self, samples: &Samples) -> delan_control::Result<()> {
        let bad = |e: delan_core::Error| delan_control::Error::Trainer(e.to_string());
        self.collected += samples.len();
        let mut all = match self.samples.take() {
            None => tail(samples, samples.len()),
            Some(mut s) => {
                s.append(samples).map_err(bad)?;
                s
            }
        };
        if all.len() > self.window {
            all = tail(&all, self.window);
        }
        self.samples = Some(all);
        self.epoch_set = None;
        Ok(())
    }

    fn epoch(&mut self) -> delan_control::Result<EpochOutput> {
        let samples = self
            .samples
            .as_ref()
            .ok_or_else(|| delan_control::Error::Trainer("no samples yet".into()))?;
        if self.epoch_set.is_none() {
            let set = repeated(samples, self.collected)
                .map_err(|e| delan_control::Error::Trainer(e.to_string()))?;
            let objective = self.trainer.objective(&self.model, &set)?;
            self.epoch_set = Some((set, objective));
        }
        let (set, objective) = self.epoch_set.as_ref().expect("set above");
        let loss = self.trainer.epoch(&self.model, set, objective)?;
        if !self.model.params().all_finite()? {
            return Err(delan_control::Error::Trainer("non-finite weights".into()));
        }
        Ok(EpochOutput {
            loss,
            predictor: Predictor::new(&self.model)?,
        })
    }
}

/// One run: the tracking error of every pass.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PayloadRun {
    pub robot: String,
    pub model: String,
    /// Training-buffer size (0 for PD and RNE, which learn nothing).
    pub buffer: usize,
    pub seed: u64,
    /// Mean tracking error over cos_0 and cos_1 of each pass; the payload is on from pass
    /// `before` (0-based).
    pub passes: Vec<f64>,
    pub wall_seconds: f64,
}

/// The `payload` experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Payload {
    pub settings: Settings,
    pub seeds: usize,
    pub steps_per_trajectory: usize,
    pub runs: Vec<PayloadRun>,
}

/// The payload of `mass` kg as link `link`'s inertial parameters.
fn payload_inertial(link: &str, mass: f64) -> delan_sim::LinkInertial {
    let i = 0.4 * mass * RADIUS * RADIUS;
    delan_sim::LinkInertial {
        link: link.into(),
        declared: true,
        mass,
        inertia: [i, 0.0, 0.0, i, 0.0, i],
        origin_xyz: [0.0; 3],
        origin_rpy: [0.0; 3],
    }
}

/// How many passes a run makes, and before which one the payload is added (None: never).
#[derive(Clone, Copy)]
struct Schedule {
    iterations: usize,
    at: Option<usize>,
}

/// The training-phase tracking error of each pass of `model` on `robot`, the payload added
/// as `schedule` says.
#[allow(clippy::too_many_arguments)]
fn passes(
    ctx: &Ctx,
    robot: &str,
    mass: f64,
    kind: &ModelKind,
    oracle: bool,
    buffer: usize,
    seed: u64,
    schedule: Schedule,
) -> Result<(Vec<f64>, f64)> {
    let Schedule { iterations, at } = schedule;
    // The row's own learner and rate (PD and RNE learn nothing; theirs is unused), on every
    // joint: the payload loads the wrist too.
    let lc = LearnerConfig {
        joints: None,
        ..learner(&ctx.catalog, &ctx.profile, robot, &Row::named(kind.name()))?
    };
    let n = ctx.catalog.robot(robot)?.model()?.nv();
    let m = lc.learned_joints(n).len();
    let mut hooks = Hooks::default();
    if kind.is_learned() {
        let (k, lc2) = (kind.clone(), lc.clone());
        // The trainer thread owns its copy of the priors and kinds.
        let registry = ctx.catalog.registry.clone();
        hooks.learner = Some(Box::new(move || {
            let b = Buffered::new(k, m, &lc2, seed, buffer, &registry)?;
            Ok(Box::new(b) as Box<dyn Learner>)
        }));
    }
    let next = Arc::new(Mutex::new(None));
    if oracle {
        hooks.feedforward = Some(Box::new(Oracle {
            rne: delan_control::feedforward::Rne::new(ctx.catalog.robot(robot)?.model()?),
            next: next.clone(),
        }));
    }
    let link = payload_link(robot)?;
    hooks.before_pass = Some(Box::new(move |pass: usize, plant: &mut dyn Plant| {
        if Some(pass) == at {
            plant.set_link_inertial(payload_inertial(link, mass))?;
        }
        if oracle {
            *next.lock().expect("not poisoned") = plant.model().cloned();
        }
        Ok(())
    }));
    let cfg = OnlineConfig {
        robot: robot.into(),
        trajectories: TrajectoryKind::Cosine,
        train: ["cos_0", "cos_1"].map(String::from).to_vec(),
        test: Vec::new(),
        model: kind.clone(),
        iterations,
        seed,
        clock: Clock::Lockstep,
        data: ctx.data_path.clone(),
        learner: lc,
        ..OnlineConfig::default()
    };
    let report = delan_control::run_online_with(&cfg, &ctx.catalog, hooks)
        .with_context(|| format!("{kind} on {robot} with a payload"))?;
    Ok((report.train_history.clone(), report.wall_seconds))
}

fn one(
    ctx: &Ctx,
    robot: &str,
    mass: f64,
    row: &Row,
    buffer: usize,
    seed: u64,
) -> Result<PayloadRun> {
    let model = row.to_string();
    let s = &ctx.profile.payload;
    let oracle = *row == Row::RnePayload;
    let kind: ModelKind = row.kind()?;
    let total = s.before + s.after;
    let (history, wall_seconds) = if kind.is_learned() {
        passes(
            ctx,
            robot,
            mass,
            &kind,
            oracle,
            buffer,
            seed,
            Schedule {
                iterations: total,
                at: Some(s.before),
            },
        )?
    } else {
        // A fixed model runs one pass (it learns nothing, and every pass would repeat it):
        // once without the payload, once with it.
        let (a, wa) = passes(
            ctx,
            robot,
            mass,
            &kind,
            oracle,
            0,
            seed,
            Schedule {
                iterations: 1,
                at: None,
            },
        )?;
        let (b, wb) = passes(
            ctx,
            robot,
            mass,
            &kind,
            oracle,
            0,
            seed,
            Schedule {
                iterations: 1,
                at: Some(0),
            },
        )?;
        let mut h = vec![a[0]; s.before];
        h.extend(vec![b[0]; s.after]);
        (h, wa + wb)
    };
    if history.len() != total {
        bail!(
            "{model} on {robot}: {} passes ran, {total} were asked for",
            history.len()
        );
    }
    Ok(PayloadRun {
        robot: robot.into(),
        model,
        buffer: if kind.is_learned() { buffer } else { 0 },
        seed,
        passes: history,
        wall_seconds,
    })
}

/// PD and RNE once per robot; DeLaN and the FF-NN per buffer size and seed.
pub fn run(ctx: &Ctx) -> Result<Payload> {
    let s = ctx.profile.payload.clone();
    s.validate()?;
    let mut jobs: Vec<(String, f64, Row, usize, u64)> = Vec::new();
    for (robot, &mass) in s.robots.iter().zip(&s.masses) {
        jobs.push((robot.clone(), mass, Row::Pd, 0, 0));
        jobs.push((robot.clone(), mass, Row::Rne, 0, 0));
        jobs.push((robot.clone(), mass, Row::RnePayload, 0, 0));
        for &b in &s.buffers {
            for seed in 0..ctx.profile.seeds as u64 {
                jobs.push((robot.clone(), mass, Row::Ffnn, b, seed));
                jobs.push((robot.clone(), mass, Row::Delan, b, seed));
            }
        }
    }
    let runs = ctx.par_map(
        "online runs with a payload",
        &jobs,
        |(robot, mass, model, b, seed)| one(ctx, robot, *mass, model, *b, *seed),
    )?;
    Ok(Payload {
        seeds: ctx.profile.seeds,
        steps_per_trajectory: ctx.profile.online_steps,
        settings: s,
        runs,
    })
}

/// The passes until a run's error is back within `factor` of its last pre-payload pass
/// (1: already the first pass with the payload); None if it never is.
pub fn recovery(passes: &[f64], before: usize, factor: f64) -> Option<usize> {
    let pre = *passes.get(before.checked_sub(1)?)?;
    passes[before..]
        .iter()
        .position(|e| *e <= factor * pre)
        .map(|i| i + 1)
}

fn runs_of<'a>(
    p: &'a Payload,
    robot: &'a str,
    model: &'a Row,
    buffer: usize,
) -> impl Iterator<Item = &'a PayloadRun> {
    p.runs.iter().filter(move |r| {
        r.robot == robot && r.model == *model && (r.buffer == buffer || r.buffer == 0)
    })
}

/// Median over runs of the passes to recover, a run that never recovers counting as
/// `after + 1` (later than any pass); a median above `after` is infinite ("never").
fn median_recovery(p: &Payload, robot: &str, model: &Row, buffer: usize) -> f64 {
    let s = &p.settings;
    let never = (s.after + 1) as f64;
    let m = median(
        &runs_of(p, robot, model, buffer)
            .map(|r| recovery(&r.passes, s.before, s.recovery_factor).map_or(never, |k| k as f64))
            .collect::<Vec<_>>(),
    );
    if m > s.after as f64 {
        f64::INFINITY
    } else {
        m
    }
}

/// Median over runs of pass `i`'s error.
fn median_pass(p: &Payload, robot: &str, model: &Row, buffer: usize, i: usize) -> f64 {
    median(
        &runs_of(p, robot, model, buffer)
            .filter_map(|r| r.passes.get(i).copied())
            .collect::<Vec<_>>(),
    )
}

fn passes_label(k: f64) -> String {
    if k.is_finite() {
        format!("{k}")
    } else {
        "never".into()
    }
}

/// Per robot, the tracking error over the passes of every model and buffer size.
pub fn plot(p: &Payload, path: &Path) -> Result<()> {
    let s = &p.settings;
    let total = s.before + s.after;
    let panels: Vec<Panel> = s
        .robots
        .iter()
        .zip(&s.masses)
        .map(|(robot, mass)| {
            let mut series = Vec::new();
            for (m, name, color) in [
                (Row::Pd, "PD only", colors::PD),
                (Row::Rne, "RNE (without the payload)", colors::RNE),
                (
                    Row::RnePayload,
                    "RNE with the payload (oracle)",
                    colors::TRUTH,
                ),
            ] {
                if !p.runs.iter().any(|r| r.model == m) {
                    continue;
                }
                series.push(
                    Series::line(
                        name,
                        color,
                        (0..total)
                            .map(|i| ((i + 1) as f64, median_pass(p, robot, &m, 0, i)))
                            .collect(),
                    )
                    .dashed(),
                );
            }
            for (bi, &b) in s.buffers.iter().enumerate() {
                for m in [Row::Ffnn, Row::Delan] {
                    let mut line = Series::line(
                        format!("{}, buffer {b}", plot::row_label(&m)),
                        colors::row(&m),
                        (0..total)
                            .map(|i| ((i + 1) as f64, median_pass(p, robot, &m, b, i)))
                            .collect(),
                    )
                    .with_markers();
                    line.width = 1 + 2 * (s.buffers.len() - bi) as u32;
                    series.push(line);
                }
            }
            Panel {
                title: format!("{robot}: {mass} kg added before pass {}", s.before + 1),
                x_label: "pass".into(),
                y_label: "tracking error, rad^2 (mean of cos_0, cos_1)".into(),
                log_y: true,
                shade: vec![(s.before as f64 + 0.5, total as f64 + 0.5)],
                series,
                ..Panel::default()
            }
        })
        .collect();
    plot::line_figure(
        path,
        &format!(
            "Payload picked up (grey): median of {} runs per model and training-buffer size (samples; thicker: smaller)",
            p.seeds
        ),
        &panels,
        2,
        (820, 560),
    )
}

/// Per robot: DeLaN recovers within the passes at every buffer size; the largest buffer
/// recovers later than the smallest; DeLaN ends below the RNE model without the payload.
/// Gated on every learner's last pre-payload pass beating PD-only's.
pub fn claims(p: &Payload) -> Vec<Claim> {
    let s = &p.settings;
    let (pre, last) = (s.before - 1, s.before + s.after - 1);
    let f = s.recovery_factor;
    let mut out = Vec::new();
    for robot in &s.robots {
        let r = robot.as_str();
        let learned: Vec<(String, f64)> = s
            .buffers
            .iter()
            .flat_map(|&b| {
                [("DeLaN", Row::Delan), ("FF-NN", Row::Ffnn)]
                    .map(|(n, m)| (format!("{n} (buffer {b})"), median_pass(p, r, &m, b, pre)))
            })
            .collect();
        let gate = super::online::learners_learned(
            median_pass(p, r, &Row::Pd, 0, pre),
            &learned,
            "before the payload",
        );
        let rec: Vec<(usize, f64, f64)> = s
            .buffers
            .iter()
            .map(|&b| {
                (
                    b,
                    median_recovery(p, r, &Row::Delan, b),
                    median_recovery(p, r, &Row::Ffnn, b),
                )
            })
            .collect();
        let rec_text = rec
            .iter()
            .map(|(b, d, ff)| {
                format!(
                    "buffer {b}: DeLaN {}, FF-NN {}",
                    passes_label(*d),
                    passes_label(*ff)
                )
            })
            .collect::<Vec<_>>()
            .join("; ");
        let (small, large) = (rec[0], rec[rec.len() - 1]);
        let rne_last = median_pass(p, r, &Row::Rne, 0, last);
        let ends: Vec<(usize, f64)> = s
            .buffers
            .iter()
            .map(|&b| (b, median_pass(p, r, &Row::Delan, b, last)))
            .collect();
        // Per-seed values for the intervals, the rows paired by seed; PD and RNE, run
        // once, repeat their one run.
        let per_seed = |m: &Row, b: usize, f: &dyn Fn(&PayloadRun) -> f64| -> Vec<f64> {
            by_seed(p.seeds, |seed| {
                runs_of(p, r, m, b)
                    .find(|run| run.seed == seed || run.buffer == 0)
                    .map(f)
            })
        };
        // Passes to recover, never as after + 1 (later than any pass).
        let never = (s.after + 1) as f64;
        let passes_to =
            |run: &PayloadRun| recovery(&run.passes, s.before, f).map_or(never, |k| k as f64);
        let recs: Vec<Vec<f64>> = s
            .buffers
            .iter()
            .map(|&b| per_seed(&Row::Delan, b, &passes_to))
            .collect();
        let rne_runs = per_seed(&Row::Rne, 0, &|run| {
            run.passes.get(last).copied().unwrap_or(f64::NAN)
        });
        let recovers = Claim::judged(
            "payload",
            &format!("{r}: DeLaN adapts to a payload through continuous online learning: its tracking error returns to the pre-payload level (5.5)"),
            format!(
                "median over {} runs of the payload passes until a pass is within {f}x of the last pass before it ({} payload passes): {rec_text} (held if DeLaN recovers at every buffer size)",
                p.seeds, s.after
            ),
            s.buffers
                .iter()
                .zip(&recs)
                .map(|(b, v)| {
                    Test::new(
                        format!("DeLaN's median passes to recover, buffer {b} ({} is never)", s.after + 1),
                        paired_bootstrap(p.seeds, |pick| stat(v, pick)),
                        Criterion::AtMost(s.after as f64),
                    )
                })
                .collect(),
        );
        let (first, end) = (&recs[0], &recs[recs.len() - 1]);
        let mut later = Claim::judged(
            "payload",
            &format!("{r}: a larger training buffer needs more time to adapt (5.5: more samples to replace)"),
            format!(
                "DeLaN's median passes to recover: buffer {} {}, buffer {} {} (held if the larger buffer recovers later; never counts as later than any pass)",
                small.0,
                passes_label(small.1),
                large.0,
                passes_label(large.1)
            ),
            vec![Test::new(
                format!("passes to recover, buffer {} minus buffer {}", large.0, small.0),
                paired_bootstrap(p.seeds, |pick| stat(end, pick) - stat(first, pick)),
                Criterion::Above(0.0),
            )],
        );
        if !small.1.is_finite() && !large.1.is_finite() {
            // Which buffer adapts later is undefined when neither adapts.
            later.held = false;
            later.set_up_failed = Some(format!(
                "no buffer recovered within the {} payload passes, so neither adapts later",
                s.after
            ));
        }
        let ends_claim = Claim::judged(
            "payload",
            &format!("{r}: the analytical model cannot compensate the changed dynamics, DeLaN can: after the last pass DeLaN is below the RNE model without the payload (5.5)"),
            format!(
                "median error of the last pass: RNE {}, DeLaN {}; the oracle, RNE with the payload, {} (held if DeLaN is lower than RNE at every buffer size)",
                sig(rne_last),
                ends.iter()
                    .map(|(b, e)| format!("buffer {b} {}", sig(*e)))
                    .collect::<Vec<_>>()
                    .join(", "),
                sig(median_pass(p, r, &Row::RnePayload, 0, last))
            ),
            s.buffers
                .iter()
                .map(|&b| {
                    let d = per_seed(&Row::Delan, b, &|run| run.passes.get(last).copied().unwrap_or(f64::NAN));
                    Test::new(
                        format!("RNE / DeLaN median last-pass error, buffer {b}"),
                        paired_bootstrap(p.seeds, |pick| stat(&rne_runs, pick) / stat(&d, pick)),
                        Criterion::Above(1.0),
                    )
                })
                .collect(),
        );
        let claims = vec![recovers, later, ends_claim];
        out.extend(Claim::gated(claims, gate));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reproduce::report::{assert_measured, assert_verdicts, Verdict};

    #[test]
    fn recovery_counts_payload_passes() {
        // Pre-payload level 1.0 (pass index 1); within 1.2x at the third payload pass.
        let passes = [5.0, 1.0, 4.0, 2.0, 1.1, 0.9];
        assert_eq!(recovery(&passes, 2, 1.2), Some(3));
        assert_eq!(recovery(&[5.0, 1.0, 1.2], 2, 1.2), Some(1));
        assert_eq!(recovery(&[5.0, 1.0, 4.0, 2.0], 2, 1.2), None);
        assert_eq!(recovery(&[5.0], 0, 1.2), None);
    }

    fn settings() -> Settings {
        Settings {
            robots: vec!["two-link".into()],
            masses: vec![0.05],
            before: 2,
            after: 3,
            buffers: vec![10, 100],
            recovery_factor: 1.2,
        }
    }

    fn result(runs: &[(Row, usize, [f64; 5])]) -> Payload {
        Payload {
            settings: settings(),
            seeds: 3,
            steps_per_trajectory: 1,
            runs: runs
                .iter()
                .flat_map(|&(ref m, b, passes)| {
                    (0..3).map(move |seed| PayloadRun {
                        robot: "two-link".into(),
                        model: m.to_string(),
                        buffer: b,
                        seed,
                        passes: passes.to_vec(),
                        wall_seconds: 0.0,
                    })
                })
                .collect(),
        }
    }

    const PD: [f64; 5] = [100.0, 100.0, 150.0, 150.0, 150.0];
    const RNE: [f64; 5] = [1.0, 1.0, 5.0, 5.0, 5.0];

    #[test]
    fn delan_adapting_slower_with_more_samples_and_beating_rne_holds() {
        let p = result(&[
            (Row::Pd, 0, PD),
            (Row::Rne, 0, RNE),
            (Row::Delan, 10, [9.0, 2.0, 6.0, 2.2, 2.0]),
            (Row::Delan, 100, [9.0, 2.0, 8.0, 4.0, 2.3]),
            (Row::Ffnn, 10, [9.0, 2.0, 6.0, 3.0, 2.0]),
            (Row::Ffnn, 100, [9.0, 2.0, 6.0, 3.0, 2.0]),
        ]);
        let c = claims(&p);
        assert_eq!(c.len(), 3);
        assert_verdicts(&c, true);
        assert_measured(&c[0], "buffer 10: DeLaN 2, FF-NN 3");
    }

    #[test]
    fn delan_not_recovering_or_not_beating_rne_is_not_held() {
        let p = result(&[
            (Row::Pd, 0, PD),
            (Row::Rne, 0, RNE),
            (Row::Delan, 10, [9.0, 2.0, 6.0, 2.2, 2.0]),
            (Row::Delan, 100, [9.0, 2.0, 8.0, 7.0, 6.0]),
            (Row::Ffnn, 10, [9.0, 2.0, 6.0, 3.0, 2.0]),
            (Row::Ffnn, 100, [9.0, 2.0, 6.0, 3.0, 2.0]),
        ]);
        let c = claims(&p);
        // Buffer 100 never recovers (so it is "later"), and ends at 6 > RNE's 5.
        assert!(!c[0].held && c[1].held && !c[2].held, "{c:?}");
        // The same recovery at both sizes: the larger is not later.
        let p = result(&[
            (Row::Pd, 0, PD),
            (Row::Rne, 0, RNE),
            (Row::Delan, 10, [9.0, 2.0, 6.0, 2.2, 2.0]),
            (Row::Delan, 100, [9.0, 2.0, 6.0, 2.2, 2.0]),
            (Row::Ffnn, 10, [9.0, 2.0, 6.0, 3.0, 2.0]),
            (Row::Ffnn, 100, [9.0, 2.0, 6.0, 3.0, 2.0]),
        ]);
        assert!(!claims(&p)[1].held);
        // No buffer recovers: which adapts later cannot be judged (the audit found
        // it read "not held"), while "DeLaN adapts" is plainly not held.
        let p = result(&[
            (Row::Pd, 0, PD),
            (Row::Rne, 0, RNE),
            (Row::Delan, 10, [9.0, 2.0, 8.0, 7.0, 6.0]),
            (Row::Delan, 100, [9.0, 2.0, 8.0, 7.0, 6.0]),
            (Row::Ffnn, 10, [9.0, 2.0, 6.0, 3.0, 2.0]),
            (Row::Ffnn, 100, [9.0, 2.0, 6.0, 3.0, 2.0]),
        ]);
        let c = claims(&p);
        assert_eq!(c[0].verdict(), Verdict::NotHeld);
        assert_eq!(c[1].verdict(), Verdict::CannotBeJudged, "{:?}", c[1]);
        assert!(c[1]
            .set_up_failed
            .as_ref()
            .unwrap()
            .contains("no buffer recovered"));
    }

    #[test]
    fn a_learner_worse_than_pd_before_the_payload_fails_the_set_up() {
        let p = result(&[
            (Row::Pd, 0, PD),
            (Row::Rne, 0, RNE),
            (Row::Delan, 10, [9.0, 2.0, 6.0, 2.2, 2.0]),
            (Row::Delan, 100, [9.0, 2.0, 8.0, 4.0, 2.3]),
            (Row::Ffnn, 10, [9.0, 2.0, 6.0, 3.0, 2.0]),
            (Row::Ffnn, 100, [900.0, 200.0, 6.0, 3.0, 2.0]),
        ]);
        for c in claims(&p) {
            assert!(!c.held);
            let why = c.set_up_failed.expect("set-up failed");
            assert!(
                why.contains("FF-NN (buffer 100) 200 >= PD-only 100"),
                "{why}"
            );
        }
    }

    #[test]
    fn a_buffer_keeps_the_newest_samples_and_an_epoch_sees_as_many_rows_as_were_collected() {
        let s = |rows: &[f64]| Samples {
            n_dof: 1,
            q: rows.to_vec(),
            qd: rows.to_vec(),
            qdd: rows.to_vec(),
            tau: rows.to_vec(),
            truth: None,
        };
        let t = tail(&s(&[1.0, 2.0, 3.0, 4.0]), 2);
        assert_eq!(t.q, [3.0, 4.0]);
        let r = repeated(&s(&[3.0, 4.0]), 5).unwrap();
        assert_eq!(r.tau, [3.0, 4.0, 3.0, 4.0, 3.0]);
        // Two joints (DeLaN needs at least two), each row (v, v).
        let s2 = |rows: &[f64]| {
            let v: Vec<f64> = rows.iter().flat_map(|&x| [x, x]).collect();
            Samples {
                n_dof: 2,
                q: v.clone(),
                qd: v.clone(),
                qdd: v.clone(),
                tau: v,
                truth: None,
            }
        };
        let cfg = LearnerConfig::default();
        let mut l = Buffered::new(ModelKind::Delan, 2, &cfg, 0, 3, &Registry::core()).unwrap();
        l.add_samples(&s2(&[0.1, 0.2])).unwrap();
        l.add_samples(&s2(&[0.3, 0.4])).unwrap();
        assert_eq!(l.samples.as_ref().unwrap().q, s2(&[0.2, 0.3, 0.4]).q);
        l.epoch().unwrap();
        assert_eq!(
            l.epoch_set.as_ref().unwrap().0.q,
            s2(&[0.2, 0.3, 0.4, 0.2]).q
        );
    }
}
