//! The bounds of the control loop and of the robots it loads, beside delan-core's
//! ([`delan_core::bounds::TABLE`]): [`table`] is the whole table `delan bounds` prints.
//! Each is checked before a run starts ([`crate::config::OnlineConfig::validate`], the MPC
//! settings' `validate`, delan-sim's URDF reader).
use delan_core::bounds::{Bound, Limit};

/// The bounds this crate and delan-sim check.
pub const TABLE: &[Bound] = &[
    Bound {
        field: "iterations, epochs (per trajectory), steps_per_trajectory, sample_stride",
        given_in: "online flags and options, robot-profile learner",
        max: Limit::Count(delan_core::bounds::MAX_STEPS as u64),
        why: "a budget, not an allocation; the bound keeps a typo from meaning forever",
    },
    Bound {
        field: "memory an online run plans to hold (duration x rate x joints)",
        given_in: "online flags (--duration, rates, trajectories, iterations)",
        max: Limit::Bytes(crate::config::MAX_RUN_MEMORY_BYTES),
        why: "estimated before the run: a twelfth of the project's 24 GiB machines",
    },
    Bound {
        field: "cosine velocity scale @k",
        given_in: "trajectory labels (cos_0@2)",
        max: Limit::Value(crate::config::COSINE_SCALE_RANGE.1),
        why: "the thesis goes to 3x; at 10x the arms leave every joint limit",
    },
    Bound {
        field: "cosine beta",
        given_in: "robot profiles",
        max: Limit::Value(crate::config::MAX_COSINE_BETA),
        why: "at beta 1 the 2-dof arm's second joint already reaches 50 rad/s",
    },
    Bound {
        field: "mpc samples",
        given_in: "reproduce profiles ([mpc])",
        max: Limit::Count(crate::mpc::MAX_SAMPLES as u64),
        why: "candidates are rolled out in one batch each control step",
    },
    Bound {
        field: "mpc horizon",
        given_in: "reproduce profiles ([mpc])",
        max: Limit::Count(crate::mpc::MAX_HORIZON as u64),
        why: "planning steps held per candidate",
    },
    Bound {
        field: "joints of a URDF (fixed ones included)",
        given_in: "--urdf, robot profiles, Robot.from_urdf",
        max: Limit::Count(delan_sim::urdf::MAX_JOINTS as u64),
        why: "the mass matrix is nv x nv; a 20,000-link chain aborted allocating 3.2 GB",
    },
    Bound {
        field: "XML nesting of a URDF",
        given_in: "--urdf, robot profiles",
        max: Limit::Count(delan_sim::urdf::MAX_XML_DEPTH as u64),
        why: "urdf-rs recurses per level; 30,000 levels overflow the stack",
    },
];

/// delan-core's bounds followed by this crate's and delan-sim's: every bound a run of the
/// control loop or of training checks.
pub fn table() -> Vec<Bound> {
    delan_core::bounds::TABLE
        .iter()
        .chain(TABLE)
        .copied()
        .collect()
}
