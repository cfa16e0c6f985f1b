//! The robot the controller drives, as a trait: the simulator is one implementation, a real
//! robot's driver would be another.
//!
//! The contract, per control period T (the plant's [`Plant::dt`], 2 ms at 500 Hz):
//! 1. the controller reads the feedback state (q, qd) with [`Plant::feedback`];
//! 2. it computes tau = Kp (q_d - q) + Kd (qd_d - qd) + tau_ff and writes it with
//!    [`Plant::step`], which applies tau for one period and returns the measurement of that
//!    period (q, qd, qdd at its start, the torque actually applied) that becomes training data;
//! 3. the next period starts.
//!
//! On a late cycle (a control step that finished after its period ended, counted as an
//! overrun by the realtime loop) the controller does not skip or repeat a step: the next
//! `step` is called as soon as possible and the period lost is the plant's to absorb. The
//! simulator integrates exactly T whatever the wall clock did (so lockstep runs are
//! deterministic); a driver for a real robot holds the last torque until the next write, as
//! motor amplifiers do, and reports the measured state of the moment it is called.
//!
//! `feedback` and `step` must not allocate or block (the realtime loop calls them at 500 Hz);
//! [`Plant::reset`] is called between trajectories and may take as long as it needs.
use crate::error::{Error, Result};
use delan_sim::{LinkInertial, Sample, Simulator};
use std::collections::VecDeque;

/// A robot driven at a fixed control period: read the state, write a torque.
pub trait Plant: Send {
    /// Joints (length of q, qd and tau).
    fn n_dof(&self) -> usize;

    /// Control period T, s: each [`Plant::step`] advances the robot by T.
    fn dt(&self) -> f64;

    /// Per joint, the largest torque the motor can apply (URDF effort), N m; 0 where
    /// unknown.
    fn effort_limits(&self) -> Vec<f64>;

    /// Moves the robot to (q, qd) before a trajectory (the simulator sets its state; a real
    /// robot would be driven there by its own controller).
    fn reset(&mut self, q: &[f64], qd: &[f64]) -> Result<()>;

    /// The state the PD law feeds back, (q, qd), at the start of the current period.
    fn feedback(&self) -> (&[f64], &[f64]);

    /// Applies `tau` for one period and returns the period's measurement: (q, qd, qdd) at its
    /// start, as the sensors saw them, and the torque actually applied.
    fn step(&mut self, tau: &[f64]) -> Result<&Sample>;

    /// Replaces one link's inertial parameters (a payload picked up; the simulator's model
    /// changes from the next step). A plant that cannot (a real robot) refuses.
    fn set_link_inertial(&mut self, inertial: LinkInertial) -> Result<()> {
        Err(Error::Config(format!(
            "this plant cannot change link '{}''s inertia",
            inertial.link
        )))
    }

    /// The plant's rigid-body model, where it has one (the simulator's).
    fn model(&self) -> Option<&delan_sim::Model> {
        None
    }
}

/// The simulated robot: PD feedback is the true state (sensor noise, when configured,
/// corrupts the recorded measurement, i.e. the training data, only), and an overrun costs
/// nothing (the integrator always advances exactly T).
impl Plant for Simulator {
    fn n_dof(&self) -> usize {
        Simulator::model(self).nv()
    }

    fn dt(&self) -> f64 {
        self.config().dt
    }

    fn effort_limits(&self) -> Vec<f64> {
        Simulator::model(self)
            .joints()
            .iter()
            .map(|j| j.effort)
            .collect()
    }

    fn reset(&mut self, q: &[f64], qd: &[f64]) -> Result<()> {
        Ok(self.set_state(q, qd)?)
    }

    fn feedback(&self) -> (&[f64], &[f64]) {
        (self.q(), self.qd())
    }

    fn step(&mut self, tau: &[f64]) -> Result<&Sample> {
        Ok(Simulator::step(self, tau)?)
    }

    fn set_link_inertial(&mut self, inertial: LinkInertial) -> Result<()> {
        Ok(Simulator::set_link_inertial(self, inertial)?)
    }

    fn model(&self) -> Option<&delan_sim::Model> {
        Some(Simulator::model(self))
    }
}

/// A plant whose torque arrives `delay` control periods after it was written (transport
/// delay of a bus or a network): tau applied at period j is the tau written at period
/// j - delay, zero torque for the first `delay` periods after a reset. The measurement
/// reports the torque applied, so training data stay consistent with the motion.
pub struct Delayed<P> {
    inner: P,
    delay: usize,
    queue: VecDeque<Vec<f64>>,
}

impl<P: Plant> Delayed<P> {
    /// `inner` with `delay` periods of transport delay on the torque.
    pub fn new(inner: P, delay: usize) -> Self {
        let n = inner.n_dof();
        Self {
            queue: (0..delay + 1).map(|_| vec![0.0; n]).collect(),
            inner,
            delay,
        }
    }

    /// The delay, in control periods.
    pub fn delay(&self) -> usize {
        self.delay
    }

    /// The plant behind the delay.
    pub fn inner(&self) -> &P {
        &self.inner
    }
}

impl<P: Plant> Plant for Delayed<P> {
    fn n_dof(&self) -> usize {
        self.inner.n_dof()
    }

    fn dt(&self) -> f64 {
        self.inner.dt()
    }

    fn effort_limits(&self) -> Vec<f64> {
        self.inner.effort_limits()
    }

    fn reset(&mut self, q: &[f64], qd: &[f64]) -> Result<()> {
        for t in &mut self.queue {
            t.fill(0.0);
        }
        self.inner.reset(q, qd)
    }

    fn feedback(&self) -> (&[f64], &[f64]) {
        self.inner.feedback()
    }

    fn step(&mut self, tau: &[f64]) -> Result<&Sample> {
        if tau.len() != self.n_dof() {
            return Err(Error::Config(format!(
                "tau has {} entries, the plant {} joints",
                tau.len(),
                self.n_dof()
            )));
        }
        // A ring of delay + 1 buffers: rotate the oldest to the back and overwrite it with
        // the newest, so stepping allocates nothing.
        let mut newest = self.queue.pop_front().expect("delay + 1 >= 1 buffers");
        newest.copy_from_slice(tau);
        self.queue.push_back(newest);
        let applied = self.queue.front().expect("delay + 1 >= 1 buffers");
        self.inner.step(applied)
    }

    fn set_link_inertial(&mut self, inertial: LinkInertial) -> Result<()> {
        self.inner.set_link_inertial(inertial)
    }

    fn model(&self) -> Option<&delan_sim::Model> {
        self.inner.model()
    }
}
