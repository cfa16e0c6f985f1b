//! Forward kinematics: body and frame placements, body velocities.
use crate::data::Data;
use crate::model::Model;
use crate::spatial::{Motion, Se3};

/// Body placements `oMi = oMparent * parentMi(q_i)` for every body, into
/// [`Data::body_placements`].
///
/// # Panics
/// If `q.len() != model.nv()`.
pub fn forward_kinematics(model: &Model, data: &mut Data, q: &[f64]) {
    assert_eq!(q.len(), model.nv(), "q has the wrong length");
    data.o_m_i[0] = Se3::identity();
    for (k, j) in model.joints.iter().enumerate() {
        let i = k + 1;
        let x = j.transform(q[k]);
        data.li_m_i[i] = x;
        data.o_m_i[i] = data.o_m_i[j.parent].compose(&x);
    }
}

/// Body placements as [`forward_kinematics`] and body spatial velocities in body frames,
/// `v_i = iXparent v_parent + S_i qd_i`.
///
/// # Panics
/// If `q` or `qd` has the wrong length.
pub fn forward_kinematics_velocity(model: &Model, data: &mut Data, q: &[f64], qd: &[f64]) {
    assert_eq!(qd.len(), model.nv(), "qd has the wrong length");
    forward_kinematics(model, data, q);
    data.v[0] = Motion::zero();
    for (k, j) in model.joints.iter().enumerate() {
        let i = k + 1;
        let vp = data.v[j.parent];
        data.v[i] = j.add_motion(&data.li_m_i[i].act_inv_motion(&vp), qd[k]);
    }
}

/// Frame placements `oMf = oMbody * bodyMf` for every named frame, from the body placements
/// of the last [`forward_kinematics`], into [`Data::frame_placement`].
pub fn update_frame_placements(model: &Model, data: &mut Data) {
    for (f, frame) in model.frames.iter().enumerate() {
        data.o_m_f[f] = data.o_m_i[frame.body].compose(&frame.placement);
    }
}

/// Forward kinematics then the placement of one named frame (`None` if no frame has that
/// name). Convenience for drawing task-space paths; loops should use frame indices.
pub fn frame_placement(model: &Model, data: &mut Data, q: &[f64], name: &str) -> Option<Se3> {
    let f = model.frame_index(name)?;
    forward_kinematics(model, data, q);
    let frame = &model.frames[f];
    let x = data.o_m_i[frame.body].compose(&frame.placement);
    data.o_m_f[f] = x;
    Some(x)
}
