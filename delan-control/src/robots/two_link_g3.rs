//! The 2-dof planar arm with 1 m links under gravity 3.0 (the same gains, learner and
//! cosines as [`super::two_link`]).
use super::{two_link, Robot, UrdfSource};
use crate::config::LearnerConfig;
use delan_sim::spatial::Vec3;
use delan_sim::UrdfOptions;
use std::collections::BTreeMap;

/// `two-link-g3`: gravity `(0, 0, -3.0)`.
pub fn robot() -> Robot {
    Robot {
        name: "two-link-g3".into(),
        aliases: Vec::new(),
        about: "2-dof planar arm with 1 m links, g 3.0".into(),
        urdf: UrdfSource::bundled(
            delan_sim::robots::TWO_LINK_G3_URDF,
            UrdfOptions::new().gravity(Vec3::new(0.0, 0.0, -3.0)),
        ),
        gains: Some(two_link::gains()),
        learner: LearnerConfig::default(),
        cosines: Some(two_link::cosines()),
        plants: BTreeMap::new(),
    }
}
