//! The `three-link` robot: a 3-dof planar arm (`three_link.urdf`, links 1.0, 0.8, 0.6 m of
//! 1.0, 0.8, 0.5 kg) with low PD gains and the cosine table delan's experiments expect
//! (cos_0, cos_1 to train and test; cos_2, cos_3 to validate), registered with
//! `catalog.register_robot(three_link::robot())`. `delan online --robot three-link`,
//! `delan dynamics --robot three-link` and a `reproduce` profile's `task_space.robots` then
//! find it like a bundled robot.
use delan_control::config::{Gains, LearnerConfig};
use delan_control::robots::{CosineCentre, CosineFamily, Robot, UrdfSource};
use delan_control::sim::UrdfOptions;
use std::collections::BTreeMap;
use std::f64::consts::PI;

/// The arm's URDF.
pub const URDF: &str = include_str!("three_link.urdf");

/// Closed-loop natural frequencies of about 3 rad/s on every joint: gravity and inertia
/// visibly pull the PD-only arm off its path, so a learned feed-forward has work to do.
pub fn gains() -> Gains {
    Gains {
        kp: vec![40.0, 25.0, 10.0],
        kd: vec![8.0, 5.0, 2.0],
    }
}

/// Cosines about `q0 = (-0.3, -0.1, 0.1)` with amplitudes `(0.25, 0.35, 0.4) pi`.
pub fn cosines() -> CosineFamily {
    let table: [(&str, [f64; 3]); 4] = [
        ("cos_0", [2.0, 5.0, 3.0]),
        ("cos_1", [3.0, 7.0, 4.0]),
        ("cos_2", [5.0, 2.0, 6.0]),
        ("cos_3", [4.0, 6.0, 2.0]),
    ];
    CosineFamily {
        centre: CosineCentre::Fixed {
            q0: vec![-0.3, -0.1, 0.1],
            amplitude: vec![0.25 * PI, 0.35 * PI, 0.4 * PI],
        },
        frequencies: table
            .iter()
            .map(|(n, w)| (n.to_string(), w.to_vec()))
            .collect(),
    }
}

/// The robot: gravity (0, 0, -9.81), the default learner, no plant presets.
pub fn robot() -> Robot {
    Robot {
        name: "three-link".into(),
        aliases: vec!["3link".into()],
        about: "3-dof planar arm of the my-prior example crate".into(),
        urdf: UrdfSource::bundled(URDF, UrdfOptions::new()),
        gains: Some(gains()),
        learner: LearnerConfig::default(),
        cosines: Some(cosines()),
        plants: BTreeMap::new(),
    }
}
