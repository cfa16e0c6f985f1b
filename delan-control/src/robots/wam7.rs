//! The 7-dof Barrett WAM (with wrist, no hand), Barrett's 2008 inertial specifications.
use super::{CosineCentre, CosineFamily, Robot, UrdfSource};
use crate::config::{FrictionSpec, Gains, LearnerConfig, LearnerTraining, PlantConfig};
use delan_core::{MassMatrixConfig, PriorConfig};
use delan_sim::UrdfOptions;
use std::collections::BTreeMap;

/// The thesis' WAM cosine frequency table (first four joints; the last three stay still),
/// and two validation cosines of our own (cos_2, cos_3).
pub const COSINES: [(&str, [f64; 4]); 4] = [
    ("cos_0", [7.0, 5.0, 3.0, 2.0]),
    ("cos_1", [7.0, 3.0, 5.0, 2.0]),
    ("cos_2", [5.0, 7.0, 2.0, 3.0]),
    ("cos_3", [3.0, 5.0, 7.0, 2.0]),
];

/// The WAM joints its cosine trajectories move (thesis 4.1: the last three stay still).
pub const COSINE_JOINTS: [usize; 4] = [0, 1, 2, 3];

/// The moderate SL-style gains commonly used on the WAM.
pub fn gains() -> Gains {
    Gains {
        kp: vec![200.0, 300.0, 100.0, 100.0, 10.0, 10.0, 2.5],
        kd: vec![7.0, 15.0, 5.0, 2.5, 0.3, 0.3, 0.05],
    }
}

/// The WAM's mass-matrix parametrisation. Its wrist inertias (H_ii ~ 1e-4..1e-3 kg m^2) are
/// far below the 2-dof arm's, so eps = 0.01 would dominate them, and a SoftPlus diagonal
/// starting near 0.7 starts H orders of magnitude too large: eps 1e-4 and diag shift -3
/// (L_ii ~ 0.05 at initialisation).
pub fn mass() -> MassMatrixConfig {
    MassMatrixConfig {
        eps: 1e-4,
        diag_shift: -3.0,
        ..MassMatrixConfig::default()
    }
}

/// The WAM's learner: the energy prior with [`mass`], lr 1e-2, joints [`COSINE_JOINTS`].
/// With lr 1e-3 DeLaN barely fits the shoulder in an online budget; offline on WAM cosine
/// data, lr 1e-2 cut the test torque MSE from 322 to 42 (the FF-NN reached 471 in the same
/// epochs); that choice was made on test data, so `delan reproduce` runs each row at a
/// rate chosen on the validation cosines cos_2, cos_3 instead (`--tune`, the profiles'
/// `[tuned.wam7]`). The learner models joints 0-3, the ones the cosines move: the thesis
/// holds the last three still (sec. 4.1), and a model of all seven let DeLaN's wrist
/// torques drift (see [`LearnerConfig::joints`]).
pub fn learner() -> LearnerConfig {
    LearnerConfig {
        training: LearnerTraining {
            lr: 1e-2,
            ..LearnerTraining::default()
        },
        prior: PriorConfig::energy(mass()),
        joints: Some(COSINE_JOINTS.to_vec()),
        ..LearnerConfig::default()
    }
}

/// The WAM cosines: `q0` mid-range and `A` a sixth of each joint's range, frequencies
/// [`COSINES`].
pub fn cosines() -> CosineFamily {
    CosineFamily {
        centre: CosineCentre::Limits { divisor: 6.0 },
        frequencies: COSINES
            .iter()
            .map(|(n, w)| (n.to_string(), w.to_vec()))
            .collect(),
    }
}

/// `wam-like`: a plant that mirrors the thesis' real WAM, friction of its cable drives and
/// 10 % inertia perturbation.
///
/// The thesis (4.3.3, fig. 4.7) shows the real WAM's torque residual growing with |qd|,
/// i.e. friction of its cable drives that a rigid-body model does not explain, but gives
/// no coefficients; Barrett publishes none either. The numbers here are therefore chosen
/// by magnitude, not identified: Coulomb friction of about 2.5 % of each joint's peak
/// torque in the bundled URDF (effort 60, 60, 45, 30, 10, 10, 10 Nm -> 1.5, 1.5, 1.1,
/// 0.75 Nm on the cable-driven shoulder and elbow), 1.5 % on the wrist (0.15 Nm), and
/// viscous friction that adds about as much again at 1 rad/s on the large joints
/// (1.0, 1.0, 0.6, 0.4 Nm s/rad; wrist 0.05, 0.05, 0.02). At the cosines' velocities this
/// is a few percent of the applied torque, large enough to show in the tracking error and
/// in the residual over |qd|, small next to gravity. The inertia perturbation of 10 % is a
/// typical error of CAD-derived link parameters (the URDF's are Barrett's 2008 inertial
/// specifications). Sensors are exact (`noise: None`): the
/// WAM's encoders are fine-grained, and noise is a separate knob.
pub fn wam_like() -> PlantConfig {
    PlantConfig {
        inertia_perturbation: 0.1,
        friction: Some(FrictionSpec {
            viscous: vec![1.0, 1.0, 0.6, 0.4, 0.05, 0.05, 0.02],
            coulomb: vec![1.5, 1.5, 1.1, 0.75, 0.15, 0.15, 0.15],
            stribeck: None,
        }),
        noise: None,
    }
}

/// `wam7`: gravity `(0, 0, -9.81)`.
pub fn robot() -> Robot {
    Robot {
        name: "wam7".into(),
        aliases: Vec::new(),
        about: "7-dof Barrett WAM with wrist, no hand".into(),
        urdf: UrdfSource::bundled(delan_sim::robots::WAM7_URDF, UrdfOptions::new()),
        gains: Some(gains()),
        learner: learner(),
        cosines: Some(cosines()),
        plants: BTreeMap::from([("wam-like".to_string(), wam_like())]),
    }
}
