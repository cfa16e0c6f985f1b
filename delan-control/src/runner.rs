//! The online experiment (thesis 4.1): a training phase that executes the training
//! trajectories `iterations` times while the trainer learns from what the robot measured,
//! then a test phase (training stopped) over the training and the test trajectories.
use crate::catalog::Catalog;
use crate::config::{
    Clock, ModelKind, OnlineConfig, TrajectoryKind, PLANT_INERTIA_STREAM, PLANT_NOISE_STREAM,
};
use crate::controller::{Active, Controller, Execution, ExecutionMeta, Phase, Timing};
use crate::error::{Error, Result};
use crate::feedforward::{FeedForward, JointSelect, Learned, Rne, Zero};
use crate::mcap_log::Recorder;
use crate::metrics::{LatencyStats, PhaseReport};
use crate::online::{BaselineLearner, Learner, NetworkLearner, TrainerHandle};
use crate::plant::Plant;
use crate::rt::ThreadUsage;
use crate::trajectory::{character, Reference};
use delan_core::TrajectoryDataset;
use delan_sim::{SensorNoise, Simulator, SimulatorConfig};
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

/// What an online run measured: tracking results, with the realtime diagnostics apart
/// ([`RealtimeDiagnostics`], flattened into the same JSON object).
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
    /// How the loop kept time: misses, overruns, latencies, scheduling.
    #[serde(flatten)]
    pub realtime: RealtimeDiagnostics,
}

/// How the control loop kept its deadlines and what the machine did to it; the tracking
/// results do not depend on these in lockstep.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RealtimeDiagnostics {
    /// Feed-forward refreshes whose answer was discarded and the last tau_ff reused.
    pub deadline_misses: usize,
    /// Control steps that overran their period (realtime).
    pub control_overruns: usize,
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
/// Sees the plant before each pass ([`Hooks::before_pass`]).
pub type PassHook = Box<dyn FnMut(usize, &mut dyn Plant) -> Result<()>>;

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
    /// Called before each training pass (0-based) and once before the test phase (with the
    /// number of passes), with the plant: to change it mid-run (a payload picked up).
    pub before_pass: Option<PassHook>,
    /// Once set (from any thread: a Ctrl-C handler, a timeout), the run stops within a
    /// control step or, waiting for lockstep epochs, within about 10 ms plus the epoch in
    /// progress, and returns [`crate::Error::Cancelled`]; nothing is recorded.
    pub cancel: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    /// The lock on [`OnlineConfig::record`], taken by a caller that checked the path under
    /// it ([`delan_core::io::preflight::lock_output_target`], as [`crate::request::
    /// OnlineRequest::run_with`] does); the recorder then holds it instead of taking its own.
    pub record_lock: Option<delan_core::io::artifact::ArtifactLock>,
}

/// Runs an online experiment as configured.
pub fn run_online(cfg: &OnlineConfig, catalog: &Catalog) -> Result<OnlineReport> {
    run_online_with(cfg, catalog, Hooks::default())
}

/// The desired trajectories of `labels` on the control grid.
pub fn references(
    cfg: &OnlineConfig,
    catalog: &Catalog,
    labels: &[String],
) -> Result<Vec<Reference>> {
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
            let robot = cfg.resolve_robot(catalog)?;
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
pub fn plant_model(cfg: &OnlineConfig, catalog: &Catalog) -> Result<delan_sim::Model> {
    cfg.resolve_robot(catalog)?.perturbed_model(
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
        sc = sc.friction(f.simulator(&(0..n).collect::<Vec<_>>()));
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

/// Runs an online experiment with parts replaced by `hooks`: set up the plant, its
/// controller and the feed-forward, then the training phase (the learner trains on what
/// each pass measured), then the test phase with the newest model frozen in.
pub fn run_online_with(
    cfg: &OnlineConfig,
    catalog: &Catalog,
    mut hooks: Hooks,
) -> Result<OnlineReport> {
    cfg.validate(catalog)?;
    let wall = Instant::now();
    let setup = Setup::new(cfg, catalog)?;
    let sim = Simulator::new(plant_model(cfg, catalog)?, plant_config(cfg, setup.n))?;
    let mut ctl = Controller::new(sim, setup.gains.clone(), cfg.feedforward_hz)?;
    let (mut active, mut trainer) = feedforward(cfg, catalog, &setup, &mut hooks)?;
    if let Some(flag) = &hooks.cancel {
        ctl.cancel_on(flag.clone());
        if let Some(tr) = trainer.as_mut() {
            tr.cancel_on(flag.clone());
        }
    }
    let mut log = RunLog::new(cfg, hooks.on_execution.take(), hooks.record_lock.take())?;
    // After the trainer is spawned, so it keeps normal priority.
    let session = RealtimeSession::enter(cfg, trainer.as_ref());
    log.loop_cpu = session.loop_cpu();
    let mut before_pass = hooks.before_pass.take();
    let mut run = Run {
        cfg,
        setup: &setup,
        ctl: &mut ctl,
        active: &mut active,
        log: &mut log,
        before_pass: &mut before_pass,
    };
    let passes = run.train_phase(trainer.as_mut())?;
    if let Some(tr) = trainer.take() {
        run.freeze(tr);
    }
    run.test_phase(passes)?;
    session.leave(&mut log.report.realtime);
    log.finish(wall)
}

/// What a run needs before it starts: the robot's size and gains, the references, and the
/// joints the learner models.
struct Setup {
    n: usize,
    gains: crate::config::Gains,
    train_refs: Vec<Reference>,
    test_refs: Vec<Reference>,
    /// The joints the learner models (all by default); the others must stay still.
    joints: Vec<usize>,
}

impl Setup {
    fn new(cfg: &OnlineConfig, catalog: &Catalog) -> Result<Self> {
        let robot = cfg.resolve_robot(catalog)?;
        let n = robot.model()?.nv();
        let gains = match &cfg.gains {
            Some(g) => g.clone(),
            None => robot.gains()?,
        };
        let train_refs = references(cfg, catalog, &cfg.train)?;
        let test_refs = references(cfg, catalog, &cfg.test)?;
        if let Some(r) = train_refs.iter().chain(&test_refs).find(|r| r.n_dof != n) {
            return Err(Error::Config(format!(
                "trajectory '{}' has {} joints, robot '{}' has {n}",
                r.label, r.n_dof, cfg.robot
            )));
        }
        let joints = cfg.learner.learned_joints(n);
        if joints.len() < n && cfg.model.is_learned() {
            check_still_joints(train_refs.iter().chain(&test_refs), &joints)?;
        }
        Ok(Self {
            n,
            gains,
            train_refs,
            test_refs,
            joints,
        })
    }

    /// Whether the learner models fewer joints than the robot has.
    fn partial(&self) -> bool {
        self.joints.len() < self.n
    }

    /// The learner's coordinates of the first training state (zeros without one): the
    /// trainer evaluates it once to check a new model before publishing it.
    fn probe(&self) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let m = self.joints.len();
        self.train_refs
            .first()
            .map(|r| {
                let (q, qd, qdd) = r.state(0);
                let pick = |v: &[f64]| self.joints.iter().map(|&j| v[j]).collect::<Vec<_>>();
                (pick(q), pick(qd), pick(qdd))
            })
            .unwrap_or((vec![0.0; m], vec![0.0; m], vec![0.0; m]))
    }
}

/// The feed-forward of the configured model, and for a learned one the trainer thread that
/// publishes its snapshots.
fn feedforward(
    cfg: &OnlineConfig,
    catalog: &Catalog,
    setup: &Setup,
    hooks: &mut Hooks,
) -> Result<(Active, Option<TrainerHandle>)> {
    let fixed = |f: Box<dyn FeedForward>| Ok((Active::Fixed(f), None));
    match &cfg.model {
        ModelKind::Pd => fixed(hooks.feedforward.take().unwrap_or(Box::new(Zero))),
        ModelKind::Rne => match hooks.feedforward.take() {
            Some(f) => fixed(f),
            None => fixed(Box::new(Rne::new(
                cfg.resolve_robot(catalog)?
                    .perturbed_model(cfg.rne_perturbation, cfg.seed, 0)?,
            ))),
        },
        ModelKind::Delan | ModelKind::Ffnn | ModelKind::Baseline(_) => {
            // Fail early on a bad learner configuration (an unknown kind, a setting out of
            // range), not inside the thread.
            probe_learner(cfg, setup.joints.len(), &catalog.registry)?;
            let make = match hooks.learner.take() {
                Some(make) => make,
                // The trainer thread owns its copy of the priors and kinds.
                None => learner_factory(cfg, setup.joints.len(), catalog.registry.clone()),
            };
            let trainer = TrainerHandle::spawn(make, setup.probe())?;
            let active = match hooks.feedforward.take() {
                Some(f) => Active::Fixed(f),
                None => Active::Learned(Box::new(Learned {
                    snapshot: None,
                    select: setup
                        .partial()
                        .then(|| JointSelect::new(setup.joints.clone())),
                })),
            };
            Ok((active, Some(trainer)))
        }
    }
}

/// Builds the configured learner for `m` joints; it runs inside the trainer thread.
fn learner_factory(cfg: &OnlineConfig, m: usize, registry: delan_core::Registry) -> LearnerFactory {
    let (kind, lc, seed) = (cfg.model.clone(), cfg.learner.clone(), cfg.seed);
    Box::new(move || -> Result<Box<dyn Learner>> {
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
    })
}

/// Builds the configured learner once on this thread to surface configuration errors, and
/// refuses a prior whose predictor would allocate inside a realtime loop.
fn probe_learner(cfg: &OnlineConfig, m: usize, registry: &delan_core::Registry) -> Result<()> {
    if let ModelKind::Baseline(name) = &cfg.model {
        drop(BaselineLearner::new(
            name,
            &cfg.learner.baseline,
            m,
            cfg.seed,
            registry,
        )?);
        return Ok(());
    }
    let probe = NetworkLearner::new(cfg.model.clone(), m, &cfg.learner, cfg.seed, registry)?;
    if cfg.clock == Clock::Realtime
        && !cfg.allow_allocating_feedforward
        && !probe.predictor()?.is_realtime()
    {
        return Err(Error::Config(format!(
            "prior '{}' has no compiled real-time path: its predictor evaluates candle \
             code and allocates, which the realtime loop refuses (allow it with \
             allow_allocating_feedforward / --allow-allocating-feedforward)",
            cfg.learner.prior.name
        )));
    }
    Ok(())
}

/// The realtime privileges a run holds while its loops run (SCHED_FIFO, locked memory, CPU
/// pinning, each where permitted) and the hypervisor-steal counters at its start.
struct RealtimeSession {
    fifo: Option<crate::rt::FifoGuard>,
    mlock: Option<crate::rt::MemoryLock>,
    pinned: Option<crate::rt::Pinning>,
    steal0: Option<f64>,
    loop_steal0: Option<f64>,
}

impl RealtimeSession {
    fn enter(cfg: &OnlineConfig, trainer: Option<&TrainerHandle>) -> Self {
        let privileged = cfg.clock == Clock::Realtime && cfg.realtime_priority;
        let fifo = privileged
            .then(|| crate::rt::FifoGuard::try_new(80))
            .flatten();
        let mlock = privileged.then(crate::rt::MemoryLock::try_new).flatten();
        let pinned = (cfg.clock == Clock::Realtime && cfg.realtime_pin)
            .then(|| crate::rt::Pinning::loop_and_trainer(trainer))
            .flatten();
        let loop_cpu = pinned.as_ref().map(|p| p.loop_cpu);
        Self {
            fifo,
            mlock,
            pinned,
            steal0: crate::rt::steal_seconds(None),
            loop_steal0: loop_cpu.and_then(|c| crate::rt::steal_seconds(Some(c))),
        }
    }

    fn loop_cpu(&self) -> Option<usize> {
        self.pinned.as_ref().map(|p| p.loop_cpu)
    }

    /// Gives the privileges back and writes what the session had and what was stolen.
    fn leave(self, d: &mut RealtimeDiagnostics) {
        d.realtime_priority = self.fifo.is_some();
        d.memory_locked = self.mlock.is_some();
        let loop_cpu = self.loop_cpu();
        d.loop_cpu = loop_cpu;
        drop(self.pinned);
        drop(self.mlock);
        drop(self.fifo);
        if let (Some(a), Some(b)) = (self.steal0, crate::rt::steal_seconds(None)) {
            d.steal_seconds = b - a;
        }
        if let (Some(a), Some(b)) = (
            self.loop_steal0,
            loop_cpu.and_then(|c| crate::rt::steal_seconds(Some(c))),
        ) {
            d.loop_cpu_steal_seconds = Some(b - a);
        }
    }
}

/// The report as it fills, the latency samples of every step, and the recording.
struct RunLog {
    report: OnlineReport,
    timing: Timing,
    loop_cpu: Option<usize>,
    period_ns: f64,
    /// Wall time inside the control loops, s.
    loop_wall: f64,
    step_ns: Vec<u32>,
    ff_ns: Vec<u32>,
    wake_ns: Vec<u32>,
    recorder: Option<Recorder>,
    observer: Option<ExecutionObserver>,
}

impl RunLog {
    fn new(
        cfg: &OnlineConfig,
        observer: Option<ExecutionObserver>,
        lock: Option<delan_core::io::artifact::ArtifactLock>,
    ) -> Result<Self> {
        let realtime = cfg.clock == Clock::Realtime;
        let deadline = Duration::from_secs_f64(1.0 / cfg.feedforward_hz);
        let recorder = match &cfg.record {
            Some(path) => {
                let mut meta = BTreeMap::new();
                meta.insert(
                    "config".to_string(),
                    serde_json::to_string(cfg).map_err(|e| Error::Config(e.to_string()))?,
                );
                Some(match lock {
                    Some(lock) => Recorder::create_locked(path, lock, &meta)?,
                    None => Recorder::create(path, &meta)?,
                })
            }
            None => None,
        };
        Ok(Self {
            report: OnlineReport {
                config: cfg.clone(),
                train: PhaseReport::default(),
                test: PhaseReport::default(),
                train_history: Vec::new(),
                executions: Vec::new(),
                model_swaps: 0,
                snapshots_published: 0,
                trainer_failures: Vec::new(),
                test_model_version: 0,
                samples_collected: 0,
                sim_seconds: 0.0,
                wall_seconds: 0.0,
                realtime: RealtimeDiagnostics::default(),
            },
            timing: Timing {
                realtime,
                deadline: (realtime || cfg.lockstep_deadline).then_some(deadline),
            },
            loop_cpu: None,
            period_ns: 1e9 / cfg.control_hz,
            loop_wall: 0.0,
            step_ns: Vec::new(),
            ff_ns: Vec::new(),
            wake_ns: Vec::new(),
            recorder,
            observer,
        })
    }

    /// Executes `r` on `ctl` and books it: summary, counters, latencies, overruns, the
    /// recording and the observer.
    fn execute(
        &mut self,
        ctl: &mut Controller,
        r: &Reference,
        active: &mut Active,
        trainer: Option<&mut TrainerHandle>,
        phase: Phase,
        iteration: usize,
    ) -> Result<Execution> {
        let steal_before = crate::rt::steal_seconds(self.loop_cpu);
        let meta = ExecutionMeta {
            index: self.report.executions.len(),
            phase,
            iteration,
        };
        let t0 = Instant::now();
        let ex = ctl.execute(r, active, trainer, self.timing, meta)?;
        let end_s = crate::rt::monotonic_seconds();
        self.loop_wall += t0.elapsed().as_secs_f64();
        let steal_ms = match (steal_before, crate::rt::steal_seconds(self.loop_cpu)) {
            (Some(a), Some(b)) => (b - a) * 1e3,
            _ => 0.0,
        };
        self.note_overruns(&ex, end_s);
        self.summarise(&ex, steal_ms);
        if let Some(rec) = self.recorder.as_mut() {
            rec.write_execution(&ex)?;
        }
        if let Some(f) = self.observer.as_mut() {
            f(&ex);
        }
        Ok(ex)
    }

    /// Lists the steps of `ex` that overran their period (the first
    /// [`MAX_LISTED_OVERRUNS`] of the run), with their ticks on CLOCK_MONOTONIC.
    fn note_overruns(&mut self, ex: &Execution, end_s: f64) {
        let period_ns = self.period_ns;
        // The loop's start, from its end: the last step finished wake + compute after the
        // last tick, (len - 1) periods after the first.
        let start_s = match (ex.wake_ns.last(), ex.step_ns.last()) {
            (Some(w), Some(c)) => {
                end_s - ((ex.wake_ns.len() - 1) as f64 * period_ns + *w as f64 + *c as f64) * 1e-9
            }
            _ => end_s,
        };
        let overruns = &mut self.report.realtime.overruns;
        for (j, (w, c)) in ex.wake_ns.iter().zip(&ex.step_ns).enumerate() {
            if (*w as f64 + *c as f64) > period_ns && overruns.len() < MAX_LISTED_OVERRUNS {
                overruns.push(Overrun {
                    execution: ex.index,
                    label: ex.label.clone(),
                    step: j,
                    wake_us: *w as f64 / 1e3,
                    step_us: *c as f64 / 1e3,
                    tick_s: start_s + j as f64 * period_ns * 1e-9,
                });
            }
        }
    }

    /// Adds `ex` to the report's executions, counters and latency samples.
    fn summarise(&mut self, ex: &Execution, steal_ms: f64) {
        let (err, per_joint) = ex.tracking_error();
        let report = &mut self.report;
        report.executions.push(ExecutionSummary {
            index: ex.index,
            label: ex.label.clone(),
            phase: ex.phase,
            iteration: ex.iteration,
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
        report.realtime.loop_usage.add(&ex.usage);
        report.realtime.deadline_misses += ex.deadline_misses;
        report.realtime.control_overruns += ex.control_overruns;
        report.model_swaps += ex.swaps.len();
        report.sim_seconds += ex.len() as f64 * ex.dt;
        self.step_ns.extend_from_slice(&ex.step_ns);
        self.ff_ns.extend_from_slice(&ex.feedforward_ns);
        self.wake_ns.extend_from_slice(&ex.wake_ns);
    }

    /// Closes the recording and fills in the run's rates and latency distributions.
    fn finish(mut self, wall: Instant) -> Result<OnlineReport> {
        if let Some(rec) = self.recorder.take() {
            rec.finish()?;
        }
        let r = &mut self.report;
        r.wall_seconds = wall.elapsed().as_secs_f64();
        r.realtime.sim_seconds_per_wall_second = r.sim_seconds / r.wall_seconds.max(1e-12);
        r.realtime.loop_sim_seconds_per_wall_second = r.sim_seconds / self.loop_wall.max(1e-12);
        r.realtime.latency = Latency {
            control_step: LatencyStats::from_ns(&self.step_ns),
            feedforward: LatencyStats::from_ns(&self.ff_ns),
            wake: LatencyStats::from_ns(&self.wake_ns),
        };
        Ok(self.report)
    }
}

/// A run in progress: the two phases over the controller, the feed-forward and the log.
struct Run<'a> {
    cfg: &'a OnlineConfig,
    setup: &'a Setup,
    ctl: &'a mut Controller,
    active: &'a mut Active,
    log: &'a mut RunLog,
    before_pass: &'a mut Option<PassHook>,
}

impl Run<'_> {
    fn call_before_pass(&mut self, pass: usize) -> Result<()> {
        match self.before_pass.as_mut() {
            Some(f) => f(pass, self.ctl.plant_mut()),
            None => Ok(()),
        }
    }

    /// The training phase: `iterations` passes over the training trajectories (one for a
    /// fixed model, which learns nothing), each execution's samples handed to the trainer.
    /// Returns the number of passes.
    fn train_phase(&mut self, mut trainer: Option<&mut TrainerHandle>) -> Result<usize> {
        let passes = if self.cfg.model.is_learned() {
            self.cfg.iterations
        } else {
            1
        };
        let mut started = false;
        for it in 0..passes {
            self.call_before_pass(it)?;
            let mut sum = 0.0;
            for r in &self.setup.train_refs {
                let ex = self.log.execute(
                    self.ctl,
                    r,
                    self.active,
                    trainer.as_deref_mut(),
                    Phase::Train,
                    it,
                )?;
                sum += ex.tracking_error().0;
                if let Some(tr) = trainer.as_deref_mut() {
                    self.hand_off(tr, &ex, &mut started)?;
                }
            }
            let mean = sum / self.setup.train_refs.len().max(1) as f64;
            self.log.report.train_history.push(mean);
        }
        Ok(passes)
    }

    /// Gives the trainer the samples of `ex` (the learner's joints of every
    /// `sample_stride`-th step), then trains: lockstep, the configured epochs now; realtime,
    /// continuous training from the first hand-off on.
    fn hand_off(
        &mut self,
        tr: &mut TrainerHandle,
        ex: &Execution,
        started: &mut bool,
    ) -> Result<()> {
        tr.free_retired();
        tr.poll();
        let mut samples = ex.samples(self.cfg.learner.sample_stride);
        if self.setup.partial() {
            samples = samples.select_joints(&self.setup.joints)?;
        }
        self.log.report.samples_collected += samples.len();
        tr.send_samples(samples);
        match self.cfg.clock {
            Clock::Lockstep => tr.train_blocking(
                self.cfg
                    .learner
                    .lockstep_epochs(self.log.report.samples_collected),
            )?,
            Clock::Realtime if !*started => {
                tr.start_continuous();
                *started = true;
            }
            Clock::Realtime => {}
        }
        Ok(())
    }

    /// Stops training and freezes the newest published model in.
    fn freeze(&mut self, mut tr: TrainerHandle) {
        tr.stop();
        if let Some(s) = tr.take_newest() {
            if let Active::Learned(l) = &mut *self.active {
                l.snapshot = Some(s);
                self.log.report.model_swaps += 1;
            }
        }
        tr.free_retired();
        self.log.report.snapshots_published = tr.published;
        self.log.report.trainer_failures = std::mem::take(&mut tr.failures);
    }

    /// The test phase: the training and then the test trajectories with the frozen model.
    fn test_phase(&mut self, passes: usize) -> Result<()> {
        self.log.report.test_model_version = self.active.version();
        self.call_before_pass(passes)?;
        for (refs, phase_is_test) in [
            (&self.setup.train_refs, false),
            (&self.setup.test_refs, true),
        ] {
            for r in refs.iter() {
                let ex = self
                    .log
                    .execute(self.ctl, r, self.active, None, Phase::Test, passes)?;
                let (err, per_joint) = ex.tracking_error();
                let report = &mut self.log.report;
                let phase = if phase_is_test {
                    &mut report.test
                } else {
                    &mut report.train
                };
                phase.insert(&ex.label, err, per_joint);
            }
        }
        Ok(())
    }
}
