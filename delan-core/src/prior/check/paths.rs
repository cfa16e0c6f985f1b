//! The checks of a model's other code paths: a checkpoint saved and reloaded through the
//! registry, and the real-time predictor's compiled scalar path against the candle model.
use super::*;

/// Removes a directory when dropped.
struct TempDir(std::path::PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// `save-reload`: a checkpoint reloaded through the registry gives the same configuration
/// and bit-identical weights and answers.
pub(super) fn check_save_reload(ctx: &Ctx<'_>, acc: &mut Acc) -> Result<()> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let dir = TempDir(std::env::temp_dir().join(format!(
        "delan-check-{}-{}-{}",
        ctx.name(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )));
    acc.note(
        Check::SaveReload,
        "checkpoint::save, checkpoint::load(registry): config, weights, tau, parts, H, V",
    );
    checkpoint::save(
        &dir.0,
        ctx.model,
        Default::default(),
        serde_json::Value::Null,
    )?;
    let back = checkpoint::load(&dir.0, ctx.registry)?.model;
    if back.config() != ctx.model.config() {
        acc.fail(
            Check::SaveReload,
            format!(
                "{}: reloaded configuration {:?} differs from {:?}",
                ctx.case,
                back.config(),
                ctx.model.config()
            ),
        );
    }
    // Max abs difference; 0 for identical bits (and +0 vs -0), infinite for a NaN.
    let abs = |a: &[f64], b: &[f64]| -> f64 {
        if a.len() != b.len() {
            return f64::INFINITY;
        }
        a.iter().zip(b).fold(0.0, |m, (x, y)| {
            let e = if x.to_bits() == y.to_bits() {
                0.0
            } else if x.is_nan() || y.is_nan() {
                f64::INFINITY
            } else {
                (x - y).abs()
            };
            m.max(e)
        })
    };
    let (w0, w1) = (ctx.model.params().snapshot()?, back.params().snapshot()?);
    for (name, t) in &w0 {
        let e = match w1.get(name) {
            Some(u) => abs(&host(t)?, &host(u)?),
            None => f64::INFINITY,
        };
        acc.measure(Check::SaveReload, e, || {
            format!("{}: weight '{name}' max abs difference", ctx.case)
        });
    }
    let d1 = back.as_delan().expect("a DeLaN reloads as one");
    let (q, qd, qdd) = (ctx.t(&ctx.q)?, ctx.t(&ctx.qd)?, ctx.t(&ctx.qdd)?);
    let (a, b) = (
        ctx.model.decompose(&q, &qd, &qdd)?,
        back.decompose(&q, &qd, &qdd)?,
    );
    let mut pairs = vec![
        ("torque", a.torque, b.torque),
        ("inertial", a.inertial, b.inertial),
        ("coriolis", a.coriolis, b.coriolis),
        ("gravity", a.gravity, b.gravity),
        (
            "mass matrix",
            ctx.delan.mass_matrix_at(&q, &qd)?,
            d1.mass_matrix_at(&q, &qd)?,
        ),
    ];
    for ((name, x), (_, y)) in a.non_conservative.into_iter().zip(b.non_conservative) {
        pairs.push((name, x, y));
    }
    if let (Some(x), Some(y)) = (ctx.delan.potential_energy(&q)?, d1.potential_energy(&q)?) {
        pairs.push(("V", x, y));
    }
    for (what, x, y) in pairs {
        let e = abs(&host(&y)?, &host(&x)?);
        acc.measure(Check::SaveReload, e, || {
            format!("{}: {what} max abs difference after reload", ctx.case)
        });
    }
    Ok(())
}

/// `compiled-f64` / `compiled-f32`: the real-time predictor against the candle model, at
/// every state: inverse, decompose, mass matrix, energies and forward dynamics.
pub(super) fn check_compiled<T: Real>(ctx: &Ctx<'_>, acc: &mut Acc, c: Check) -> Result<()> {
    let n = ctx.n;
    let mut p = Predictor::<T>::new(ctx.model)?;
    if !p.is_realtime() {
        acc.skip(
            c,
            &ctx.case,
            "no compiled path (Prior::compile returns None): the predictor evaluates the candle code, not real-time",
        );
        return Ok(());
    }
    acc.note(
        c,
        if c == Check::CompiledF64 {
            "Predictor inverse, decompose, mass_matrix, energy, forward vs the candle model"
        } else {
            "as compiled-f64; forward by its backward error (candle tau at the compiled qdd)"
        },
    );
    let (q, qd, qdd) = (ctx.t(&ctx.q)?, ctx.t(&ctx.qd)?, ctx.t(&ctx.qdd)?);
    let m = ctx.model;
    let dec = m.decompose(&q, &qd, &qdd)?;
    let tau = host(&m.inverse(&q, &qd, &qdd)?)?;
    let parts = dec
        .non_conservative
        .iter()
        .map(|(name, t)| Ok((*name, host(t)?)))
        .collect::<Result<Vec<_>>>()?;
    let (inertial, coriolis, gravity) = (
        host(&dec.inertial)?,
        host(&dec.coriolis)?,
        host(&dec.gravity)?,
    );
    let h0 = host(&ctx.delan.mass_matrix(&q)?)?;
    let kinetic = host(&ctx.delan.kinetic_energy(&q, &qd)?)?;
    let potential = ctx
        .delan
        .potential_energy(&q)?
        .map(|v| host(&v))
        .transpose()?;
    // Forward dynamics where the prior has it and H (+ lambda I) factors (a black-box
    // Lagrangian's need not be positive definite).
    let forward = if ctx.props.affine_in_qdd {
        ctx.delan.forward(&q, &qd, &m.inverse(&q, &qd, &qdd)?).ok()
    } else {
        None
    }
    .map(|f| host(&f))
    .transpose()?;
    if ctx.props.affine_in_qdd && forward.is_none() {
        acc.note(
            c,
            format!("{}: forward dynamics not compared: the candle model's refuses (H not positive definite)", ctx.case),
        );
    }
    let to_t = |v: &[f64]| -> Vec<T> { v.iter().map(|x| T::from_f64(*x)).collect() };
    let to_f = |v: &[T]| -> Vec<f64> { v.iter().map(|x| x.to_f64()).collect() };
    let mut comps = p.components();
    let mut out = vec![T::ZERO; n];
    let mut hh = vec![T::ZERO; n * n];
    let mut forward_qdd = Vec::new();
    for s in 0..ctx.states {
        let (qs, qds, qdds) = (
            to_t(ctx.row(&ctx.q, s, n)),
            to_t(ctx.row(&ctx.qd, s, n)),
            to_t(ctx.row(&ctx.qdd, s, n)),
        );
        let cmp = |acc: &mut Acc, what: &str, got: &[T], want: &[f64]| {
            acc.compare(c, &to_f(got), want, |i| {
                format!("{}: {what}[{i}] compiled vs candle", ctx.at(s))
            });
        };
        p.inverse(&qs, &qds, &qdds, &mut out)?;
        cmp(acc, "inverse", &out, ctx.row(&tau, s, n));
        p.decompose(&qs, &qds, &qdds, &mut comps)?;
        cmp(acc, "inertial", &comps.inertial, ctx.row(&inertial, s, n));
        cmp(acc, "coriolis", &comps.coriolis, ctx.row(&coriolis, s, n));
        cmp(acc, "gravity", &comps.gravity, ctx.row(&gravity, s, n));
        for (j, (name, v)) in parts.iter().enumerate() {
            cmp(acc, name, &comps.parts[j], ctx.row(v, s, n));
        }
        p.mass_matrix(&qs, &mut hh)?;
        cmp(acc, "mass matrix (qd = 0)", &hh, ctx.row(&h0, s, n * n));
        let (t, v) = p.energy(&qs, &qds)?;
        cmp(acc, "kinetic energy", &[t], &kinetic[s..s + 1]);
        match (v, &potential) {
            (Some(v), Some(want)) => cmp(acc, "potential energy", &[v], &want[s..s + 1]),
            (None, None) => {}
            (got, want) => acc.fail(
                c,
                format!(
                    "{}: potential energy compiled {:?}, candle {:?}",
                    ctx.at(s),
                    got.map(Real::to_f64),
                    want.as_ref().map(|w| w[s])
                ),
            ),
        }
        if let Some(f) = &forward {
            p.forward(&qs, &qds, &to_t(ctx.row(&tau, s, n)), &mut out)?;
            if c == Check::CompiledF64 {
                cmp(acc, "forward qdd", &out, ctx.row(f, s, n));
            } else {
                forward_qdd.extend(to_f(&out));
            }
        }
    }
    if !forward_qdd.is_empty() {
        // f32: qdd = H^-1 (...) amplifies the f32 rounding of H by its condition number
        // (1e3 and more at random weights), so compare the backward error instead: the
        // candle torque at the compiled qdd against the torque it was given, which forward
        // dynamics with (H + lambda I) meets up to lambda qdd.
        let lambda = ctx.props.forward_regularisation;
        let back: Vec<f64> = host(&m.inverse(&q, &qd, &ctx.t(&forward_qdd)?)?)?
            .iter()
            .zip(&forward_qdd)
            .map(|(t, a)| t + lambda * a)
            .collect();
        for s in 0..ctx.states {
            acc.compare(c, ctx.row(&back, s, n), ctx.row(&tau, s, n), |i| {
                format!(
                    "{}: forward: candle tau(q, qd, compiled qdd)[{i}] + lambda qdd vs the tau given",
                    ctx.at(s)
                )
            });
        }
    }
    Ok(())
}
