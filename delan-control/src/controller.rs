//! The control loop: tau = Kp (q_d - q) + Kd (qd_d - qd) + tau_ff at the control rate
//! (500 Hz), with the desired state and tau_ff = f^-1(q_d, qd_d, qdd_d) refreshed at the
//! feed-forward rate (200 Hz) and held in between (thesis 4.1).
//!
//! A feed-forward call that overruns its deadline (1 / feed-forward rate), fails, or answers
//! non-finite torques is discarded: the last tau_ff is reused and the miss counted. Everything
//! recorded per step is preallocated, and in realtime also written once (page-faulted in),
//! before the trajectory starts; the loop itself neither allocates, frees nor blocks (new
//! models arrive through [`TrainerHandle::take_newest`], one atomic swap).
//!
//! Terms (realtime clock), for step j with tick t_j = start + j T (T = 1 / control rate):
//! - *wake lateness*: how long after t_j the step started (sleep and scheduling latency);
//! - *control step*: the step's compute time from its start to the torque applied and
//!   recorded (feed-forward call included on feed-forward ticks);
//! - *overrun*: a step that finished after t_{j+1}, the start of the next period, i.e. wake
//!   lateness + compute time > T; the next step then starts late, a late torque update;
//! - *deadline miss*: a feed-forward refresh whose answer was discarded because the call took
//!   longer than its deadline 1 / feed-forward rate (5 ms), failed or answered non-finite
//!   torques; the last tau_ff is held instead.
use crate::config::Gains;
use crate::error::{Error, Result};
use crate::feedforward::{FeedForward, Learned};
use crate::online::TrainerHandle;
use crate::plant::Plant;
use crate::trajectory::Reference;
use std::time::{Duration, Instant};

/// The feed-forward model in use.
pub enum Active {
    /// A model that never changes (none, RNE, or anything injected).
    Fixed(Box<dyn FeedForward>),
    /// A learned model, replaced by newer snapshots.
    Learned(Box<Learned>),
}

impl Active {
    /// Version of the model (0 for fixed models and the untrained network).
    pub fn version(&self) -> u64 {
        match self {
            Active::Fixed(_) => 0,
            Active::Learned(l) => l.version(),
        }
    }

    fn model(&mut self) -> &mut dyn FeedForward {
        match self {
            Active::Fixed(f) => f.as_mut(),
            Active::Learned(l) => l.as_mut(),
        }
    }
}

/// A model swap inside an executed trajectory.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Swap {
    /// Control step at which the new model was first used.
    pub step: usize,
    pub version: u64,
    /// Trainer epoch and loss of the snapshot.
    pub epoch: usize,
    pub loss: f64,
}

/// Training or testing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    Train,
    Test,
}

impl Phase {
    /// `train` or `test`.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Train => "train",
            Phase::Test => "test",
        }
    }
}

/// Everything one executed trajectory produced, per control step ((steps, n_dof) row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct Execution {
    /// Position in the run's execution order.
    pub index: usize,
    pub label: String,
    pub phase: Phase,
    /// Pass over the training set (0-based; test executions carry the last pass + 1).
    pub iteration: usize,
    pub n_dof: usize,
    pub dt: f64,
    /// Desired state of the reference at each step.
    pub q_des: Vec<f64>,
    pub qd_des: Vec<f64>,
    pub qdd_des: Vec<f64>,
    /// Measured state at the start of each step, and its acceleration under the torque.
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    pub qdd: Vec<f64>,
    /// Applied torque and the feed-forward part of it.
    pub tau: Vec<f64>,
    pub tau_ff: Vec<f64>,
    /// Model version used at each step.
    pub version: Vec<u64>,
    pub swaps: Vec<Swap>,
    /// Feed-forward refreshes whose result was discarded (late, failed, non-finite, or
    /// beyond [`FEEDFORWARD_LIMIT_FACTOR`] times a joint's effort limit).
    pub deadline_misses: usize,
    /// Feed-forward refreshes.
    pub feedforward_ticks: usize,
    /// Control steps that finished after their period ended (realtime only).
    pub control_overruns: usize,
    /// Compute time of each control step, ns (realtime: excluding the wait for the tick).
    pub step_ns: Vec<u32>,
    /// Duration of each feed-forward call, ns.
    pub feedforward_ns: Vec<u32>,
    /// How late each control step started after its tick, ns (realtime only).
    pub wake_ns: Vec<u32>,
    /// What the loop thread's scheduling cost over the trajectory (realtime only; zeros
    /// where not available).
    pub usage: crate::rt::ThreadUsage,
}

impl Execution {
    /// Number of control steps.
    pub fn len(&self) -> usize {
        self.q.len() / self.n_dof.max(1)
    }

    /// True without steps.
    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }

    /// The thesis' tracking error: sum over reference samples i of the squared joint-position
    /// error, sum_i sum_j (q_d,ij - q_ij)^2, and the same per joint j.
    pub fn tracking_error(&self) -> (f64, Vec<f64>) {
        crate::metrics::tracking_error(&self.q_des, &self.q, self.n_dof)
    }

    /// The training samples of every `stride`-th step: measured (q, qd, qdd) and the applied
    /// tau.
    pub fn samples(&self, stride: usize) -> delan_core::Samples {
        let n = self.n_dof;
        let pick = |v: &[f64]| -> Vec<f64> {
            v.chunks(n)
                .step_by(stride.max(1))
                .flatten()
                .copied()
                .collect()
        };
        delan_core::Samples {
            n_dof: n,
            q: pick(&self.q),
            qd: pick(&self.qd),
            qdd: pick(&self.qdd),
            tau: pick(&self.tau),
            truth: None,
        }
    }
}

/// Whether and how the loop keeps wall-clock pace.
#[derive(Clone, Copy, Debug)]
pub struct Timing {
    /// Wait for each control tick (wall-clock pace).
    pub realtime: bool,
    /// Discard feed-forward answers that take longer than this.
    pub deadline: Option<Duration>,
}

/// Where an execution sits in a run: its position, phase and training pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ExecutionMeta {
    /// Position in the run's execution order.
    pub index: usize,
    pub phase: Phase,
    /// Pass over the training set (test executions carry the last pass + 1).
    pub iteration: usize,
}

/// The plant and its PD + feed-forward controller.
pub struct Controller {
    plant: Box<dyn Plant>,
    gains: Gains,
    n: usize,
    control_dt: f64,
    ff_dt: f64,
    q_hold: Vec<f64>,
    qd_hold: Vec<f64>,
    qdd_hold: Vec<f64>,
    tau_ff: Vec<f64>,
    ff_new: Vec<f64>,
    tau: Vec<f64>,
    /// Per joint: a feed-forward answer beyond this magnitude is discarded.
    ff_limit: Vec<f64>,
    /// Once set, an execution stops at its next control step ([`crate::Hooks::cancel`]).
    cancel: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

/// A feed-forward torque beyond this many times the joint's URDF effort limit is taken for
/// a broken model and discarded (the previous answer stays), as a non-finite one is: a
/// learner early in training can answer finite torques large enough to make the simulated
/// state overflow, which ended the whole run. No sane model of the robot asks for ten
/// times its motors' limits, so runs that worked before are unchanged. Joints without an
/// effort limit (URDF effort 0) have no bound.
pub const FEEDFORWARD_LIMIT_FACTOR: f64 = 10.0;

impl Controller {
    /// A controller for `plant` (stepped once per control period, [`Plant::dt`]) with the
    /// given gains and feed-forward rate.
    pub fn new(plant: impl Plant + 'static, gains: Gains, feedforward_hz: f64) -> Result<Self> {
        let n = plant.n_dof();
        gains.validate(n)?;
        let control_dt = plant.dt();
        if !(feedforward_hz.is_finite() && feedforward_hz > 0.0) {
            return Err(Error::Config("feed-forward rate must be positive".into()));
        }
        let z = vec![0.0; n];
        let ff_limit = plant
            .effort_limits()
            .iter()
            .map(|&e| match e {
                e if e > 0.0 => FEEDFORWARD_LIMIT_FACTOR * e,
                _ => f64::INFINITY,
            })
            .collect();
        Ok(Self {
            plant: Box::new(plant),
            gains,
            n,
            control_dt,
            ff_dt: 1.0 / feedforward_hz,
            q_hold: z.clone(),
            qd_hold: z.clone(),
            qdd_hold: z.clone(),
            tau_ff: z.clone(),
            ff_new: z.clone(),
            tau: z,
            ff_limit,
            cancel: None,
        })
    }

    /// The robot driven.
    /// Stops every execution at its next control step once `flag` is set, with
    /// [`Error::Cancelled`].
    pub fn cancel_on(&mut self, flag: std::sync::Arc<std::sync::atomic::AtomicBool>) {
        self.cancel = Some(flag);
    }

    pub fn plant(&self) -> &dyn Plant {
        self.plant.as_ref()
    }

    /// The robot driven, to change it between trajectories (a payload:
    /// [`Plant::set_link_inertial`]).
    pub fn plant_mut(&mut self) -> &mut dyn Plant {
        self.plant.as_mut()
    }

    /// Executes `reference` from its initial desired state (the robot is reset there) and
    /// records every step. `trainer` supplies newer models for a learned feed-forward.
    pub fn execute(
        &mut self,
        reference: &Reference,
        active: &mut Active,
        mut trainer: Option<&mut TrainerHandle>,
        timing: Timing,
        meta: ExecutionMeta,
    ) -> Result<Execution> {
        self.check_reference(reference)?;
        let mut ex = self.preallocate(reference, meta, timing.realtime);
        let (q0, qd0, _) = reference.state(0);
        self.plant.reset(q0, qd0)?;
        // Each trajectory starts from the feed-forward of its first desired state; the first
        // tick computes it, and a miss there falls back to zero torque.
        self.tau_ff.fill(0.0);
        let period = Duration::from_secs_f64(self.control_dt);
        let usage0 = if timing.realtime {
            crate::rt::ThreadUsage::now()
        } else {
            Default::default()
        };
        let start = Instant::now();
        let mut next_tick = 0usize;
        for j in 0..reference.len() {
            // One relaxed load per step: allocation- and lock-free, as the loop must be.
            if self
                .cancel
                .as_ref()
                .is_some_and(|c| c.load(std::sync::atomic::Ordering::Relaxed))
            {
                return Err(Error::Cancelled);
            }
            let tick = start + period * j as u32;
            if timing.realtime {
                wait_until(tick);
            }
            let step_start = Instant::now();
            if timing.realtime {
                ex.wake_ns
                    .push(ns(step_start.saturating_duration_since(tick)));
            }
            if j as f64 * self.control_dt >= next_tick as f64 * self.ff_dt - 1e-9 {
                next_tick += 1;
                self.refresh_feedforward(
                    j,
                    reference,
                    active,
                    trainer.as_deref_mut(),
                    timing,
                    &mut ex,
                );
            }
            self.control_step(&mut ex, active.version())?;
            if timing.realtime {
                let done = Instant::now();
                ex.step_ns.push(ns(done - step_start));
                if done > start + period * (j as u32 + 1) {
                    ex.control_overruns += 1;
                }
            }
        }
        if timing.realtime {
            ex.usage = crate::rt::ThreadUsage::now().since(&usage0);
        }
        Ok(ex)
    }

    /// Refuses a reference of another robot or sampled off the control grid.
    fn check_reference(&self, reference: &Reference) -> Result<()> {
        let reason = if reference.n_dof != self.n {
            format!("{} joints, the robot has {}", reference.n_dof, self.n)
        } else if (reference.dt - self.control_dt).abs() > 1e-12 {
            format!(
                "sampled every {} s, the control period is {} s",
                reference.dt, self.control_dt
            )
        } else {
            return Ok(());
        };
        Err(Error::Trajectory {
            label: reference.label.clone(),
            reason,
        })
    }

    /// An empty [`Execution`] with room for every step of `reference`, so recording never
    /// reallocates; in realtime its pages (and 256 KiB of stack) are touched once so the
    /// loop does not fault them in.
    fn preallocate(&self, reference: &Reference, meta: ExecutionMeta, realtime: bool) -> Execution {
        let (n, len) = (self.n, reference.len());
        let ticks_hint = (len as f64 * self.control_dt / self.ff_dt).ceil() as usize + 2;
        let mut ex = Execution {
            index: meta.index,
            label: reference.label.clone(),
            phase: meta.phase,
            iteration: meta.iteration,
            n_dof: n,
            dt: self.control_dt,
            q_des: reference.q.clone(),
            qd_des: reference.qd.clone(),
            qdd_des: reference.qdd.clone(),
            q: Vec::with_capacity(len * n),
            qd: Vec::with_capacity(len * n),
            qdd: Vec::with_capacity(len * n),
            tau: Vec::with_capacity(len * n),
            tau_ff: Vec::with_capacity(len * n),
            version: Vec::with_capacity(len),
            // At most one swap per feed-forward tick, so pushing never reallocates.
            swaps: Vec::with_capacity(ticks_hint),
            deadline_misses: 0,
            feedforward_ticks: 0,
            control_overruns: 0,
            step_ns: Vec::with_capacity(if realtime { len } else { 0 }),
            feedforward_ns: Vec::with_capacity(ticks_hint),
            wake_ns: Vec::with_capacity(if realtime { len } else { 0 }),
            usage: Default::default(),
        };
        if realtime {
            // Fresh allocations are mapped lazily: the first write to each page would fault
            // inside the loop (in a VM, a fault the host may have to serve too).
            for v in [
                &mut ex.q,
                &mut ex.qd,
                &mut ex.qdd,
                &mut ex.tau,
                &mut ex.tau_ff,
            ] {
                prefault(v);
            }
            prefault(&mut ex.version);
            prefault(&mut ex.step_ns);
            prefault(&mut ex.feedforward_ns);
            prefault(&mut ex.wake_ns);
            prefault_stack();
        }
        ex
    }

    /// A feed-forward tick at control step `j`: take the newest model the trainer published,
    /// hold the desired state of step `j`, and ask the model for tau_ff; a late, failed,
    /// non-finite or absurd answer is discarded (a deadline miss) and the last tau_ff kept.
    fn refresh_feedforward(
        &mut self,
        j: usize,
        reference: &Reference,
        active: &mut Active,
        trainer: Option<&mut TrainerHandle>,
        timing: Timing,
        ex: &mut Execution,
    ) {
        ex.feedforward_ticks += 1;
        if let (Active::Learned(l), Some(tr)) = (&mut *active, trainer) {
            if let Some(s) = tr.take_newest() {
                ex.swaps.push(Swap {
                    step: j,
                    version: s.version,
                    epoch: s.epoch,
                    loss: s.loss,
                });
                if let Some(old) = l.snapshot.replace(s) {
                    tr.retire(old);
                }
            }
        }
        let (q, qd, qdd) = reference.state(j);
        self.q_hold.copy_from_slice(q);
        self.qd_hold.copy_from_slice(qd);
        self.qdd_hold.copy_from_slice(qdd);
        let call = Instant::now();
        let res = active.model().inverse(
            &self.q_hold,
            &self.qd_hold,
            &self.qdd_hold,
            &mut self.ff_new,
        );
        let took = call.elapsed();
        ex.feedforward_ns.push(ns(took));
        let late = timing.deadline.is_some_and(|d| took > d);
        let sane = self
            .ff_new
            .iter()
            .zip(&self.ff_limit)
            .all(|(v, lim)| v.is_finite() && v.abs() <= *lim);
        if res.is_ok() && !late && sane {
            self.tau_ff.copy_from_slice(&self.ff_new);
        } else {
            ex.deadline_misses += 1;
        }
    }

    /// One control period: tau = Kp (q_d - q) + Kd (qd_d - qd) + tau_ff on the plant's
    /// feedback, applied for one period; the measurement and `version` are recorded.
    fn control_step(&mut self, ex: &mut Execution, version: u64) -> Result<()> {
        let (q, qd) = self.plant.feedback();
        for i in 0..self.n {
            self.tau[i] = self.gains.kp[i] * (self.q_hold[i] - q[i])
                + self.gains.kd[i] * (self.qd_hold[i] - qd[i])
                + self.tau_ff[i];
        }
        let sample = self.plant.step(&self.tau)?;
        ex.q.extend_from_slice(&sample.q);
        ex.qd.extend_from_slice(&sample.qd);
        ex.qdd.extend_from_slice(&sample.qdd);
        ex.tau.extend_from_slice(&sample.tau);
        ex.tau_ff.extend_from_slice(&self.tau_ff);
        ex.version.push(version);
        Ok(())
    }
}

/// Writes every element of `v`'s capacity once (so its pages are mapped), then empties it.
fn prefault<T: Copy + Default>(v: &mut Vec<T>) {
    v.resize(v.capacity(), T::default());
    std::hint::black_box(v.as_mut_slice());
    v.clear();
}

/// Touches 256 KiB of stack below the current frame, so the calls of the loop (the
/// predictor's scratch included) do not fault in new stack pages.
#[inline(never)]
fn prefault_stack() {
    let mut buf = [0u8; 256 << 10];
    std::hint::black_box(&mut buf);
}

fn ns(d: Duration) -> u32 {
    d.as_nanos().min(u32::MAX as u128) as u32
}

/// Sleeps most of the way, then spins: thread sleeps overshoot by tens of microseconds.
fn wait_until(deadline: Instant) {
    const SPIN: Duration = Duration::from_micros(150);
    loop {
        let now = Instant::now();
        if now >= deadline {
            return;
        }
        let left = deadline - now;
        if left > SPIN {
            std::thread::sleep(left - SPIN);
        } else {
            std::hint::spin_loop();
        }
    }
}
