//! The asynchronous online learner (thesis 3.4, fig. 3.3): a trainer thread receives the
//! samples of each executed trajectory, trains epoch after epoch on all samples so far and
//! publishes an immutable snapshot (a compiled [`Predictor`]) after each epoch. The control
//! loop takes the newest snapshot at its feed-forward ticks from a single-slot mailbox (one
//! atomic pointer swap: no lock, no allocation, no free in the loop; a snapshot that is
//! replaced before the loop took it is freed by the trainer thread).
//!
//! A failing epoch (an error, a panic, or a model that answers non-finite torques) publishes
//! nothing; the loop keeps the last good model.
use crate::config::{LearnerConfig, ModelKind};
use crate::error::{Error, Result};
use candle_core::DType;
use delan_core::nn::params::Initializer;
use delan_core::predictor::Predictor;
use delan_core::train::{Objective, Trainer};
use delan_core::{InverseDynamics, Model, ModelConfig, Registry, Samples};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicPtr, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// One training epoch's result.
pub struct EpochOutput {
    /// Mean training loss.
    pub loss: f64,
    /// The model after the epoch, compiled.
    pub predictor: Predictor<f64>,
}

/// What the trainer thread trains. Built inside the thread (candle models need not move).
pub trait Learner {
    /// Appends samples to the training set.
    fn add_samples(&mut self, samples: &Samples) -> Result<()>;
    /// One epoch over all samples so far.
    fn epoch(&mut self) -> Result<EpochOutput>;
    /// False when another epoch would give the same model as the last one (a baseline
    /// that has seen no new samples): the trainer then waits instead of republishing.
    fn has_news(&self) -> bool {
        true
    }
}

/// A registered baseline kind in its online form ([`delan_core::learners::kinds::OnlineBaseline`]):
/// each executed trajectory's samples go in; an "epoch" refits on what the form holds (a
/// sliding window for GPR and SVR, every sample for LWPR's incremental update) and
/// publishes the fitted model. Its loss is the torque MSE on the newest trajectory's
/// samples, predicted by the refitted model.
pub struct BaselineLearner {
    kind: String,
    form: Box<dyn delan_core::learners::kinds::OnlineBaseline>,
    newest: Option<Samples>,
    fresh: bool,
}

impl BaselineLearner {
    /// The online form of kind `kind` with `settings` (merged over its defaults) for
    /// `n_dof` joints, resolved through `registry`.
    pub fn new(
        kind: &str,
        settings: &serde_json::Value,
        n_dof: usize,
        seed: u64,
        registry: &Registry,
    ) -> Result<Self> {
        let overrides = (!settings.is_null()).then_some(settings);
        let config = registry.resolve_model(kind, overrides)?;
        let entry = registry.model_entry(kind)?;
        Ok(Self {
            kind: kind.to_string(),
            form: (entry.online)(&config, n_dof, seed)?,
            newest: None,
            fresh: false,
        })
    }
}

impl Learner for BaselineLearner {
    fn add_samples(&mut self, samples: &Samples) -> Result<()> {
        self.form.add(samples)?;
        self.newest = Some(samples.clone());
        self.fresh = true;
        Ok(())
    }

    fn epoch(&mut self) -> Result<EpochOutput> {
        let newest = self
            .newest
            .as_ref()
            .ok_or_else(|| Error::Trainer("no samples yet".into()))?;
        let fitted = self.form.snapshot()?;
        let model = Model::Baseline(delan_core::model::BaselineModel::new(fitted)?);
        let loss = delan_core::train::metrics::evaluate(&model, newest)
            .map_err(|e| Error::Trainer(format!("{}: {e}", self.kind)))?
            .torque_mse;
        self.fresh = false;
        Ok(EpochOutput {
            loss,
            predictor: Predictor::new(&model)?,
        })
    }

    fn has_news(&self) -> bool {
        self.fresh
    }
}

/// DeLaN (any registered prior) or FF-NN trained with delan-core's stateful [`Trainer`].
pub struct NetworkLearner {
    model: Model,
    trainer: Trainer,
    samples: Option<Samples>,
    objective: Option<Objective>,
}

impl NetworkLearner {
    /// The model configuration an online run of `kind` uses.
    pub fn model_config(kind: ModelKind, n_dof: usize, cfg: &LearnerConfig) -> Result<ModelConfig> {
        let network = cfg.network.network_config(n_dof)?;
        Ok(match kind {
            ModelKind::Delan => ModelConfig::Delan {
                network,
                features: cfg.network.features,
                prior: cfg.prior.clone(),
            },
            ModelKind::Ffnn => ModelConfig::Ffnn { network },
            other => return Err(Error::Config(format!("model '{other:?}' is not learned"))),
        })
    }

    /// A freshly initialised learner, its prior resolved through `registry`.
    pub fn new(
        kind: ModelKind,
        n_dof: usize,
        cfg: &LearnerConfig,
        seed: u64,
        registry: &Registry,
    ) -> Result<Self> {
        let mc = Self::model_config(kind, n_dof, cfg)?;
        let dtype = if cfg.f64 { DType::F64 } else { DType::F32 };
        let model = Model::build(&mc, registry, dtype, Initializer::new(seed))?;
        let trainer = Trainer::new(&model, &cfg.train_config(seed))?;
        Ok(Self {
            model,
            trainer,
            samples: None,
            objective: None,
        })
    }

    /// The model as it is now, compiled.
    pub fn predictor(&self) -> Result<Predictor<f64>> {
        Ok(Predictor::new(&self.model)?)
    }

    /// The model being trained.
    pub fn model(&self) -> &Model {
        &self.model
    }
}

impl Learner for NetworkLearner {
    fn add_samples(&mut self, samples: &Samples) -> Result<()> {
        match &mut self.samples {
            None => self.samples = Some(samples.clone()),
            Some(s) => s
                .append(samples)
                .map_err(|e| Error::Trainer(format!("samples changed joint count: {e}")))?,
        }
        self.objective = None;
        Ok(())
    }

    fn epoch(&mut self) -> Result<EpochOutput> {
        let samples = self
            .samples
            .as_ref()
            .ok_or_else(|| Error::Trainer("no samples yet".into()))?;
        if self.objective.is_none() {
            self.objective = Some(self.trainer.objective(&self.model, samples)?);
        }
        let objective = self.objective.as_ref().expect("set above");
        let loss = self.trainer.epoch(&self.model, samples, objective)?;
        if !self.model.params().all_finite()? {
            return Err(Error::Trainer("non-finite weights".into()));
        }
        Ok(EpochOutput {
            loss,
            predictor: Predictor::new(&self.model)?,
        })
    }
}

impl NetworkLearner {
    /// The number of joints the learner expects.
    pub fn n_dof(&self) -> usize {
        self.model.n_dof()
    }

    /// Sets every weight to `value` (fault injection: NaN weights must never be published).
    pub fn fill_weights(&mut self, value: f64) -> Result<()> {
        let params = self.model.params();
        let mut filled = std::collections::BTreeMap::new();
        for (name, t) in params.snapshot()? {
            let f = candle_core::Tensor::full(value, t.shape(), t.device())
                .and_then(|x| x.to_dtype(t.dtype()))
                .map_err(delan_core::Error::from)?;
            filled.insert(name, f);
        }
        params.load(&filled).map_err(Error::Trainer)
    }
}

/// An immutable model published by the trainer.
#[derive(Clone, Debug)]
pub struct Snapshot {
    /// 1, 2, ... in publication order.
    pub version: u64,
    /// Epochs trained when it was taken.
    pub epoch: usize,
    pub loss: f64,
    /// Training samples it has seen.
    pub samples: usize,
    pub predictor: Predictor<f64>,
}

/// The newest published snapshot, handed from the trainer to the loop by pointer swaps.
/// Unlike a channel (whose receiver frees the sender's message blocks, i.e. calls into the
/// allocator, possibly waiting on a lock the lower-priority trainer holds), taking from it
/// never allocates, frees or blocks.
pub struct Mailbox(AtomicPtr<Snapshot>);

impl Mailbox {
    fn new() -> Self {
        Self(AtomicPtr::new(std::ptr::null_mut()))
    }

    /// Puts `s` in; returns the snapshot it replaces (not taken yet), if any.
    fn put(&self, s: Box<Snapshot>) -> Option<Box<Snapshot>> {
        let old = self.0.swap(Box::into_raw(s), Ordering::AcqRel);
        // SAFETY: every non-null pointer in the slot came from Box::into_raw and is owned by
        // the slot; the swap moved that ownership to us.
        (!old.is_null()).then(|| unsafe { Box::from_raw(old) })
    }

    /// Takes the snapshot out, if there is one.
    fn take(&self) -> Option<Box<Snapshot>> {
        let p = self.0.swap(std::ptr::null_mut(), Ordering::AcqRel);
        // SAFETY: as in `put`.
        (!p.is_null()).then(|| unsafe { Box::from_raw(p) })
    }
}

impl Drop for Mailbox {
    fn drop(&mut self) {
        drop(self.take());
    }
}

/// Messages from the trainer thread (read between trajectories, never inside the loop).
#[derive(Debug)]
pub enum Event {
    /// A snapshot went into the mailbox.
    Published,
    /// Lockstep: the requested epochs are done (successful or not).
    EpochsDone,
    /// An epoch failed (error, panic or non-finite model); nothing was published.
    Failed(String),
}

enum Command {
    Samples(Samples),
    /// Lockstep: train exactly this many epochs, then report [`Event::EpochsDone`].
    Train(usize),
    /// Realtime: train continuously whenever there are samples.
    Continuous,
    Stop,
}

/// Handle to the trainer thread.
pub struct TrainerHandle {
    commands: Sender<Command>,
    events: Receiver<Event>,
    thread: Option<JoinHandle<()>>,
    /// Failures reported so far.
    pub failures: Vec<String>,
    /// Epochs that finished and published.
    pub published: u64,
    mailbox: Arc<Mailbox>,
    /// Replaced snapshots, freed between trajectories rather than inside the loop (a free
    /// can wait on the allocator's lock held by the lower-priority trainer thread).
    // Boxes on purpose: moving a Box in and out frees nothing.
    #[allow(clippy::vec_box)]
    retired: Vec<Box<Snapshot>>,
    lockstep_done: usize,
    /// Set to make the trainer thread leave a lockstep batch of epochs after the current
    /// one (a cancelled run), so that joining it does not wait for the whole batch.
    stop_now: Arc<AtomicBool>,
    /// The run's cancel flag ([`crate::Hooks::cancel`]), watched while waiting for epochs.
    cancel: Option<Arc<AtomicBool>>,
}

/// Retired snapshots kept before [`TrainerHandle::free_retired`] (more are freed at once).
const RETIRED_CAPACITY: usize = 4096;

impl TrainerHandle {
    /// Starts the trainer thread; `make` builds the learner inside it. `probe` is a state
    /// (q, qd, qdd) every snapshot is evaluated at before publication: a model answering
    /// non-finite torques there is not published.
    pub fn spawn<F>(make: F, probe: (Vec<f64>, Vec<f64>, Vec<f64>)) -> Result<Self>
    where
        F: FnOnce() -> Result<Box<dyn Learner>> + Send + 'static,
    {
        let (commands, cmd_rx) = channel::<Command>();
        let (ev_tx, events) = channel::<Event>();
        let mailbox = Arc::new(Mailbox::new());
        let slot = mailbox.clone();
        let stop_now = Arc::new(AtomicBool::new(false));
        let stop = stop_now.clone();
        let thread = std::thread::Builder::new()
            .name("delan-trainer".into())
            // candle's backward pass walks the graph recursively; the 2 MiB default of spawned
            // threads overflows (the main thread has 8 MiB).
            .stack_size(64 << 20)
            .spawn(move || trainer_main(make, probe, cmd_rx, ev_tx, &slot, &stop))
            .map_err(|e| Error::Trainer(format!("cannot start the trainer thread: {e}")))?;
        Ok(Self {
            commands,
            events,
            thread: Some(thread),
            failures: Vec::with_capacity(256),
            published: 0,
            mailbox,
            retired: Vec::with_capacity(RETIRED_CAPACITY),
            lockstep_done: 0,
            stop_now,
            cancel: None,
        })
    }

    /// Watches `flag` while waiting for lockstep epochs: once it is set,
    /// [`Self::train_blocking`] returns [`Error::Cancelled`] within a few milliseconds and the
    /// trainer leaves its batch after the epoch it is in.
    pub fn cancel_on(&mut self, flag: Arc<AtomicBool>) {
        self.cancel = Some(flag);
    }

    /// Hands the samples of an executed trajectory to the trainer.
    pub fn send_samples(&mut self, samples: Samples) {
        // A dead trainer is reported through `failures`; the loop carries on.
        if self.commands.send(Command::Samples(samples)).is_err() {
            self.note_dead();
        }
    }

    /// Lockstep: trains `epochs` epochs and waits for them (between trajectories, never
    /// inside the control loop).
    pub fn train_blocking(&mut self, epochs: usize) -> Result<()> {
        if self.commands.send(Command::Train(epochs)).is_err() {
            self.note_dead();
            return Ok(());
        }
        let target = self.lockstep_done + 1;
        while self.lockstep_done < target {
            // Looked at before every wait, as the trainer's events (one per epoch) can keep
            // the wait from ever timing out.
            if self
                .cancel
                .as_ref()
                .is_some_and(|c| c.load(Ordering::Relaxed))
            {
                self.stop_now.store(true, Ordering::Relaxed);
                return Err(Error::Cancelled);
            }
            // With a cancel flag, woken every few milliseconds to look at it.
            let next = match &self.cancel {
                Some(_) => self.events.recv_timeout(Duration::from_millis(10)),
                None => self
                    .events
                    .recv()
                    .map_err(|_| RecvTimeoutError::Disconnected),
            };
            match next {
                Ok(ev) => self.absorb(ev),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    self.note_dead();
                    return Ok(());
                }
            }
        }
        Ok(())
    }

    /// Realtime: start training whenever samples are there.
    pub fn start_continuous(&mut self) {
        if self.commands.send(Command::Continuous).is_err() {
            self.note_dead();
        }
    }

    fn note_dead(&mut self) {
        let msg = "trainer thread is gone".to_string();
        if self.failures.last() != Some(&msg) {
            self.failures.push(msg);
        }
    }

    fn absorb(&mut self, ev: Event) {
        match ev {
            Event::Published => self.published += 1,
            Event::EpochsDone => self.lockstep_done += 1,
            Event::Failed(why) => self.failures.push(why),
        }
    }

    /// Keeps a replaced snapshot until [`Self::free_retired`] (frees it at once when full).
    pub fn retire(&mut self, snapshot: Box<Snapshot>) {
        if self.retired.len() < self.retired.capacity() {
            self.retired.push(snapshot);
        }
    }

    /// Frees the retired snapshots (call between trajectories).
    pub fn free_retired(&mut self) {
        self.retired.clear();
    }

    /// The newest snapshot published since the last call, if any (older ones were freed by
    /// the trainer). Safe inside the loop: one atomic swap, no lock, no allocation.
    pub fn take_newest(&mut self) -> Option<Box<Snapshot>> {
        self.mailbox.take()
    }

    /// Reads the trainer's reports (publication counts, failures) without blocking; call
    /// between trajectories.
    pub fn poll(&mut self) {
        while let Ok(ev) = self.events.try_recv() {
            self.absorb(ev);
        }
    }

    /// The trainer thread (for pinning it to cores).
    #[cfg(unix)]
    pub fn pthread(&self) -> Option<libc::pthread_t> {
        use std::os::unix::thread::JoinHandleExt;
        self.thread
            .as_ref()
            .map(|t| t.as_pthread_t() as libc::pthread_t)
    }

    /// Stops training (the test phase) and joins the thread.
    pub fn stop(&mut self) {
        let _ = self.commands.send(Command::Stop);
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                self.failures.push("trainer thread panicked".into());
            }
        }
        while let Ok(ev) = self.events.try_recv() {
            self.absorb(ev);
        }
    }
}

impl Drop for TrainerHandle {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The trainer thread's body: build the learner, then serve the loop's commands (samples,
/// lockstep epochs, continuous training, stop) until told to stop or disconnected.
fn trainer_main<F>(
    make: F,
    probe: (Vec<f64>, Vec<f64>, Vec<f64>),
    commands: Receiver<Command>,
    events: Sender<Event>,
    mailbox: &Mailbox,
    stop_now: &AtomicBool,
) where
    F: FnOnce() -> Result<Box<dyn Learner>>,
{
    let learner = match catch_unwind(AssertUnwindSafe(make)) {
        Ok(Ok(l)) => l,
        Ok(Err(e)) => {
            let _ = events.send(Event::Failed(format!("cannot build the learner: {e}")));
            return drain_failing(commands, events);
        }
        Err(_) => {
            let _ = events.send(Event::Failed("building the learner panicked".into()));
            return drain_failing(commands, events);
        }
    };
    let mut t = TrainerThread {
        tau: vec![0.0; probe.0.len()],
        learner,
        probe,
        events,
        mailbox,
        stop_now,
        version: 0,
        epochs: 0,
        samples: 0,
    };
    let mut continuous = false;
    loop {
        let cmd = if continuous && t.samples > 0 {
            match commands.try_recv() {
                Ok(c) => Some(c),
                Err(TryRecvError::Empty) => None,
                Err(TryRecvError::Disconnected) => return,
            }
        } else {
            match commands.recv() {
                Ok(c) => Some(c),
                Err(_) => return,
            }
        };
        let go_on = match cmd {
            Some(Command::Samples(s)) => t.add_samples(&s),
            Some(Command::Train(k)) => t.train(k),
            Some(Command::Continuous) => {
                continuous = true;
                true
            }
            Some(Command::Stop) => false,
            None if !t.learner.has_news() => {
                // Nothing new to learn from (a baseline between trajectories): wait for
                // samples rather than republishing the same model.
                std::thread::sleep(Duration::from_millis(1));
                true
            }
            None => {
                let ok = t.epoch();
                // A learner failing every epoch would otherwise spin a core flat out.
                std::thread::sleep(Duration::from_micros(100));
                ok
            }
        };
        if !go_on {
            return;
        }
    }
}

/// The trainer thread's state: the learner, the probe a new model must answer finitely
/// before it is published, and the counts of versions, epochs and samples.
struct TrainerThread<'a> {
    learner: Box<dyn Learner>,
    probe: (Vec<f64>, Vec<f64>, Vec<f64>),
    tau: Vec<f64>,
    events: Sender<Event>,
    mailbox: &'a Mailbox,
    stop_now: &'a AtomicBool,
    version: u64,
    epochs: usize,
    samples: usize,
}

impl TrainerThread<'_> {
    /// Hands samples to the learner; a refusal is reported, not fatal. False once the loop
    /// is gone.
    fn add_samples(&mut self, s: &Samples) -> bool {
        self.samples += s.len();
        match self.learner.add_samples(s) {
            Ok(()) => true,
            Err(e) => self
                .events
                .send(Event::Failed(format!("adding samples: {e}")))
                .is_ok(),
        }
    }

    /// Lockstep: up to `k` epochs (fewer when the learner has nothing new after the first),
    /// then tells the loop they are done. False once the loop is gone.
    fn train(&mut self, k: usize) -> bool {
        for i in 0..k {
            if self.samples == 0
                || (i > 0 && !self.learner.has_news())
                || self.stop_now.load(Ordering::Relaxed)
            {
                break;
            }
            if !self.epoch() {
                return false;
            }
        }
        self.events.send(Event::EpochsDone).is_ok()
    }

    /// One epoch; its model is published when its loss is finite and it answers the probe
    /// with finite torques, else the epoch is reported failed. False once the loop is gone.
    fn epoch(&mut self) -> bool {
        self.epochs += 1;
        let epochs = self.epochs;
        let out = catch_unwind(AssertUnwindSafe(|| self.learner.epoch()));
        let ev = match out {
            Err(_) => Event::Failed(format!("epoch {epochs} panicked")),
            Ok(Err(e)) => Event::Failed(format!("epoch {epochs}: {e}")),
            Ok(Ok(mut o)) => {
                let (q, qd, qdd) = &self.probe;
                let ok = o.loss.is_finite()
                    && o.predictor.inverse(q, qd, qdd, &mut self.tau).is_ok()
                    && self.tau.iter().all(|t| t.is_finite());
                if ok {
                    self.version += 1;
                    // A snapshot the loop has not taken yet is replaced and freed here, in the
                    // trainer's thread.
                    drop(self.mailbox.put(Box::new(Snapshot {
                        version: self.version,
                        epoch: epochs,
                        loss: o.loss,
                        samples: self.samples,
                        predictor: o.predictor,
                    })));
                    Event::Published
                } else {
                    Event::Failed(format!("epoch {epochs}: non-finite model"))
                }
            }
        };
        self.events.send(ev).is_ok()
    }
}

/// Without a learner, answer lockstep requests so the loop never waits forever.
fn drain_failing(commands: Receiver<Command>, events: Sender<Event>) {
    while let Ok(cmd) = commands.recv() {
        match cmd {
            Command::Train(_) if events.send(Event::EpochsDone).is_err() => return,
            Command::Stop => return,
            _ => {}
        }
    }
}
