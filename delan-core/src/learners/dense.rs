//! Blocked dense kernels over nalgebra: the GP's Cholesky factor and the inverse of a
//! triangular factor, arranged so that almost all flops run in nalgebra's gemm
//! (matrixmultiply) rather than in its column-by-column (memory-bound) loops.
use crate::error::Result;
use crate::learners::control::FitControl;
use nalgebra::{Cholesky, DMatrix};

/// Diagonal block size: small enough for its unblocked factor to stay in cache.
const BLOCK: usize = 64;

/// Lower Cholesky factor L of a symmetric positive-definite `a` (only its lower triangle is
/// read), A = L L^T, by right-looking blocks: O(n^3 / 3) flops, mostly in gemm. None if `a`
/// is not positive definite.
pub(crate) fn cholesky(a: DMatrix<f64>) -> Option<DMatrix<f64>> {
    cholesky_with(a, &FitControl::new()).ok().flatten()
}

/// [`cholesky`] that asks `control` before each block: `Err(Error::Cancelled)` once
/// cancelled (a 5,000-row factor takes seconds; one block, a fraction of one).
pub(crate) fn cholesky_with(
    mut a: DMatrix<f64>,
    control: &FitControl,
) -> Result<Option<DMatrix<f64>>> {
    let n = a.nrows();
    let mut k = 0;
    while k < n {
        control.check()?;
        let kb = BLOCK.min(n - k);
        let Some(l11) = Cholesky::new(a.view((k, k), (kb, kb)).clone_owned()) else {
            return Ok(None);
        };
        let l11 = l11.unpack();
        a.view_mut((k, k), (kb, kb)).copy_from(&l11);
        let m = n - k - kb;
        if m > 0 {
            // L21 = A21 L11^-T, i.e. L11 L21^T = A21^T.
            let mut l21t = a.view((k + kb, k), (m, kb)).transpose();
            if !l11.solve_lower_triangular_mut(&mut l21t) {
                return Ok(None);
            }
            let l21 = l21t.transpose();
            a.view_mut((k + kb, k), (m, kb)).copy_from(&l21);
            // A22 -= L21 L21^T (the full block: twice the flops of a syrk, still gemm speed).
            a.view_mut((k + kb, k + kb), (m, m))
                .gemm(-1.0, &l21, &l21t, 1.0);
        }
        k += kb;
    }
    a.fill_upper_triangle(0.0, 1);
    Ok(Some(a))
}

/// L^-1 of a lower-triangular `l` with a positive diagonal, by recursive halves:
/// inv([[A, 0], [B, C]]) = [[A^-1, 0], [-C^-1 B A^-1, C^-1]]; O(n^3 / 3) flops in gemm.
pub(crate) fn lower_inverse(l: &DMatrix<f64>) -> DMatrix<f64> {
    let n = l.nrows();
    if n <= BLOCK {
        let mut inv = DMatrix::<f64>::identity(n, n);
        // A positive diagonal makes the solve succeed.
        let _ = l.solve_lower_triangular_mut(&mut inv);
        return inv;
    }
    let h = n / 2;
    let ai = lower_inverse(&l.view((0, 0), (h, h)).clone_owned());
    let ci = lower_inverse(&l.view((h, h), (n - h, n - h)).clone_owned());
    let b = l.view((h, 0), (n - h, h));
    let bai = b * &ai;
    let lower_left = -(&ci * bai);
    let mut inv = DMatrix::<f64>::zeros(n, n);
    inv.view_mut((0, 0), (h, h)).copy_from(&ai);
    inv.view_mut((h, h), (n - h, n - h)).copy_from(&ci);
    inv.view_mut((h, 0), (n - h, h)).copy_from(&lower_left);
    inv
}

/// A^-1 = L^-T L^-1 from the lower Cholesky factor L of A.
pub(crate) fn inverse_from_cholesky(l: &DMatrix<f64>) -> DMatrix<f64> {
    let li = lower_inverse(l);
    // An explicit transpose: nalgebra's tr_mul runs column dot products, its `*` gemm.
    li.transpose() * &li
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd(n: usize) -> DMatrix<f64> {
        let b = DMatrix::<f64>::from_fn(n, n, |i, j| ((i * 7 + j * 13) % 17) as f64 / 17.0 - 0.4);
        &b * b.transpose() + DMatrix::<f64>::identity(n, n) * (n as f64 * 0.1)
    }

    /// Blocked factor and inverse against nalgebra's unblocked ones, across block edges.
    #[test]
    fn blocked_kernels_match_nalgebra() {
        for n in [1, 5, 64, 65, 130, 200] {
            let a = spd(n);
            let l = cholesky(a.clone()).unwrap();
            let reference = Cholesky::new(a.clone()).unwrap();
            assert!((&l - reference.l()).amax() < 1e-12, "n = {n}");
            let inv = inverse_from_cholesky(&l);
            let err = (&inv - reference.inverse()).amax();
            assert!(err < 1e-10 * inv.amax(), "n = {n}: inverse off by {err}");
        }
        let mut bad = spd(70);
        bad[(69, 69)] = -1.0;
        assert!(cholesky(bad).is_none());
    }
}
