//! Forward dynamics by the articulated-body algorithm.
use crate::data::Data;
use crate::model::Model;
use crate::spatial::{Motion, Vec3};

/// Joint accelerations `qdd = M(q)^-1 (tau - c(q, qd) - g(q))` by Featherstone's
/// articulated-body algorithm (O(n), no matrix is formed or factorised), into and returning
/// [`Data::ddq`]. Friction is not included: pass `tau - tau_friction` (see
/// [`crate::friction`]).
///
/// 1. Forward: `v_i = iXp v_p + S_i qd_i`, `c_i = v_i × S_i qd_i`, `I^A_i = I_i`,
///    `p^A_i = v_i ×* I_i v_i`.
/// 2. Backward: `U_i = I^A_i S_i`, `D_i = S_i^T U_i`, `u_i = tau_i - S_i^T p^A_i`; the parent
///    receives `pX_i^* (I^A_i - U_i U_i^T / D_i) iX_p` and
///    `pX_i^* (p^A_i + I^a_i c_i + U_i u_i / D_i)`.
/// 3. Forward: `a'_i = iXp a_p + c_i` (with `a_0 = -gravity`), `qdd_i = (u_i - U_i^T a'_i) / D_i`,
///    `a_i = a'_i + S_i qdd_i`.
///
/// # Panics
/// If `q`, `qd` or `tau` has the wrong length.
pub fn aba<'d>(
    model: &Model,
    data: &'d mut Data,
    q: &[f64],
    qd: &[f64],
    tau: &[f64],
) -> &'d nalgebra::DVector<f64> {
    let n = model.nv();
    assert!(
        q.len() == n && qd.len() == n && tau.len() == n,
        "q, qd, tau must have length nv"
    );
    data.v[0] = Motion::zero();
    for (k, j) in model.joints.iter().enumerate() {
        let i = k + 1;
        let x = j.transform(q[k]);
        data.li_m_i[i] = x;
        let vp = data.v[j.parent];
        let v = j.add_motion(&x.act_inv_motion(&vp), qd[k]);
        data.v[i] = v;
        data.c[i] = j.cross(&v, qd[k]);
        let y = &model.inertias[i];
        data.ia[i] = (*y).into();
        data.f[i] = v.cross_force(&y.mul_motion(&v));
    }
    for (k, j) in model.joints.iter().enumerate().rev() {
        let i = k + 1;
        let u = j.articulated_s(&data.ia[i]);
        let d_inv = 1.0 / j.project(&u);
        let ut = tau[k] - j.project(&data.f[i]);
        data.u[i] = u;
        data.d_inv[i] = d_inv;
        data.u_tau[i] = ut;
        let p = j.parent;
        if p > 0 {
            let ia = data.ia[i].sub_rank_one(&u, d_inv);
            let mut pa = data.f[i].add(&ia.mul_motion(&data.c[i]));
            let s = ut * d_inv;
            pa.linear += u.linear * s;
            pa.angular += u.angular * s;
            let x = data.li_m_i[i];
            let iap = x.act_articulated(&ia);
            data.ia[p].add_assign(&iap);
            data.f[p] = data.f[p].add(&x.act_force(&pa));
        }
    }
    data.a[0] = Motion {
        linear: -model.gravity,
        angular: Vec3::zeros(),
    };
    for (k, j) in model.joints.iter().enumerate() {
        let i = k + 1;
        let ap = data.a[j.parent];
        let a = data.li_m_i[i].act_inv_motion(&ap).add(&data.c[i]);
        let u = &data.u[i];
        let qdd =
            (data.u_tau[i] - (u.linear.dot(&a.linear) + u.angular.dot(&a.angular))) * data.d_inv[i];
        data.ddq[k] = qdd;
        data.a[i] = j.add_motion(&a, qdd);
    }
    &data.ddq
}
