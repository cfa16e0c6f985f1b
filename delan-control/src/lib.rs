//! PD + learned feed-forward control and online learning (thesis 3.4 and 4.1) on the
//! simulated robots of delan-sim.
//!
//! - [`trajectory`]: cosine and character trajectories on the control grid;
//! - [`controller`]: tau = Kp (q_d - q) + Kd (qd_d - qd) + tau_ff at 500 Hz, desired state and
//!   tau_ff refreshed at 200 Hz;
//! - [`feedforward`]: none, analytical RNE (optionally perturbed), learned predictor;
//! - [`online`]: the trainer thread publishing model snapshots after every epoch;
//! - [`metrics`]: the thesis' tracking error, latency statistics;
//! - [`mcap_log`]: MCAP recordings and reading them back as datasets;
//! - [`catalog`]: [`Catalog`], the priors, model kinds and robots by name, built once in
//!   `main` and handed to everything that resolves a name;
//! - [`robots`]: the robots as a type ([`robots::Robot`]): URDF, gains, learner, cosines and
//!   plant presets of each bundled robot, one file each, and robots of your own;
//! - [`runner`]: [`run_online`], the whole experiment from an [`OnlineConfig`];
//! - [`rt`]: SCHED_FIFO, mlockall and CPU pinning for the realtime loop where permitted,
//!   page-fault, preemption and hypervisor-steal counters.
//!
//! Realtime terms (see [`controller`]): an *overrun* is a control step that finished after
//! the start of the next control period (wake lateness + compute > 2 ms at 500 Hz); a
//! *deadline miss* is a feed-forward refresh whose answer was discarded (the call took longer
//! than 1 / feed-forward rate = 5 ms, failed, answered non-finite torques, or torques beyond
//! [`controller::FEEDFORWARD_LIMIT_FACTOR`] times a joint's effort limit) so the last tau_ff
//! was held. The realtime loop preallocates and page-faults in everything it records
//! before each trajectory, and takes new models from a lock-free single-slot mailbox.
//!
//! Where the thesis gives no numbers, the choices are: low PD gains per robot
//! ([`robots::Robot::gains`]); characters rescaled to 3 s; cosine velocity scale 1x = beta 0.1
//! over 8 s; the robot is reset to each trajectory's initial desired state; a learned model's
//! version 0 (before the first snapshot) answers zero torque; every 5th control step is a
//! training sample. The tracking error is evaluated at every control step (the reference is
//! resampled to the 500 Hz grid).
//!
//! One lockstep online run: the two-link arm learns a DeLaN feed-forward on the cosine cos_0
//! at 1x, then follows it at twice the speed with training stopped:
//!
//! ```
//! use delan_control::{run_online, LearnerConfig, LearnerNetwork, ModelKind, OnlineConfig};
//! use delan_control::TrajectoryKind;
//!
//! let cfg = OnlineConfig {
//!     trajectories: TrajectoryKind::Cosine,
//!     train: vec!["cos_0".into()],
//!     test: vec!["cos_0@2".into()],
//!     model: ModelKind::Delan,
//!     iterations: 2,
//!     cosine_duration: 1.0,
//!     learner: LearnerConfig {
//!         network: LearnerNetwork { width: 16, ..LearnerNetwork::default() },
//!         epochs_per_trajectory: 5,
//!         ..LearnerConfig::default()
//!     },
//!     ..OnlineConfig::default()
//! };
//! let report = run_online(&cfg, &delan_control::Catalog::builtin())?;
//! // One tracking error per training pass, then the frozen model on the test trajectory.
//! assert_eq!(report.train_history.len(), 2);
//! assert!(report.test.tracking_error.is_finite());
//! assert!(report.test_model_version > 0);
//! # Ok::<(), delan_control::Error>(())
//! ```
pub mod bounds;
pub mod catalog;
pub mod config;
pub mod controller;
pub mod error;
pub mod feedforward;
#[cfg(feature = "mcap")]
pub mod mcap_log;
#[cfg(not(feature = "mcap"))]
#[path = "mcap_log_off.rs"]
pub mod mcap_log;
pub mod metrics;
/// Model-predictive control (MPPI) with a learned or rigid-body forward model (thesis 5.7).
pub mod mpc;
pub mod online;
pub mod plant;
pub mod request;
pub mod rigid_step;
pub mod rne_residual;
pub mod robots;
pub mod rt;
pub mod runner;
pub mod trajectory;

/// The simulator the robots are built on (their URDF options, models), re-exported so a
/// crate registering a robot of its own needs no delan-sim dependency of its own.
pub use delan_sim as sim;

pub use catalog::Catalog;
pub use config::{
    Clock, FrictionSpec, Gains, LearnerConfig, LearnerNetwork, LearnerTraining, ModelKind,
    NoiseSpec, OnlineConfig, PlantConfig, StribeckSpec, TrajectoryKind,
};
pub use error::{Error, Result};
pub use runner::{run_online, run_online_with, Hooks, OnlineReport};
