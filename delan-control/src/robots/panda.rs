//! The 7-dof Franka Emika Panda arm with hand (fingers locked).
use super::{Robot, UrdfSource};
use crate::config::{Gains, LearnerConfig};
use delan_core::PriorConfig;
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

/// The Panda's learner: the default one with the WAM's mass-matrix parametrisation
/// ([`super::wam7::mass`]: eps 1e-4, diag shift -3). Its wrist links are as light: the
/// URDF's link 5 to 7 inertias are 2e-3 to 3.5e-2 kg m^2, so the default eps = 0.01 added to
/// H's diagonal would be as large as the wrist's own inertia.
pub fn learner() -> LearnerConfig {
    LearnerConfig {
        prior: PriorConfig::energy(super::wam7::mass()),
        ..LearnerConfig::default()
    }
}

/// `panda`: gravity `(0, 0, -9.81)`, the finger joints locked at 0 if the URDF has them
/// moving; [`learner`], no cosines, no plant presets.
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
        learner: learner(),
        cosines: None,
        plants: BTreeMap::new(),
    }
}
