//! Generalised gravity `g(q)`.
use crate::data::Data;
use crate::model::Model;
use crate::spatial::{r_mul, rt_mul, Force};

/// Gravity torques `g(q) = dV/dq`, the torques that hold the arm still, into and returning
/// [`Data::g`].
///
/// RNEA with `qd = qdd = 0`, specialised: no body rotates, so every spatial acceleration is the
/// pure linear `a_i = R_i^T a_p` (starting from `a_0 = -gravity`) and the body force is
/// `f_i = (m_i a_i, h_i × a_i)`.
///
/// # Panics
/// If `q.len() != model.nv()`.
pub fn gravity<'d>(model: &Model, data: &'d mut Data, q: &[f64]) -> &'d nalgebra::DVector<f64> {
    assert_eq!(q.len(), model.nv(), "q has the wrong length");
    data.a[0].linear = -model.gravity;
    for (k, j) in model.joints.iter().enumerate() {
        let i = k + 1;
        let x = j.transform(q[k]);
        data.li_m_i[i] = x;
        let a = rt_mul(&x.rotation, &data.a[j.parent].linear);
        data.a[i].linear = a;
        let y = &model.inertias[i];
        data.f[i] = Force {
            linear: a * y.mass,
            angular: y.first_moment.cross(&a),
        };
    }
    for (k, j) in model.joints.iter().enumerate().rev() {
        let i = k + 1;
        let fi = data.f[i];
        data.g[k] = j.project(&fi);
        let p = j.parent;
        if p > 0 {
            let x = &data.li_m_i[i];
            let lin = r_mul(&x.rotation, &fi.linear);
            let ang = r_mul(&x.rotation, &fi.angular) + x.translation.cross(&lin);
            data.f[p].linear += lin;
            data.f[p].angular += ang;
        }
    }
    &data.g
}
