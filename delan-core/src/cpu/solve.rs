//! A differentiable batched solve with symmetric matrices, the one piece of linear algebra
//! that forward dynamics (qdd = H^-1 (tau - c - g)) and the Hamiltonian prior
//! (H = (H^-1)^-1) need inside the autograd graph; candle has no solve.
//!
//! ```text
//! forward:   A_s = L_s L_s^T (Cholesky) or P A_s = L U (LU, partial pivoting),
//!            X_s = A_s^-1 B_s                                        per sample s
//! backward:  dJ/dB_s = A_s^-T G_s = A_s^-1 G_s,   dJ/dA_s = -(dJ/dB_s) X_s^T   (G = dJ/dX)
//! ```
//!
//! The backward is that of a general solve, so it holds for any perturbation of A; A itself
//! must be symmetric (A^-T = A^-1), as every mass matrix is. Cholesky serves a matrix that is
//! positive definite by construction (and names the failing pivot if it is not); LU one that
//! need not be (a black-box Lagrangian's d2L/dqd2).
use crate::cpu::linalg::{cholesky, cholesky_solve, lu, lu_solve};
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, DType, Device, Layout, Shape, Tensor};

/// X = A^-1 B for A (batch, n, n) symmetric and B (batch, n, k).
#[derive(Clone, Copy)]
struct SpdSolve {
    /// What is being solved, for the error when A is not positive definite.
    what: &'static str,
    /// LU with partial pivoting instead of Cholesky (A need not be positive definite).
    pivoting: bool,
}

impl SpdSolve {
    /// Solves every sample in f64; an error names the first sample whose A is not positive
    /// definite.
    fn run(
        &self,
        a: &[f64],
        rhs: &[f64],
        (b, n, k): (usize, usize, usize),
    ) -> Result<Vec<f64>, String> {
        let mut l = vec![0.0; n * n];
        let mut perm = vec![0usize; n];
        let mut col = vec![0.0; n];
        let mut x = vec![0.0; b * n * k];
        for s in 0..b {
            let a_s = &a[s * n * n..(s + 1) * n * n];
            if self.pivoting {
                l.copy_from_slice(a_s);
                lu(&mut l, &mut perm, n)
            } else {
                cholesky(a_s, &mut l, n)
            }
            .map_err(|reason| format!("sample {s}: {reason}"))?;
            for c in 0..k {
                for i in 0..n {
                    col[i] = rhs[(s * n + i) * k + c];
                }
                if self.pivoting {
                    lu_solve(&l, &perm, &mut col, n);
                } else {
                    cholesky_solve(&l, &mut col, n);
                }
                for i in 0..n {
                    x[(s * n + i) * k + c] = col[i];
                }
            }
        }
        Ok(x)
    }

    fn dims(l1: &Layout, l2: &Layout) -> candle_core::Result<(usize, usize, usize)> {
        let (b, n, n2) = l1.shape().dims3()?;
        let (b2, n3, k) = l2.shape().dims3()?;
        if n != n2 || b != b2 || n != n3 {
            candle_core::bail!("spd solve: A {:?}, B {:?}", l1.shape(), l2.shape());
        }
        Ok((b, n, k))
    }
}

/// The contiguous values of a CPU storage as f64.
fn host(s: &CpuStorage, l: &Layout) -> candle_core::Result<Vec<f64>> {
    Ok(match s {
        CpuStorage::F64(_) => crate::cpu::ops::slice::<f64>(s, l, "spd solve")?.to_vec(),
        CpuStorage::F32(_) => crate::cpu::ops::slice::<f32>(s, l, "spd solve")?
            .iter()
            .map(|&v| v as f64)
            .collect(),
        other => candle_core::bail!("spd solve: dtype {:?}", other.dtype()),
    })
}

impl CustomOp2 for SpdSolve {
    fn name(&self) -> &'static str {
        "spd-solve"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let dims = Self::dims(l1, l2)?;
        let x = self
            .run(&host(s1, l1)?, &host(s2, l2)?, dims)
            .map_err(candle_core::Error::Msg)?;
        let out = match s1.dtype() {
            DType::F32 => CpuStorage::F32(x.into_iter().map(|v| v as f32).collect()),
            _ => CpuStorage::F64(x),
        };
        Ok((out, l2.shape().clone()))
    }

    fn bwd(
        &self,
        a: &Tensor,
        _b: &Tensor,
        x: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        // dJ/dB = A^-T G = A^-1 G (A symmetric): the same solve, itself differentiable.
        let gb = solve_tensor(a, &grad.contiguous()?, *self)?;
        let ga = gb.matmul(&x.t()?)?.neg()?;
        Ok((Some(ga), Some(gb)))
    }
}

/// The op on CPU tensors (moved there and back for another device).
fn solve_tensor(a: &Tensor, rhs: &Tensor, op: SpdSolve) -> candle_core::Result<Tensor> {
    let device = a.device().clone();
    if device.is_cpu() {
        return a.contiguous()?.apply_op2(&rhs.contiguous()?, op);
    }
    let (ac, bc) = (a.to_device(&Device::Cpu)?, rhs.to_device(&Device::Cpu)?);
    ac.contiguous()?
        .apply_op2(&bc.contiguous()?, op)?
        .to_device(&device)
}

fn solve(a: &Tensor, rhs: &Tensor, op: SpdSolve) -> crate::error::Result<Tensor> {
    if a.dim(1)? > 64 {
        return crate::error::config_err(format!("{}: more than 64 joints", op.what));
    }
    // A matrix that cannot be factorised is a numerical failure of the model at that state
    // (a rollout counts it as diverged), not a malformed call.
    let numerical = |e: candle_core::Error| match e {
        candle_core::Error::Msg(reason) => crate::Error::Numerical {
            what: op.what.to_string(),
            reason,
        },
        e => e.into(),
    };
    if rhs.rank() == 2 {
        let x = solve_tensor(a, &rhs.unsqueeze(2)?, op).map_err(numerical)?;
        return Ok(x.squeeze(2)?);
    }
    solve_tensor(a, rhs, op).map_err(numerical)
}

/// X = A^-1 B, differentiable in A and B, for A (batch, n, n) symmetric positive definite
/// and B (batch, n, k) or (batch, n) (then X is (batch, n)); one Cholesky factorisation per
/// sample, in f64 whatever the dtype. `what` names the solve in the error for an A that is
/// not positive definite (with the sample and pivot).
pub fn spd_solve(a: &Tensor, rhs: &Tensor, what: &'static str) -> crate::error::Result<Tensor> {
    solve(
        a,
        rhs,
        SpdSolve {
            what,
            pivoting: false,
        },
    )
}

/// [`spd_solve`] for a symmetric A that need not be positive definite (a black-box
/// Lagrangian's d2L/dqd2): LU with partial pivoting; an error only for a singular A.
pub fn symmetric_solve(
    a: &Tensor,
    rhs: &Tensor,
    what: &'static str,
) -> crate::error::Result<Tensor> {
    solve(
        a,
        rhs,
        SpdSolve {
            what,
            pivoting: true,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    /// A batch of symmetric positive definite matrices M M^T + n I from fixed values.
    fn spd(b: usize, n: usize) -> Vec<f64> {
        let m: Vec<f64> = (0..b * n * n)
            .map(|i| ((i as f64) * 0.77 + 0.3).sin())
            .collect();
        let mut a = vec![0.0; b * n * n];
        for s in 0..b {
            for i in 0..n {
                for j in 0..n {
                    let mut v = if i == j { n as f64 } else { 0.0 };
                    for k in 0..n {
                        v += m[(s * n + i) * n + k] * m[(s * n + j) * n + k];
                    }
                    a[(s * n + i) * n + j] = v;
                }
            }
        }
        a
    }

    /// A X = B to round-off, and the gradients of J = sum W * X with respect to A
    /// (symmetric perturbations, as a mass matrix has) and B match central differences:
    /// Cholesky on positive definite matrices, LU on indefinite ones.
    #[test]
    fn solve_and_its_gradients_match_central_differences() {
        for pivoting in [false, true] {
            solve_case(pivoting);
        }
    }

    fn solve_case(pivoting: bool) {
        let (b, n, k) = (3, 4, 2);
        let dev = Device::Cpu;
        let mut a = spd(b, n);
        if pivoting {
            // Shift the spectrum so that each matrix has negative eigenvalues.
            for s in 0..b {
                for i in 0..n {
                    a[(s * n + i) * n + i] -= n as f64 + 0.7;
                }
            }
        }
        let rhs: Vec<f64> = (0..b * n * k).map(|i| (i as f64 * 1.3).cos()).collect();
        let w: Vec<f64> = (0..b * n * k)
            .map(|i| (i as f64 * 0.41 + 1.0).sin())
            .collect();
        let wt = Tensor::from_vec(w.clone(), (b, n, k), &dev).unwrap();
        let av = Var::from_tensor(&Tensor::from_vec(a.clone(), (b, n, n), &dev).unwrap()).unwrap();
        let bv =
            Var::from_tensor(&Tensor::from_vec(rhs.clone(), (b, n, k), &dev).unwrap()).unwrap();
        let op = SpdSolve {
            what: "test",
            pivoting,
        };
        let x = solve(av.as_tensor(), bv.as_tensor(), op).unwrap();
        // Residual A X - B.
        let r = (av.as_tensor().matmul(&x).unwrap() - bv.as_tensor()).unwrap();
        let r: Vec<f64> = r.flatten_all().unwrap().to_vec1().unwrap();
        assert!(r.iter().all(|v| v.abs() < 1e-13), "{r:?}");
        let g = (&x * &wt).unwrap().sum_all().unwrap().backward().unwrap();
        let ga: Vec<f64> = g
            .get(&av)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let gb: Vec<f64> = g
            .get(&bv)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let j = |a: &[f64], rhs: &[f64]| -> f64 {
            let x = op.run(a, rhs, (b, n, k)).unwrap();
            x.iter().zip(&w).map(|(x, w)| x * w).sum()
        };
        let h = 1e-6;
        for s in 0..b {
            for i in 0..n {
                for jj in 0..=i {
                    // Perturb A_ij and A_ji together: the directional derivative along a
                    // symmetric perturbation is ga_ij + ga_ji (once on the diagonal).
                    let mut ap = a.clone();
                    let mut am = a.clone();
                    let mut entries = vec![(i, jj)];
                    if i != jj {
                        entries.push((jj, i));
                    }
                    for (p, q) in entries {
                        ap[(s * n + p) * n + q] += h;
                        am[(s * n + p) * n + q] -= h;
                    }
                    let fd = (j(&ap, &rhs) - j(&am, &rhs)) / (2.0 * h);
                    let an = if i == jj {
                        ga[(s * n + i) * n + i]
                    } else {
                        ga[(s * n + i) * n + jj] + ga[(s * n + jj) * n + i]
                    };
                    assert!(
                        (fd - an).abs() < 1e-7,
                        "dA[{s},{i},{jj}]: fd {fd} autograd {an}"
                    );
                }
            }
        }
        for p in 0..b * n * k {
            let mut bp = rhs.clone();
            let mut bm = rhs.clone();
            bp[p] += h;
            bm[p] -= h;
            let fd = (j(&a, &bp) - j(&a, &bm)) / (2.0 * h);
            assert!(
                (fd - gb[p]).abs() < 1e-7,
                "dB[{p}]: fd {fd} autograd {}",
                gb[p]
            );
        }
    }

    /// A matrix that is not positive definite is an error naming the solve and the sample.
    #[test]
    fn an_indefinite_matrix_is_an_error_naming_the_sample() {
        let dev = Device::Cpu;
        let mut a = spd(2, 2);
        a[4..8].copy_from_slice(&[1.0, 2.0, 2.0, 1.0]);
        let a = Tensor::from_vec(a, (2, 2, 2), &dev).unwrap();
        let rhs = Tensor::ones((2, 2), DType::F64, &dev).unwrap();
        let e = spd_solve(&a, &rhs, "forward dynamics")
            .unwrap_err()
            .to_string();
        assert!(e.contains("forward dynamics: sample 1"), "{e}");
        // The same indefinite matrix solves with pivoting: A x = 1 for A = [1 2; 2 1].
        let x = symmetric_solve(&a, &rhs, "forward dynamics").unwrap();
        let x: Vec<f64> = x.flatten_all().unwrap().to_vec1().unwrap();
        assert!(
            (x[2] - 1.0 / 3.0).abs() < 1e-15 && (x[3] - 1.0 / 3.0).abs() < 1e-15,
            "{x:?}"
        );
    }
}
