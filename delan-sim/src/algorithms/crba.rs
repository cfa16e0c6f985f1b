//! The joint-space mass matrix by the composite rigid-body algorithm.
use crate::data::Data;
use crate::model::Model;

/// Mass matrix `M(q)` (symmetric positive definite, `T = 1/2 qd^T M qd`) by the composite
/// rigid-body algorithm, into and returning [`Data::mass_matrix`] (both triangles filled).
///
/// Backward over bodies: the composite inertia `Y^c_i = I_i + sum_children cXi^* Y^c_c cXi^-1`;
/// `F = Y^c_i S_i`, `M_ii = S_i^T F`, and `F` is carried up the ancestors `j` of `i`,
/// `F <- pXj^* F`, giving `M_ji = M_ij = S_j^T F`.
///
/// # Panics
/// If `q.len() != model.nv()`.
pub fn crba<'d>(model: &Model, data: &'d mut Data, q: &[f64]) -> &'d nalgebra::DMatrix<f64> {
    assert_eq!(q.len(), model.nv(), "q has the wrong length");
    for (k, j) in model.joints.iter().enumerate() {
        let i = k + 1;
        data.li_m_i[i] = j.transform(q[k]);
        data.ycrb[i] = model.inertias[i];
    }
    // Entries between joints on different branches stay zero; clear them once per call.
    if has_branches(model) {
        data.mass_matrix.fill(0.0);
    }
    for (k, jk) in model.joints.iter().enumerate().rev() {
        let i = k + 1;
        let mut f = jk.inertia_s(&data.ycrb[i]);
        data.mass_matrix[(k, k)] = jk.project(&f);
        let mut b = i;
        while model.joints[b - 1].parent > 0 {
            f = data.li_m_i[b].act_force(&f);
            b = model.joints[b - 1].parent;
            let m = model.joints[b - 1].project(&f);
            data.mass_matrix[(b - 1, k)] = m;
            data.mass_matrix[(k, b - 1)] = m;
        }
        let p = jk.parent;
        if p > 0 {
            let y = data.li_m_i[i].act_inertia(&data.ycrb[i]);
            data.ycrb[p] = data.ycrb[p].add(&y);
        }
    }
    &data.mass_matrix
}

/// Whether any body is not the child of the previous one (then some `M` entries are zero).
#[inline(always)]
fn has_branches(model: &Model) -> bool {
    model.joints.iter().enumerate().any(|(k, j)| j.parent != k)
}
