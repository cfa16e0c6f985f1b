//! The checks against independent references and the consistency of the decomposition:
//! the mass matrix, the Euler-Lagrange terms by finite differences of H(q) and V(q), the
//! decomposition, and the weight gradients by finite differences of the loss.
use super::*;

/// `mass-symmetric` and `mass-pd` at (q, qd).
pub(super) fn check_mass(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    let h = ctx.mass(&ctx.q, &ctx.qd)?;
    let claimed = ctx.props.mass_matrix_pd;
    acc.note(Check::MassSymmetric, "H(q, qd) vs its transpose");
    let mut smallest = f64::INFINITY;
    for s in 0..ctx.states {
        let m = ctx.row(&h, s, n * n);
        let t: Vec<f64> = (0..n * n).map(|e| m[(e % n) * n + e / n]).collect();
        acc.compare(Check::MassSymmetric, m, &t, |e| {
            format!(
                "{}: H[{}][{}] vs H[{}][{}]",
                ctx.at(s),
                e / n,
                e % n,
                e % n,
                e / n
            )
        });
        let eig = nalgebra::DMatrix::from_row_slice(n, n, m)
            .symmetric_eigen()
            .eigenvalues
            .min();
        smallest = smallest.min(eig);
        if !claimed {
            continue;
        }
        let mut l = vec![0.0; n * n];
        match crate::cpu::linalg::cholesky(m, &mut l, n) {
            Ok(()) => acc.measure(Check::MassPositiveDefinite, eig, || {
                format!("{}: smallest eigenvalue of H", ctx.at(s))
            }),
            Err(e) => acc.fail(
                Check::MassPositiveDefinite,
                format!("{}: Cholesky of H = {}: {e}", ctx.at(s), fmt_vec(m)),
            ),
        }
    }
    if claimed {
        acc.note(
            Check::MassPositiveDefinite,
            "Cholesky of H(q, qd) and its smallest eigenvalue",
        );
    } else {
        acc.skip(
            Check::MassPositiveDefinite,
            &ctx.case,
            format!(
                "not claimed (Properties::mass_matrix_pd false; smallest eigenvalue seen {smallest:.3e})"
            ),
        );
    }
    Ok(())
}

/// `inertia-fd`: d tau / d qdd = H(q, qd).
pub(super) fn check_inertia(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    // Exact for a torque affine in qdd whatever the step; a unit step keeps rounding small.
    let step = 1.0;
    let (q, qd, qdd) = (
        repeat(&ctx.q, n, 2 * n),
        repeat(&ctx.qd, n, 2 * n),
        bump(&ctx.qdd, n, step),
    );
    let tau = if ctx.props.affine_in_qdd {
        acc.note(
            Check::Inertia,
            "d tau/d qdd (central differences) vs mass_matrix_at(q, qd)",
        );
        host(
            &ctx.model
                .inverse(&ctx.t(&q)?, &ctx.t(&qd)?, &ctx.t(&qdd)?)?,
        )?
    } else {
        acc.note(
            Check::Inertia,
            "not affine in qdd: d(H qdd + c + g)/d qdd vs mass_matrix_at(q, qd)",
        );
        ctx.conservative(&q, &qd, &qdd)?
    };
    let d = central(&tau, n, n, step); // [s][k][i] = d tau_i / d qdd_k
    let h = ctx.mass(&ctx.q, &ctx.qd)?;
    for s in 0..ctx.states {
        let m = ctx.row(&h, s, n * n);
        // [k][i] = H[i][k]
        let want: Vec<f64> = (0..n * n).map(|e| m[(e % n) * n + e / n]).collect();
        acc.compare(Check::Inertia, ctx.row(&d, s, n * n), &want, |e| {
            format!(
                "{}: d tau[{}]/d qdd[{}] vs H[{}][{}]",
                ctx.at(s),
                e % n,
                e / n,
                e % n,
                e / n
            )
        });
    }
    Ok(())
}

/// `coriolis-fd`: c = dH/dt qd - 1/2 d/dq (qd^T H qd) with H(q) differenced.
pub(super) fn check_coriolis(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    if !ctx.props.structural_decomposition {
        acc.skip(
            Check::Coriolis,
            &ctx.case,
            "no structural decomposition (its c is not the physical one); see velocity-jacobian-fd",
        );
        return Ok(());
    }
    let h = ctx.mass(&ctx.q, &ctx.qd)?;
    let h0 = ctx.mass(&ctx.q, &ctx.zeros(ctx.states))?;
    let (dep, _) = compare(&h, &h0);
    if dep > 1e-12 {
        acc.skip(
            Check::Coriolis,
            &ctx.case,
            format!("H depends on qd ({dep:.1e}): c is not determined by H(q)"),
        );
        return Ok(());
    }
    acc.note(
        Check::Coriolis,
        "c vs dH/dt qd - 1/2 d/dq(qd^T H qd), dH/dq by central differences of H(q)",
    );
    let dh = ctx.mass_derivative(&ctx.zeros(ctx.states))?; // [s][k][i n + j]
    let c = host(
        &ctx.delan
            .forces(&ctx.t(&ctx.q)?, &ctx.t(&ctx.qd)?, &ctx.t(&ctx.qdd)?)?
            .coriolis,
    )?;
    for s in 0..ctx.states {
        let qd = ctx.row(&ctx.qd, s, n);
        let dhs = ctx.row(&dh, s, n * n * n);
        let want: Vec<f64> = (0..n)
            .map(|i| {
                let mut v = 0.0;
                for k in 0..n {
                    for j in 0..n {
                        v += qd[k] * dhs[k * n * n + i * n + j] * qd[j];
                        v -= 0.5 * qd[k] * dhs[i * n * n + k * n + j] * qd[j];
                    }
                }
                v
            })
            .collect();
        acc.compare(Check::Coriolis, ctx.row(&c, s, n), &want, |i| {
            format!("{}: c[{i}] vs Euler-Lagrange of H(q)", ctx.at(s))
        });
    }
    Ok(())
}

/// `velocity-jacobian-fd`: for tau(q, qd, 0) = d/dt dL/dqd - dL/dq of any L(q, qd) with
/// H = d2L/dqd2, the symmetric part of d tau / d qd is sum_k qd_k dH/dq_k (the antisymmetric
/// part holds the gyroscopic terms). Checked on the conservative part H qdd + c + g.
pub(super) fn check_velocity_jacobian(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    acc.note(
        Check::VelocityJacobian,
        "sym(d(c + g)/d qd) vs sum_k qd_k dH/dq_k, both by central differences",
    );
    let rows = 2 * n * ctx.states;
    let tau = ctx.conservative(
        &repeat(&ctx.q, n, 2 * n),
        &bump(&ctx.qd, n, FD_STEP),
        &ctx.zeros(rows),
    )?;
    let j = central(&tau, n, n, FD_STEP); // [s][k][i] = d tau_i / d qd_k
    let dh = ctx.mass_derivative(&ctx.qd)?;
    for s in 0..ctx.states {
        let qd = ctx.row(&ctx.qd, s, n);
        let js = ctx.row(&j, s, n * n);
        let dhs = ctx.row(&dh, s, n * n * n);
        let sym: Vec<f64> = (0..n * n)
            .map(|e| {
                let (i, k) = (e / n, e % n);
                0.5 * (js[k * n + i] + js[i * n + k])
            })
            .collect();
        let hdot: Vec<f64> = (0..n * n)
            .map(|e| (0..n).map(|k| qd[k] * dhs[k * n * n + e]).sum())
            .collect();
        acc.compare(Check::VelocityJacobian, &sym, &hdot, |e| {
            format!(
                "{}: sym(d tau/d qd)[{}][{}] vs dH/dt",
                ctx.at(s),
                e / n,
                e % n
            )
        });
    }
    Ok(())
}

/// `gravity-fd`: g = dV/dq where the prior has a potential; for a black-box Lagrangian
/// (no structural decomposition) g(q) = tau(q, 0, 0) = -dL/dq(q, 0) is a gradient, so its
/// Jacobian is symmetric.
pub(super) fn check_gravity(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    let rows = 2 * n * ctx.states;
    let qb = bump(&ctx.q, n, FD_STEP);
    let dec = ctx
        .model
        .decompose(&ctx.t(&ctx.q)?, &ctx.t(&ctx.qd)?, &ctx.t(&ctx.qdd)?)?;
    if let Some(v) = ctx.delan.potential_energy(&ctx.t(&qb)?)? {
        acc.note(Check::Gravity, "g vs dV/dq, central differences of V(q)");
        let dv = central(&host(&v)?, n, 1, FD_STEP);
        let g = host(&dec.gravity)?;
        for s in 0..ctx.states {
            acc.compare(Check::Gravity, ctx.row(&g, s, n), ctx.row(&dv, s, n), |i| {
                format!("{}: g[{i}] vs dV/dq[{i}]", ctx.at(s))
            });
        }
    } else if !ctx.props.structural_decomposition {
        acc.note(
            Check::Gravity,
            "no V(q): dg/dq symmetric (g = tau(q,0,0) = -dL/dq(q,0) is a gradient)",
        );
        let z = ctx.zeros(rows);
        let g = host(&ctx.model.inverse(&ctx.t(&qb)?, &ctx.t(&z)?, &ctx.t(&z)?)?)?;
        let j = central(&g, n, n, FD_STEP); // [s][k][i] = dg_i / dq_k
        for s in 0..ctx.states {
            let js = ctx.row(&j, s, n * n);
            let t: Vec<f64> = (0..n * n).map(|e| js[(e % n) * n + e / n]).collect();
            acc.compare(Check::Gravity, js, &t, |e| {
                format!(
                    "{}: dg[{}]/dq[{}] vs dg[{}]/dq[{}]",
                    ctx.at(s),
                    e % n,
                    e / n,
                    e / n,
                    e % n
                )
            });
        }
    } else {
        acc.skip(
            Check::Gravity,
            &ctx.case,
            "no potential energy V(q): the gravity term has no independent reference",
        );
    }
    Ok(())
}

/// `decomposition`: the parts sum to the torque and carry the prior's names.
pub(super) fn check_decomposition(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    let (q, qd, qdd) = (ctx.t(&ctx.q)?, ctx.t(&ctx.qd)?, ctx.t(&ctx.qdd)?);
    let dec = ctx.model.decompose(&q, &qd, &qdd)?;
    let tau = host(&ctx.model.inverse(&q, &qd, &qdd)?)?;
    let names: Vec<&str> = dec.non_conservative.iter().map(|(n, _)| *n).collect();
    let want_names = ctx.delan.prior().non_conservative();
    if names != want_names {
        acc.fail(
            Check::Decomposition,
            format!(
                "{}: non-conservative parts {names:?}, the prior declares {want_names:?}",
                ctx.case
            ),
        );
    }
    let torque = host(&dec.torque)?;
    let (inertial, coriolis, gravity) = (
        host(&dec.inertial)?,
        host(&dec.coriolis)?,
        host(&dec.gravity)?,
    );
    let parts = dec
        .non_conservative
        .iter()
        .map(|(_, t)| host(t))
        .collect::<Result<Vec<_>>>()?;
    for s in 0..ctx.states {
        acc.compare(
            Check::Decomposition,
            ctx.row(&torque, s, n),
            ctx.row(&tau, s, n),
            |i| format!("{}: decompose().torque[{i}] vs inverse", ctx.at(s)),
        );
    }
    if !ctx.props.structural_decomposition {
        acc.note(
            Check::Decomposition,
            "three-evaluation decomposition (sums to the torque only where H does not depend on qd): torque and part names",
        );
        return Ok(());
    }
    acc.note(
        Check::Decomposition,
        "H qdd + c + g + tau_nc vs inverse; g, c, H qdd vs three evaluations of H qdd + c + g",
    );
    let sum: Vec<f64> = (0..tau.len())
        .map(|i| {
            let nc: f64 = parts.iter().map(|p| p[i]).sum();
            inertial[i] + coriolis[i] + gravity[i] + nc
        })
        .collect();
    // The public code's definition on the conservative part: g = f(q,0,0),
    // c = f(q,qd,0) - g, H qdd = f(q,0,qdd) - g.
    let z = ctx.zeros(ctx.states);
    let g3 = ctx.conservative(&ctx.q, &z, &z)?;
    let c3 = ctx.conservative(&ctx.q, &ctx.qd, &z)?;
    let m3 = ctx.conservative(&ctx.q, &z, &ctx.qdd)?;
    let c3: Vec<f64> = c3.iter().zip(&g3).map(|(a, b)| a - b).collect();
    let m3: Vec<f64> = m3.iter().zip(&g3).map(|(a, b)| a - b).collect();
    for s in 0..ctx.states {
        for (what, got, want) in [
            ("H qdd + c + g + tau_nc vs inverse", &sum, &tau),
            ("g vs f(q, 0, 0)", &gravity, &g3),
            ("c vs f(q, qd, 0) - g", &coriolis, &c3),
            ("H qdd vs f(q, 0, qdd) - g", &inertial, &m3),
        ] {
            acc.compare(
                Check::Decomposition,
                ctx.row(got, s, n),
                ctx.row(want, s, n),
                |i| format!("{}: {what}, joint {i}", ctx.at(s)),
            );
        }
    }
    Ok(())
}

/// `weight-gradients-fd`: the training loss's autograd gradient against central
/// differences, for up to three entries of every parameter. The weights are restored
/// exactly afterwards.
pub(super) fn check_weight_gradients(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    let n = ctx.n;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (q, qd, qdd) = (ctx.t(&ctx.q)?, ctx.t(&ctx.qd)?, ctx.t(&ctx.qdd)?);
    // Targets within +-1 of the model's own torque: a loss of order one, so rounding in its
    // differences (eps |loss| / h) stays far below the tolerance whatever the torques' scale.
    let tau = host(&ctx.model.inverse(&q, &qd, &qdd)?)?;
    let target: Vec<f64> = tau.iter().map(|t| t + rng.gen_range(-1.0..=1.0)).collect();
    let batch = [q, qd, qdd, ctx.t(&target)?];
    let inv_var: Vec<f64> = (0..n).map(|j| [1.0, 0.5, 2.0][j % 3]).collect();
    // With a forward model the combined loss: its forward term differentiates through the
    // solve of forward dynamics (or the Hamiltonian prior's H^-1).
    let fit = if ctx.model.has_forward() {
        Fit::Combined
    } else {
        Fit::Inverse
    };
    let inv_var = Tensor::from_vec(inv_var, (1, n), &ctx.device)?;
    // The forward term weighted by 1 / mean_b r_j^2 of its own residual r = qdd_hat - qdd
    // at these weights, so that it too is of order one (H^-1 of a +-1 torque error can be
    // large where H is small).
    let inv_var_qdd = match fit {
        Fit::Combined => {
            let r = (ctx.model.forward(&batch[0], &batch[1], &batch[3])? - &batch[2])?;
            let ms = host(&r.sqr()?.mean(0)?)?;
            Tensor::from_vec(
                ms.iter().map(|v| 1.0 / v.max(1e-300)).collect::<Vec<_>>(),
                (1, n),
                &ctx.device,
            )?
        }
        _ => inv_var.clone(),
    };
    let objective = Objective {
        loss: LossKind::Normalized,
        inv_var_qdd,
        inv_var,
        power_weight: 0.3,
        fit,
    };
    acc.note(
        Check::WeightGradients,
        match fit {
            Fit::Combined => "backward() of the normalised combined (inverse + forward) loss with the power term vs central differences, 3 entries per parameter",
            _ => "backward() of the normalised loss with the power term vs central differences, 3 entries per parameter",
        },
    );
    let loss =
        || -> Result<f64> { Ok(batch_loss(ctx.model, &batch, &objective)?.to_scalar::<f64>()?) };
    let grads = batch_loss(ctx.model, &batch, &objective)?.backward()?;
    for (name, var) in ctx.model.params().vars() {
        let base = host(var.as_tensor())?;
        let Some(g) = grads.get(var.as_tensor()) else {
            acc.fail(
                Check::WeightGradients,
                format!(
                    "{}: parameter '{name}' receives no gradient (the trainer refuses it)",
                    ctx.case
                ),
            );
            continue;
        };
        let g = host(g)?;
        let set = |w: &[f64]| -> Result<()> {
            Ok(var.set(&Tensor::from_slice(w, var.shape(), &ctx.device)?)?)
        };
        let mut w = base.clone();
        for idx in (0..base.len()).step_by((base.len() / 3).max(1)).take(3) {
            w[idx] = base[idx] + WEIGHT_STEP;
            set(&w)?;
            let lp = loss();
            w[idx] = base[idx] - WEIGHT_STEP;
            set(&w)?;
            let lm = loss();
            w[idx] = base[idx];
            set(&w)?;
            let fd = (lp? - lm?) / (2.0 * WEIGHT_STEP);
            let e = (fd - g[idx]).abs() / (1.0 + fd.abs());
            acc.measure(Check::WeightGradients, e, || {
                format!(
                    "{}: d loss/d {name}[{idx}]: backward {:.9e} vs central differences {fd:.9e}",
                    ctx.case, g[idx]
                )
            });
        }
    }
    Ok(())
}
