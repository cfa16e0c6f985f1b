//! Joint friction, kept apart from the rigid-body terms because learned rigid-body priors
//! cannot represent it: the simulator adds it, the models under test do not know it.
use crate::model::Model;

/// Default smoothing velocity of the Coulomb term, rad/s (or m/s).
pub const DEFAULT_VELOCITY_EPS: f64 = 1e-2;

/// Per-joint friction: viscous `b qd` plus Coulomb `mu sign(qd)`, the sign smoothed to
/// `tanh(qd / v_eps)` so the torque is continuous and the ODE stays non-stiff at rest.
#[derive(Clone, Debug, PartialEq)]
pub struct Friction {
    /// Viscous coefficients `b` (URDF `<dynamics damping>`).
    pub viscous: Vec<f64>,
    /// Coulomb levels `mu` (URDF `<dynamics friction>`).
    pub coulomb: Vec<f64>,
    /// Smoothing velocity `v_eps > 0`.
    pub velocity_eps: f64,
}

impl Friction {
    /// The coefficients of the URDF `<dynamics>` tags, with [`DEFAULT_VELOCITY_EPS`].
    pub fn from_model(model: &Model) -> Self {
        Self {
            viscous: model.joints().iter().map(|j| j.damping).collect(),
            coulomb: model.joints().iter().map(|j| j.friction).collect(),
            velocity_eps: DEFAULT_VELOCITY_EPS,
        }
    }

    /// No friction on any of `nv` joints.
    pub fn none(nv: usize) -> Self {
        Self {
            viscous: vec![0.0; nv],
            coulomb: vec![0.0; nv],
            velocity_eps: DEFAULT_VELOCITY_EPS,
        }
    }

    /// Whether every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        self.viscous.iter().chain(&self.coulomb).all(|&c| c == 0.0)
    }

    /// The torque friction takes out of the joints,
    /// `tau_f,i = b_i qd_i + mu_i tanh(qd_i / v_eps)`, into `out` (the equation of motion is
    /// `M qdd + c + g + tau_f = tau`).
    ///
    /// # Panics
    /// If `qd` or `out` is shorter than the number of joints.
    pub fn torque_into(&self, qd: &[f64], out: &mut [f64]) {
        for i in 0..self.viscous.len() {
            out[i] = self.viscous[i] * qd[i] + self.coulomb[i] * (qd[i] / self.velocity_eps).tanh();
        }
    }

    /// [`Friction::torque_into`] as a new vector.
    pub fn torque(&self, qd: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.viscous.len()];
        self.torque_into(qd, &mut out);
        out
    }
}
