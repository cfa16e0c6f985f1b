//! Recursive Newton-Euler inverse dynamics and its velocity-only specialisations.
use crate::data::Data;
use crate::model::Model;
use crate::spatial::{Motion, Vec3};

/// Which result vector of [`Data`] a pass writes.
#[derive(Clone, Copy)]
enum Out {
    Tau,
    Nle,
    Coriolis,
}

/// The shared RNEA sweep. `qdd = None` means zero accelerations; `gravity = false` drops the
/// base acceleration.
#[inline(always)]
fn sweep(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    qd: &[f64],
    qdd: Option<&[f64]>,
    gravity: bool,
    out: Out,
) {
    let n = model.nv();
    assert!(
        q.len() == n && qd.len() == n && qdd.is_none_or(|a| a.len() == n),
        "q, qd, qdd must have length nv"
    );
    data.v[0] = Motion::zero();
    // Gravity enters as a fictitious upward acceleration of the base (Featherstone's trick), so
    // every body's force includes its weight without a separate term.
    data.a[0] = Motion {
        linear: if gravity {
            -model.gravity
        } else {
            Vec3::zeros()
        },
        angular: Vec3::zeros(),
    };
    for (k, j) in model.joints.iter().enumerate() {
        let i = k + 1;
        let p = j.parent;
        let x = j.transform(q[k]);
        data.li_m_i[i] = x;
        let vp = data.v[p];
        let ap = data.a[p];
        let v = j.add_motion(&x.act_inv_motion(&vp), qd[k]);
        let mut a = x.act_inv_motion(&ap).add(&j.cross(&v, qd[k]));
        if let Some(qdd) = qdd {
            a = j.add_motion(&a, qdd[k]);
        }
        let y = &model.inertias[i];
        // f_i = I_i a_i + v_i x* I_i v_i
        data.f[i] = y.mul_motion(&a).add(&v.cross_force(&y.mul_motion(&v)));
        data.v[i] = v;
        data.a[i] = a;
    }
    let out = match out {
        Out::Tau => &mut data.tau,
        Out::Nle => &mut data.nle,
        Out::Coriolis => &mut data.coriolis,
    };
    for (k, j) in model.joints.iter().enumerate().rev() {
        let i = k + 1;
        let fi = data.f[i];
        out[k] = j.project(&fi);
        let p = j.parent;
        if p > 0 {
            data.f[p] = data.f[p].add(&data.li_m_i[i].act_force(&fi));
        }
    }
}

/// Inverse dynamics by the recursive Newton-Euler algorithm:
/// `tau = M(q) qdd + c(q, qd) + g(q)`, into and returning [`Data::tau`].
///
/// Forward sweep `v_i = iXp v_p + S_i qd_i`, `a_i = iXp a_p + S_i qdd_i + v_i × S_i qd_i`
/// (with `a_0 = -gravity`), `f_i = I_i a_i + v_i ×* I_i v_i`; backward sweep
/// `tau_i = S_i^T f_i`, `f_p += pXi^* f_i`. Friction is not included (see [`crate::friction`]).
///
/// # Panics
/// If `q`, `qd` or `qdd` has the wrong length.
pub fn rnea<'d>(
    model: &Model,
    data: &'d mut Data,
    q: &[f64],
    qd: &[f64],
    qdd: &[f64],
) -> &'d nalgebra::DVector<f64> {
    sweep(model, data, q, qd, Some(qdd), true, Out::Tau);
    &data.tau
}

/// Nonlinear effects `nle(q, qd) = c(q, qd) + g(q)` (RNEA with `qdd = 0`), into and returning
/// [`Data::nle`].
///
/// # Panics
/// If `q` or `qd` has the wrong length.
pub fn nonlinear_effects<'d>(
    model: &Model,
    data: &'d mut Data,
    q: &[f64],
    qd: &[f64],
) -> &'d nalgebra::DVector<f64> {
    sweep(model, data, q, qd, None, true, Out::Nle);
    &data.nle
}

/// Coriolis and centrifugal torques `c(q, qd) = C(q, qd) qd` (RNEA with `qdd = 0` and no
/// gravity), into and returning [`Data::coriolis`].
///
/// # Panics
/// If `q` or `qd` has the wrong length.
pub fn coriolis<'d>(
    model: &Model,
    data: &'d mut Data,
    q: &[f64],
    qd: &[f64],
) -> &'d nalgebra::DVector<f64> {
    sweep(model, data, q, qd, None, false, Out::Coriolis);
    &data.coriolis
}
