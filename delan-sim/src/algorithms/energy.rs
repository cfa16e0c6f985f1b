//! Kinetic and potential energy.
use crate::algorithms::kinematics::{forward_kinematics, forward_kinematics_velocity};
use crate::data::Data;
use crate::model::Model;
use crate::spatial::Vec3;

/// Kinetic energy `T = 1/2 sum_i v_i^T I_i v_i = 1/2 qd^T M(q) qd`.
///
/// # Panics
/// If `q` or `qd` has the wrong length.
pub fn kinetic_energy(model: &Model, data: &mut Data, q: &[f64], qd: &[f64]) -> f64 {
    forward_kinematics_velocity(model, data, q, qd);
    let mut t = 0.0;
    for i in 1..=model.nv() {
        let v = &data.v[i];
        t += v.dot(&model.inertias[i].mul_motion(v));
    }
    0.5 * t
}

/// Potential energy of gravity `V = -sum_i m_i g . c_i` with `c_i` the centre of mass of body
/// `i` in the base frame (zero at the base origin), so that `g(q) = dV/dq`.
///
/// # Panics
/// If `q.len() != model.nv()`.
pub fn potential_energy(model: &Model, data: &mut Data, q: &[f64]) -> f64 {
    forward_kinematics(model, data, q);
    let mut moment = Vec3::zeros();
    for i in 1..=model.nv() {
        let y = &model.inertias[i];
        let x = &data.o_m_i[i];
        // m c in the base frame = R h + m p.
        moment += x.rotation * y.first_moment + x.translation * y.mass;
    }
    -model.gravity.dot(&moment)
}

/// Total mechanical energy `E = T + V`; for a frictionless arm `dE/dt = qd^T tau`.
///
/// # Panics
/// If `q` or `qd` has the wrong length.
pub fn total_energy(model: &Model, data: &mut Data, q: &[f64], qd: &[f64]) -> f64 {
    kinetic_energy(model, data, q, qd) + potential_energy(model, data, q)
}
