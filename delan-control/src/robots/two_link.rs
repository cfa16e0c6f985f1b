//! The 2-dof planar arm that generated the character dataset (links 3.27 m, gravity 9.81).
use super::{CosineCentre, CosineFamily, Robot, UrdfSource};
use crate::config::{Gains, LearnerConfig};
use delan_sim::UrdfOptions;
use std::collections::BTreeMap;
use std::f64::consts::PI;

/// The thesis' 2-dof cosine frequency table (cos_0, cos_1); two validation cosines of our
/// own (cos_2, cos_3: other frequencies on the same joints) for choosing learner settings;
/// and two test cosines (cos_4, cos_5) for the experiments that test on held-out cosines
/// (noise, long-term), so no test trajectory is also a tuning one. All six were fixed
/// before any run that uses cos_4 and cos_5.
pub const COSINES: [(&str, [f64; 2]); 6] = [
    ("cos_0", [2.0, 5.0]),
    ("cos_1", [3.0, 7.0]),
    ("cos_2", [5.0, 2.0]),
    ("cos_3", [4.0, 6.0]),
    ("cos_4", [6.0, 3.0]),
    ("cos_5", [3.0, 5.0]),
];

/// The low PD gains of the 2-dof arms. The thesis says "low gain" without numbers: these
/// give closed-loop natural frequencies of about 2-4 rad/s, so gravity and inertia visibly
/// pull the PD-only arm off the path, as in thesis fig. 4.8.
pub fn gains() -> Gains {
    Gains {
        kp: vec![10.0, 5.0],
        kd: vec![2.0, 1.0],
    }
}

/// The 2-dof cosines: `A = (0.3 pi, 0.5 pi)` about `q0 = (-0.3, -0.1)`, frequencies
/// [`COSINES`].
pub fn cosines() -> CosineFamily {
    CosineFamily {
        centre: CosineCentre::Fixed {
            q0: vec![-0.3, -0.1],
            amplitude: vec![0.3 * PI, 0.5 * PI],
        },
        frequencies: COSINES
            .iter()
            .map(|(n, w)| (n.to_string(), w.to_vec()))
            .collect(),
    }
}

/// `two-link`: gravity `(0, 0, -9.81)`, the default learner, no plant presets.
pub fn robot() -> Robot {
    Robot {
        name: "two-link".into(),
        aliases: Vec::new(),
        about: "2-dof planar arm of the character dataset (links 3.27 m, g 9.81)".into(),
        urdf: UrdfSource::bundled(delan_sim::robots::TWO_LINK_URDF, UrdfOptions::new()),
        gains: Some(gains()),
        learner: LearnerConfig::default(),
        cosines: Some(cosines()),
        plants: BTreeMap::new(),
    }
}
