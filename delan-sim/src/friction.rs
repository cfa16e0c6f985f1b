//! Joint friction, kept apart from the rigid-body terms because learned rigid-body priors
//! cannot represent it: the simulator adds it, the models under test do not know it.
use crate::model::Model;

/// Default smoothing velocity of the Coulomb term, rad/s (or m/s).
pub const DEFAULT_VELOCITY_EPS: f64 = 1e-2;

/// Per-joint friction: viscous `b qd` plus Coulomb `mu sign(qd)`, the sign smoothed to
/// `tanh(qd / v_eps)` so the torque is continuous and the ODE stays non-stiff at rest, and
/// optionally a Stribeck term: friction that is higher near rest than in motion,
/// `s exp(-(qd / v_s)^2) sign(qd)` (the same smoothed sign).
#[derive(Clone, Debug, PartialEq)]
pub struct Friction {
    /// Viscous coefficients `b` (URDF `<dynamics damping>`).
    pub viscous: Vec<f64>,
    /// Coulomb levels `mu` (URDF `<dynamics friction>`).
    pub coulomb: Vec<f64>,
    /// Smoothing velocity `v_eps > 0`.
    pub velocity_eps: f64,
    /// The Stribeck term, if any (URDF has no tag for it).
    pub stribeck: Option<Stribeck>,
}

/// Per-joint Stribeck friction: the static level exceeds the Coulomb level by `s_i`, and the
/// excess decays as `exp(-(qd / v_s)^2)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Stribeck {
    /// Excess static friction `s_i >= 0` per joint (static level `mu_i + s_i`).
    pub levels: Vec<f64>,
    /// Stribeck velocity `v_s > 0`, rad/s (or m/s).
    pub velocity: f64,
}

impl Friction {
    /// The coefficients of the URDF `<dynamics>` tags, with [`DEFAULT_VELOCITY_EPS`].
    pub fn from_model(model: &Model) -> Self {
        Self {
            viscous: model.joints().iter().map(|j| j.damping).collect(),
            coulomb: model.joints().iter().map(|j| j.friction).collect(),
            velocity_eps: DEFAULT_VELOCITY_EPS,
            stribeck: None,
        }
    }

    /// No friction on any of `nv` joints.
    pub fn none(nv: usize) -> Self {
        Self {
            viscous: vec![0.0; nv],
            coulomb: vec![0.0; nv],
            velocity_eps: DEFAULT_VELOCITY_EPS,
            stribeck: None,
        }
    }

    /// Whether every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        let stribeck = self.stribeck.as_ref().map_or(&[][..], |s| &s.levels[..]);
        self.viscous
            .iter()
            .chain(&self.coulomb)
            .chain(stribeck)
            .all(|&c| c == 0.0)
    }

    /// The torque friction takes out of the joints,
    /// `tau_f,i = b_i qd_i + (mu_i + s_i exp(-(qd_i / v_s)^2)) tanh(qd_i / v_eps)` (`s_i` = 0
    /// without a Stribeck term), into `out` (the equation of motion is
    /// `M qdd + c + g + tau_f = tau`).
    ///
    /// # Panics
    /// If `qd` or `out` is shorter than the number of joints, or the Stribeck levels are.
    pub fn torque_into(&self, qd: &[f64], out: &mut [f64]) {
        for i in 0..self.viscous.len() {
            let level = self.coulomb[i]
                + self
                    .stribeck
                    .as_ref()
                    .map_or(0.0, |s| s.levels[i] * (-(qd[i] / s.velocity).powi(2)).exp());
            out[i] = self.viscous[i] * qd[i] + level * (qd[i] / self.velocity_eps).tanh();
        }
    }

    /// [`Friction::torque_into`] as a new vector.
    pub fn torque(&self, qd: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.viscous.len()];
        self.torque_into(qd, &mut out);
        out
    }
}
