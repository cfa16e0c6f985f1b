//! Small dense kernels on row-major slices, shared by the candle model's forward dynamics
//! and the real-time predictor (no allocation).

/// Cholesky factor of a symmetric positive definite `a` (n x n): a = l l^T, l lower
/// triangular, written into `l`. Errors if `a` is not positive definite.
pub fn cholesky(a: &[f64], l: &mut [f64], n: usize) -> Result<(), String> {
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s.is_nan() || s <= 0.0 {
                    return Err(format!(
                        "mass matrix is not positive definite (pivot {i}: {s})"
                    ));
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
        for j in i + 1..n {
            l[i * n + j] = 0.0;
        }
    }
    Ok(())
}

/// Solves l l^T x = b in place (`x` holds b on entry): forward then backward substitution.
pub fn cholesky_solve(l: &[f64], x: &mut [f64], n: usize) {
    for i in 0..n {
        let mut s = x[i];
        for k in 0..i {
            s -= l[i * n + k] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = x[i];
        for k in i + 1..n {
            s -= l[k * n + i] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
}

/// LU factorisation with partial pivoting in place: `a` becomes L (unit diagonal, below)
/// and U (on and above), `perm[i]` the row of A in row i. An error for a singular matrix.
pub fn lu(a: &mut [f64], perm: &mut [usize], n: usize) -> Result<(), String> {
    for (i, p) in perm.iter_mut().enumerate() {
        *p = i;
    }
    for c in 0..n {
        let p = (c..n)
            .max_by(|&i, &j| a[i * n + c].abs().total_cmp(&a[j * n + c].abs()))
            .expect("a non-empty range");
        let pivot = a[p * n + c];
        if pivot.is_nan() || pivot == 0.0 {
            return Err(format!("matrix is singular (column {c}: pivot {pivot})"));
        }
        if p != c {
            for j in 0..n {
                a.swap(c * n + j, p * n + j);
            }
            perm.swap(c, p);
        }
        for r in c + 1..n {
            let f = a[r * n + c] / a[c * n + c];
            a[r * n + c] = f;
            for j in c + 1..n {
                a[r * n + j] -= f * a[c * n + j];
            }
        }
    }
    Ok(())
}

/// Solves A x = b with the factors of [`lu`] in place (`x` holds b on entry); n <= 64
/// (no allocation).
pub fn lu_solve(lu: &[f64], perm: &[usize], x: &mut [f64], n: usize) {
    let b: [f64; 64] = std::array::from_fn(|i| if i < n { x[perm[i]] } else { 0.0 });
    x[..n].copy_from_slice(&b[..n]);
    for i in 0..n {
        for k in 0..i {
            x[i] -= lu[i * n + k] * x[k];
        }
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            x[i] -= lu[i * n + k] * x[k];
        }
        x[i] /= lu[i * n + i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_spd_system() {
        let a = [4.0, 2.0, 0.6, 2.0, 5.0, 1.0, 0.6, 1.0, 3.0];
        let mut l = [0.0; 9];
        cholesky(&a, &mut l, 3).unwrap();
        let x_true = [0.3, -1.2, 2.0];
        let mut x = [0.0; 3];
        for i in 0..3 {
            x[i] = (0..3).map(|j| a[i * 3 + j] * x_true[j]).sum();
        }
        cholesky_solve(&l, &mut x, 3);
        for i in 0..3 {
            assert!((x[i] - x_true[i]).abs() < 1e-14);
        }
        assert!(cholesky(&[1.0, 2.0, 2.0, 1.0], &mut [0.0; 4], 2).is_err());
    }
}
