//! The 7-dof Franka Emika Panda arm with hand (fingers locked).
use super::{Robot, UrdfSource};
use crate::config::{Gains, LearnerConfig};
use delan_sim::UrdfOptions;
use std::collections::BTreeMap;

/// Low PD gains chosen for the simulated arm (no source gives any), softer towards the
/// wrist.
pub fn gains() -> Gains {
    Gains {
        kp: vec![100.0, 100.0, 100.0, 100.0, 30.0, 20.0, 10.0],
        kd: vec![10.0, 10.0, 10.0, 10.0, 3.0, 2.0, 1.0],
    }
}

/// `panda`: gravity `(0, 0, -9.81)`, the finger joints locked at 0 if the URDF has them
/// moving; the default learner, no cosines, no plant presets.
pub fn robot() -> Robot {
    Robot {
        name: "panda".into(),
        aliases: vec!["panda-arm".into()],
        about: "7-dof Franka Emika Panda arm with hand, fingers locked".into(),
        urdf: UrdfSource::bundled(
            delan_sim::robots::PANDA_URDF,
            UrdfOptions::new()
                .lock_if_present("panda_finger_joint1")
                .lock_if_present("panda_finger_joint2"),
        ),
        gains: Some(gains()),
        learner: LearnerConfig::default(),
        cosines: None,
        plants: BTreeMap::new(),
    }
}
