//! The online experiment (thesis 4.1): a training phase that executes the training
//! trajectories `iterations` times while the trainer learns from what the robot measured,
//! then a test phase (training stopped) over the training and the test trajectories.
use crate::config::{
    Clock, ModelKind, OnlineConfig, TrajectoryKind, PLANT_INERTIA_STREAM, PLANT_NOISE_STREAM,
};
use crate::controller::{Active, Controller, Execution, Phase, Timing};
use crate::error::{Error, Result};
use crate::feedforward::{perturbed_model, FeedForward, JointSelect, Learned, Rne, Zero};
use crate::mcap_log::Recorder;
use crate::metrics::{LatencyStats, PhaseReport};
use crate::online::{BaselineLearner, Learner, NetworkLearner, TrainerHandle};
use crate::rt::ThreadUsage;
use crate::trajectory::{character, Reference};
use delan_core::TrajectoryDataset;
use delan_sim::{Friction, SensorNoise, Simulator, SimulatorConfig};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// One executed trajectory in the report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExecutionSummary {
    pub index: usize,
    pub label: String,
    pub phase: Phase,
    pub iteration: usize,
    pub samples: usize,
    pub tracking_error: f64,
    pub per_joint: Vec<f64>,
    pub deadline_misses: usize,
    pub control_overruns: usize,
    /// Model versions at the first and the last step.
    pub first_version: u64,
    pub last_version: u64,
    pub swaps: usize,
    /// Realtime: page faults and context switches of the loop thread during the trajectory.
    #[serde(default)]
    pub usage: ThreadUsage,
    /// CPU time the hypervisor stole during the trajectory (/proc/stat, 10 ms resolution),
    /// ms: from the loop's CPU when it was pinned, else from all CPUs.
    #[serde(default)]
    pub steal_ms: f64,
}

/// One control step that overran its period (realtime): where, and why (late wake or long
/// compute).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Overrun {
    /// Execution index and label, control step.
    pub execution: usize,
    pub label: String,
    pub step: usize,
    /// Lateness of the step's start after its tick, us.
    pub wake_us: f64,
    /// Compute time of the step, us.
    pub step_us: f64,
    /// CLOCK_MONOTONIC of the step's tick, s (to line it up with a
    /// [`crate::rt::WakeProbe`] or other measurements; accurate to tens of microseconds).
    #[serde(default)]
    pub tick_s: f64,
}

/// At most this many overruns are listed in the report (all are counted).
pub const MAX_LISTED_OVERRUNS: usize = 100;

/// Latency distributions (realtime clock only for the control step).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Latency {
    /// Compute time of a control step (feed-forward tick included), excluding the wait.
    pub control_step: LatencyStats,
    /// Duration of one feed-forward call.
    pub feedforward: LatencyStats,
    /// Lateness of the control step's start after its tick (realtime).
    pub wake: LatencyStats,
}

/// What an online run measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OnlineReport {
    pub config: OnlineConfig,
    /// Test phase, training trajectories (frozen model).
    pub train: PhaseReport,
    /// Test phase, test trajectories.
    pub test: PhaseReport,
    /// Tracking error of each training-phase pass (mean over the training trajectories).
    pub train_history: Vec<f64>,
    pub executions: Vec<ExecutionSummary>,
    /// Feed-forward refreshes whose answer was discarded and the last tau_ff reused.
    pub deadline_misses: usize,
    /// Control steps that overran their period (realtime).
    pub control_overruns: usize,
    /// Models swapped into the loop.
    pub model_swaps: usize,
    /// Snapshots the trainer published.
    pub snapshots_published: u64,
    /// Failed trainer epochs (nothing published for them).
    pub trainer_failures: Vec<String>,
    /// Model version used in the test phase.
    pub test_model_version: u64,
    pub samples_collected: usize,
    pub sim_seconds: f64,
    pub wall_seconds: f64,
    /// Whether the realtime loop ran under SCHED_FIFO.
    pub realtime_priority: bool,
    /// Whether the process's memory was locked (mlockall) during the realtime run.
    #[serde(default)]
    pub memory_locked: bool,
    /// The CPU the realtime loop was pinned to (the trainer got the others).
    #[serde(default)]
    pub loop_cpu: Option<usize>,
    /// Realtime: page faults and context switches of the loop thread inside the loops.
    #[serde(default)]
    pub loop_usage: ThreadUsage,
    /// CPU time the hypervisor stole from the VM over the run (/proc/stat, all CPUs), s.
    #[serde(default)]
    pub steal_seconds: f64,
    /// The same from the loop's CPU alone (when pinned), s.
    #[serde(default)]
    pub loop_cpu_steal_seconds: Option<f64>,
    /// Realtime: the overrunning steps (the first [`MAX_LISTED_OVERRUNS`]).
    #[serde(default)]
    pub overruns: Vec<Overrun>,
    /// Simulated seconds per wall second over the whole run (lockstep: training included).
    pub sim_seconds_per_wall_second: f64,
    /// The same for the control loop alone (training excluded).
    pub loop_sim_seconds_per_wall_second: f64,
    pub latency: Latency,
}

/// Builds a learner inside the trainer thread.
pub type LearnerFactory = Box<dyn FnOnce() -> Result<Box<dyn Learner>> + Send>;
/// Sees each execution as it finishes.
pub type ExecutionObserver = Box<dyn FnMut(&Execution)>;

/// Ways to replace parts of a run (tests inject failing trainers and slow models).
#[derive(Default)]
pub struct Hooks {
    /// Builds the learner inside the trainer thread instead of the configured network.
    pub learner: Option<LearnerFactory>,
    /// The feed-forward model to use instead of the configured one (a learned run then still
    /// trains but never swaps).
    pub feedforward: Option<Box<dyn FeedForward>>,
    /// Called with every execution as it finishes.
    pub on_execution: Option<ExecutionObserver>,
    /// The priors the learner's prior is resolved through (default: the built-in ones).
    pub registry: Option<delan_core::Registry>,
}

/// Runs an online experiment as configured.
pub fn run_online(cfg: &OnlineConfig) -> Result<OnlineReport> {
    run_online_with(cfg, Hooks::default())
}

/// The desired trajectories of `labels` on the control grid.
pub fn references(cfg: &OnlineConfig, labels: &[String]) -> Result<Vec<Reference>> {
    let dt = 1.0 / cfg.control_hz;
    match cfg.trajectories {
        TrajectoryKind::Characters => {
            if labels.is_empty() {
                return Ok(Vec::new());
            }
            let data = TrajectoryDataset::load_npz(&cfg.data)?;
            labels
                .iter()
                .map(|l| {
                    let t = data.get(l).ok_or_else(|| {
                        Error::Config(format!(
                            "no character '{l}' in {} (has {})",
                            cfg.data.display(),
                            data.labels().join(",")
                        ))
                    })?;
                    character(t, &cfg.character, dt)
                })
                .collect()
        }
        TrajectoryKind::Cosine => {
            let robot = cfg.resolve_robot()?;
            let model = robot.model()?;
            labels
                .iter()
                .map(|l| {
                    let (name, scale) = crate::config::cosine_label(l)?;
                    let mut spec = robot.cosine(name, cfg.cosine_beta * scale, &model)?;
                    spec.label = l.clone();
                    spec.reference(cfg.cosine_duration, dt)
                })
                .collect()
        }
    }
}

/// The plant's rigid-body model: the robot with its inertias perturbed by
/// [`crate::config::PlantConfig::inertia_perturbation`] (ChaCha stream
/// [`PLANT_INERTIA_STREAM`] of the run seed).
pub fn plant_model(cfg: &OnlineConfig) -> Result<delan_sim::Model> {
    perturbed_model(
        &*cfg.resolve_robot()?,
        cfg.plant.inertia_perturbation,
        cfg.seed,
        PLANT_INERTIA_STREAM,
    )
}

/// The simulator settings of the plant: RK4 at the control period, with the configured
/// friction and sensor noise (seeded from ChaCha stream [`PLANT_NOISE_STREAM`] of the run
/// seed).
pub fn plant_config(cfg: &OnlineConfig, n: usize) -> SimulatorConfig {
    let mut sc = SimulatorConfig::new(1.0 / cfg.control_hz);
    if let Some(f) = &cfg.plant.friction {
        let mut fr = Friction::none(n);
        fr.viscous.clone_from(&f.viscous);
        fr.coulomb.clone_from(&f.coulomb);
        sc = sc.friction(fr);
    }
    if let Some(s) = &cfg.plant.noise {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        rng.set_stream(PLANT_NOISE_STREAM);
        sc = sc.noise(SensorNoise {
            q_std: s.q_std,
            qd_std: s.qd_std,
            qdd_std: s.qdd_std,
            seed: rng.next_u64(),
        });
    }
    sc
}

/// Refuses references that move a joint outside the learner's `joints`: its feed-forward
/// would be zero while it moves, which is not what the run asked for. "Moves": its desired
/// position spans more than 1e-9 rad.
fn check_still_joints<'a>(
    refs: impl Iterator<Item = &'a Reference>,
    joints: &[usize],
) -> Result<()> {
    for r in refs {
        for j in (0..r.n_dof).filter(|j| !joints.contains(j)) {
            let (lo, hi) = (0..r.len()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), i| {
                let q = r.state(i).0[j];
                (lo.min(q), hi.max(q))
            });
            if hi - lo > 1e-9 {
                return Err(Error::Config(format!(
                    "trajectory '{}' moves joint {j} ({:.3} rad), which the learner does not \
                     model (learner joints {joints:?}); add it or learn all joints \
                     (--learned-joints all)",
                    r.label,
                    hi - lo
                )));
            }
        }
    }
    Ok(())
}

/// Runs an online experiment with parts replaced by `hooks`.
pub fn run_online_with(cfg: &OnlineConfig, mut hooks: Hooks) -> Result<OnlineReport> {
    cfg.validate()?;
    let wall = Instant::now();
    let robot = cfg.resolve_robot()?;
    let n = robot.model()?.nv();
    let gains = match &cfg.gains {
        Some(g) => g.clone(),
        None => robot.gains()?,
    };
    let train_refs = references(cfg, &cfg.train)?;
    let test_refs = references(cfg, &cfg.test)?;
    if let Some(r) = train_refs.iter().chain(&test_refs).find(|r| r.n_dof != n) {
        return Err(Error::Config(format!(
            "trajectory '{}' has {} joints, robot '{}' has {n}",
            r.label, r.n_dof, cfg.robot
        )));
    }
    // The learner models `joints` (all by default); the others must stay still.
    let joints = cfg.learner.learned_joints(n);
    let partial = joints.len() < n;
    if partial && cfg.model.is_learned() {
        check_still_joints(train_refs.iter().chain(&test_refs), &joints)?;
    }
    let m = joints.len();
    let sim = Simulator::new(plant_model(cfg)?, plant_config(cfg, n))?;
    let mut ctl = Controller::new(sim, gains, cfg.feedforward_hz)?;

    let mut trainer = None;
    let mut active = match &cfg.model {
        ModelKind::Pd => Active::Fixed(hooks.feedforward.take().unwrap_or(Box::new(Zero))),
        ModelKind::Rne => Active::Fixed(match hooks.feedforward.take() {
            Some(f) => f,
            None => Box::new(Rne::new(perturbed_model(
                &robot,
                cfg.rne_perturbation,
                cfg.seed,
                0,
            )?)),
        }),
        kind @ (ModelKind::Delan | ModelKind::Ffnn | ModelKind::Baseline(_)) => {
            let kind = kind.clone();
            let lc = cfg.learner.clone();
            let seed = cfg.seed;
            let registry = hooks.registry.take().unwrap_or_else(crate::registry);
            // Fail early on a bad learner configuration (an unknown kind, a setting out of
            // range), not inside the thread; and refuse a prior whose predictor would
            // allocate inside a realtime loop.
            let probe_registry = registry.clone();
            let make_learner = move || -> Result<Box<dyn Learner>> {
                Ok(match &kind {
                    ModelKind::Baseline(name) => Box::new(BaselineLearner::new(
                        name,
                        &lc.baseline,
                        m,
                        seed,
                        &registry,
                    )?),
                    k => Box::new(NetworkLearner::new(k.clone(), m, &lc, seed, &registry)?),
                })
            };
            let registry = probe_registry;
            if let ModelKind::Baseline(name) = &cfg.model {
                drop(BaselineLearner::new(
                    name,
                    &cfg.learner.baseline,
                    m,
                    seed,
                    &registry,
                )?);
            } else {
                let probe_learner =
                    NetworkLearner::new(cfg.model.clone(), m, &cfg.learner, seed, &registry)?;
                if cfg.clock == Clock::Realtime
                    && !cfg.allow_allocating_feedforward
                    && !probe_learner.predictor()?.is_realtime()
                {
                    return Err(Error::Config(format!(
                        "prior '{}' has no compiled real-time path: its predictor evaluates candle \
                         code and allocates, which the realtime loop refuses (allow it with \
                         allow_allocating_feedforward / --allow-allocating-feedforward)",
                        cfg.learner.prior.name
                    )));
                }
            }
            let make = hooks
                .learner
                .take()
                .unwrap_or_else(|| Box::new(make_learner));
            let probe = train_refs
                .first()
                .map(|r| {
                    let (q, qd, qdd) = r.state(0);
                    let pick = |v: &[f64]| joints.iter().map(|&j| v[j]).collect::<Vec<_>>();
                    (pick(q), pick(qd), pick(qdd))
                })
                .unwrap_or((vec![0.0; m], vec![0.0; m], vec![0.0; m]));
            trainer = Some(TrainerHandle::spawn(make, probe)?);
            match hooks.feedforward.take() {
                Some(f) => Active::Fixed(f),
                None => Active::Learned(Box::new(Learned {
                    snapshot: None,
                    select: partial.then(|| JointSelect::new(joints.clone())),
                })),
            }
        }
    };

    let deadline = Duration::from_secs_f64(1.0 / cfg.feedforward_hz);
    let realtime = cfg.clock == Clock::Realtime;
    let timing = Timing {
        realtime,
        deadline: (realtime || cfg.lockstep_deadline).then_some(deadline),
    };
    let mut recorder = match &cfg.record {
        Some(path) => {
            let mut meta = BTreeMap::new();
            meta.insert(
                "config".to_string(),
                serde_json::to_string(cfg).map_err(|e| Error::Config(e.to_string()))?,
            );
            Some(Recorder::create(path, &meta)?)
        }
        None => None,
    };

    let mut report = OnlineReport {
        config: cfg.clone(),
        train: PhaseReport::default(),
        test: PhaseReport::default(),
        train_history: Vec::new(),
        executions: Vec::new(),
        deadline_misses: 0,
        control_overruns: 0,
        model_swaps: 0,
        snapshots_published: 0,
        trainer_failures: Vec::new(),
        test_model_version: 0,
        samples_collected: 0,
        sim_seconds: 0.0,
        wall_seconds: 0.0,
        sim_seconds_per_wall_second: 0.0,
        loop_sim_seconds_per_wall_second: 0.0,
        latency: Latency::default(),
        realtime_priority: false,
        memory_locked: false,
        loop_cpu: None,
        loop_usage: ThreadUsage::default(),
        steal_seconds: 0.0,
        loop_cpu_steal_seconds: None,
        overruns: Vec::new(),
    };
    // After the trainer is spawned, so it keeps normal priority.
    let fifo = if realtime && cfg.realtime_priority {
        crate::rt::FifoGuard::try_new(80)
    } else {
        None
    };
    report.realtime_priority = fifo.is_some();
    let mlock = if realtime && cfg.realtime_priority {
        crate::rt::MemoryLock::try_new()
    } else {
        None
    };
    report.memory_locked = mlock.is_some();
    let pinned = if realtime && cfg.realtime_pin {
        crate::rt::Pinning::loop_and_trainer(trainer.as_ref())
    } else {
        None
    };
    report.loop_cpu = pinned.as_ref().map(|p| p.loop_cpu);
    let loop_cpu = report.loop_cpu;
    let steal0 = crate::rt::steal_seconds(None);
    let loop_steal0 = loop_cpu.and_then(|c| crate::rt::steal_seconds(Some(c)));
    let period_ns = 1e9 / cfg.control_hz;
    let mut loop_wall = 0.0;
    let mut step_ns: Vec<u32> = Vec::new();
    let mut ff_ns: Vec<u32> = Vec::new();
    let mut wake_ns: Vec<u32> = Vec::new();
    let mut index = 0usize;
    let mut execute = |ctl: &mut Controller,
                       r: &Reference,
                       active: &mut Active,
                       trainer: Option<&mut TrainerHandle>,
                       phase: Phase,
                       iteration: usize,
                       report: &mut OnlineReport|
     -> Result<Execution> {
        let steal_before = crate::rt::steal_seconds(loop_cpu);
        let t0 = Instant::now();
        let ex = ctl.execute(r, active, trainer, timing, (index, phase, iteration))?;
        let end_s = crate::rt::monotonic_seconds();
        loop_wall += t0.elapsed().as_secs_f64();
        // The loop's start, from its end: the last step finished wake + compute after the
        // last tick, (len - 1) periods after the first.
        let start_s = match (ex.wake_ns.last(), ex.step_ns.last()) {
            (Some(w), Some(c)) => {
                end_s - ((ex.wake_ns.len() - 1) as f64 * period_ns + *w as f64 + *c as f64) * 1e-9
            }
            _ => end_s,
        };
        let steal_ms = match (steal_before, crate::rt::steal_seconds(loop_cpu)) {
            (Some(a), Some(b)) => (b - a) * 1e3,
            _ => 0.0,
        };
        for (j, (w, c)) in ex.wake_ns.iter().zip(&ex.step_ns).enumerate() {
            if (*w as f64 + *c as f64) > period_ns && report.overruns.len() < MAX_LISTED_OVERRUNS {
                report.overruns.push(Overrun {
                    execution: ex.index,
                    label: ex.label.clone(),
                    step: j,
                    wake_us: *w as f64 / 1e3,
                    step_us: *c as f64 / 1e3,
                    tick_s: start_s + j as f64 * period_ns * 1e-9,
                });
            }
        }
        report.loop_usage.add(&ex.usage);
        index += 1;
        let (err, per_joint) = ex.tracking_error();
        report.executions.push(ExecutionSummary {
            index: ex.index,
            label: ex.label.clone(),
            phase,
            iteration,
            samples: ex.len(),
            tracking_error: err,
            per_joint,
            deadline_misses: ex.deadline_misses,
            control_overruns: ex.control_overruns,
            first_version: ex.version.first().copied().unwrap_or(0),
            last_version: ex.version.last().copied().unwrap_or(0),
            swaps: ex.swaps.len(),
            usage: ex.usage,
            steal_ms,
        });
        report.deadline_misses += ex.deadline_misses;
        report.control_overruns += ex.control_overruns;
        report.model_swaps += ex.swaps.len();
        report.sim_seconds += ex.len() as f64 * ex.dt;
        step_ns.extend_from_slice(&ex.step_ns);
        ff_ns.extend_from_slice(&ex.feedforward_ns);
        wake_ns.extend_from_slice(&ex.wake_ns);
        if let Some(rec) = recorder.as_mut() {
            rec.write_execution(&ex)?;
        }
        if let Some(f) = hooks.on_execution.as_mut() {
            f(&ex);
        }
        Ok(ex)
    };

    // Training phase. Fixed models learn nothing, so one pass shows their training error.
    let passes = if cfg.model.is_learned() {
        cfg.iterations
    } else {
        1
    };
    let mut started = false;
    for it in 0..passes {
        let mut sum = 0.0;
        for r in &train_refs {
            let ex = execute(
                &mut ctl,
                r,
                &mut active,
                trainer.as_mut(),
                Phase::Train,
                it,
                &mut report,
            )?;
            sum += ex.tracking_error().0;
            if let Some(tr) = trainer.as_mut() {
                tr.free_retired();
                tr.poll();
                let mut samples = ex.samples(cfg.learner.sample_stride);
                if partial {
                    samples = samples.select_joints(&joints)?;
                }
                report.samples_collected += samples.len();
                tr.send_samples(samples);
                match cfg.clock {
                    Clock::Lockstep => {
                        tr.train_blocking(cfg.learner.lockstep_epochs(report.samples_collected))
                    }
                    Clock::Realtime if !started => {
                        tr.start_continuous();
                        started = true;
                    }
                    Clock::Realtime => {}
                }
            }
        }
        report
            .train_history
            .push(sum / train_refs.len().max(1) as f64);
    }

    // Test phase: training stops; the newest published model is frozen in.
    if let Some(mut tr) = trainer.take() {
        tr.stop();
        if let Some(s) = tr.take_newest() {
            if let Active::Learned(l) = &mut active {
                l.snapshot = Some(s);
                report.model_swaps += 1;
            }
        }
        tr.free_retired();
        report.snapshots_published = tr.published;
        report.trainer_failures = std::mem::take(&mut tr.failures);
    }
    report.test_model_version = active.version();
    let last = passes;
    for (refs, phase_is_test) in [(&train_refs, false), (&test_refs, true)] {
        for r in refs.iter() {
            let ex = execute(
                &mut ctl,
                r,
                &mut active,
                None,
                Phase::Test,
                last,
                &mut report,
            )?;
            let (err, per_joint) = ex.tracking_error();
            let phase = if phase_is_test {
                &mut report.test
            } else {
                &mut report.train
            };
            phase.insert(&ex.label, err, per_joint);
        }
    }
    drop(pinned);
    drop(mlock);
    drop(fifo);
    if let (Some(a), Some(b)) = (steal0, crate::rt::steal_seconds(None)) {
        report.steal_seconds = b - a;
    }
    if let (Some(a), Some(b)) = (
        loop_steal0,
        loop_cpu.and_then(|c| crate::rt::steal_seconds(Some(c))),
    ) {
        report.loop_cpu_steal_seconds = Some(b - a);
    }
    if let Some(rec) = recorder {
        rec.finish()?;
    }
    report.wall_seconds = wall.elapsed().as_secs_f64();
    report.sim_seconds_per_wall_second = report.sim_seconds / report.wall_seconds.max(1e-12);
    report.loop_sim_seconds_per_wall_second = report.sim_seconds / loop_wall.max(1e-12);
    report.latency = Latency {
        control_step: LatencyStats::from_ns(&step_ns),
        feedforward: LatencyStats::from_ns(&ff_ns),
        wake: LatencyStats::from_ns(&wake_ns),
    };
    Ok(report)
}
