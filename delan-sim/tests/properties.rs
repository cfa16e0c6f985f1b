//! Internal identities of rigid-body dynamics on random states, for every bundled robot and a
//! branched tree with prismatic, continuous and general-axis joints.
mod common;

use delan_sim::{
    aba, coriolis, crba, gravity, kinetic_energy, nonlinear_effects, potential_energy, rnea,
    total_energy, Data, Model, Simulator, SimulatorConfig,
};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

/// A random state `(q, qd, qdd)` for a model with `n` joints, scaled to `[-1, 1]^3n`.
fn state(n: usize) -> impl Strategy<Value = (Vec<f64>, Vec<f64>, Vec<f64>)> {
    (
        proptest::collection::vec(-1.0..1.0f64, n),
        proptest::collection::vec(-1.0..1.0f64, n),
        proptest::collection::vec(-1.0..1.0f64, n),
    )
}

/// Positions inside the joint limits (a third of the way in from either side of `[-pi, pi]`
/// for continuous joints), velocities in `[-2, 2]`, accelerations in `[-5, 5]`.
fn scale(model: &Model, u: &[f64], v: &[f64], w: &[f64]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let q = model
        .joints()
        .iter()
        .zip(u)
        .map(|(j, &x)| {
            let (lo, hi) = if j.lower.is_finite() && j.upper > j.lower {
                (j.lower, j.upper)
            } else {
                (-std::f64::consts::PI, std::f64::consts::PI)
            };
            0.5 * (lo + hi) + 0.5 * (hi - lo) * x
        })
        .collect();
    (
        q,
        v.iter().map(|x| 2.0 * x).collect(),
        w.iter().map(|x| 5.0 * x).collect(),
    )
}

fn for_all_models(cases: u32, check: impl Fn(&str, &Model, &mut Data, &[f64], &[f64], &[f64])) {
    for (name, model) in common::all_models() {
        let data = std::cell::RefCell::new(Data::new(&model));
        let mut runner = TestRunner::new(Config {
            cases,
            ..Config::default()
        });
        runner
            .run(&state(model.nv()), |(u, v, w)| {
                let (q, qd, qdd) = scale(&model, &u, &v, &w);
                check(name, &model, &mut data.borrow_mut(), &q, &qd, &qdd);
                Ok(())
            })
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

fn assert_close(name: &str, what: &str, got: &DVector<f64>, want: &DVector<f64>, tol: f64) {
    let scale = want.amax().max(1.0);
    let err = (got - want).amax();
    assert!(
        err <= tol * scale,
        "{name}: {what}: error {err:e} (scale {scale:e})\n got {got}\nwant {want}"
    );
}

#[test]
fn mass_matrix_is_symmetric_positive_definite() {
    for_all_models(48, |name, model, data, q, qd, _| {
        let m = crba(model, data, q).clone();
        assert!(
            (&m - m.transpose()).amax() <= 1e-14 * m.amax(),
            "{name}: M not symmetric"
        );
        let eig = m.clone().symmetric_eigenvalues();
        assert!(eig.min() > 0.0, "{name}: M not positive definite: {eig}");
        assert!(m.clone().cholesky().is_some(), "{name}: no Cholesky factor");
        // The mass matrix is the Hessian of the kinetic energy: T = 1/2 qd^T M qd.
        let v = DVector::from_column_slice(qd);
        let t = kinetic_energy(model, data, q, qd);
        let tm = 0.5 * v.dot(&(&m * &v));
        assert!(
            (t - tm).abs() <= 1e-12 * tm.abs().max(1.0),
            "{name}: T {t} vs {tm}"
        );
    });
}

#[test]
fn rnea_equals_mass_matrix_times_qdd_plus_nle() {
    for_all_models(48, |name, model, data, q, qd, qdd| {
        let tau = rnea(model, data, q, qd, qdd).clone();
        let m: DMatrix<f64> = crba(model, data, q).clone();
        let nle = nonlinear_effects(model, data, q, qd).clone();
        let c = coriolis(model, data, q, qd).clone();
        let g = gravity(model, data, q).clone();
        let a = DVector::from_column_slice(qdd);
        assert_close(name, "M qdd + nle", &(&m * &a + &nle), &tau, 1e-12);
        assert_close(name, "c + g", &(&c + &g), &nle, 1e-12);
    });
}

#[test]
fn aba_inverts_rnea() {
    for_all_models(48, |name, model, data, q, qd, qdd| {
        let tau = rnea(model, data, q, qd, qdd).clone();
        let back = aba(model, data, q, qd, tau.as_slice()).clone();
        assert_close(
            name,
            "ABA(RNEA(qdd))",
            &back,
            &DVector::from_column_slice(qdd),
            1e-10,
        );
    });
}

#[test]
fn energy_rate_equals_power() {
    // dE/dt along the motion, by central differences on the straight path
    // (q ± h qd, qd ± h qdd), must equal the power of the applied torques qd . tau.
    let h = 1e-5;
    for_all_models(32, |name, model, data, q, qd, qdd| {
        let tau = rnea(model, data, q, qd, qdd).clone();
        let shifted = |s: f64| -> (Vec<f64>, Vec<f64>) {
            (
                q.iter().zip(qd).map(|(a, b)| a + s * b).collect(),
                qd.iter().zip(qdd).map(|(a, b)| a + s * b).collect(),
            )
        };
        let (qp, vp) = shifted(h);
        let (qm, vm) = shifted(-h);
        let de =
            (total_energy(model, data, &qp, &vp) - total_energy(model, data, &qm, &vm)) / (2.0 * h);
        let power: f64 = qd.iter().zip(tau.iter()).map(|(a, b)| a * b).sum();
        let scale: f64 = 1.0
            + qd.iter()
                .zip(tau.iter())
                .map(|(a, b)| (a * b).abs())
                .sum::<f64>();
        assert!(
            (de - power).abs() <= 1e-6 * scale,
            "{name}: dE/dt {de} vs qd.tau {power}"
        );
    });
}

#[test]
fn gravity_is_gradient_of_potential() {
    let h = 1e-6;
    for_all_models(24, |name, model, data, q, _, _| {
        let g = gravity(model, data, q).clone();
        let mut q2 = q.to_vec();
        for i in 0..q.len() {
            q2[i] = q[i] + h;
            let vp = potential_energy(model, data, &q2);
            q2[i] = q[i] - h;
            let vm = potential_energy(model, data, &q2);
            q2[i] = q[i];
            let dv = (vp - vm) / (2.0 * h);
            assert!(
                (dv - g[i]).abs() <= 1e-6 * g.amax().max(1.0),
                "{name}: dV/dq{i} {dv} vs g {}",
                g[i]
            );
        }
    });
}

/// Runs a passive, frictionless RK4 simulation for 10 s at 1 kHz from `(q, qd)` and returns the
/// largest energy deviation relative to `|T0| + |V0|`.
fn passive_drift(model: &Model, data: &mut Data, q: &[f64], qd: &[f64]) -> f64 {
    let mut sim = Simulator::new(model.clone(), SimulatorConfig::new(1e-3)).unwrap();
    sim.set_state(q, qd).unwrap();
    let e0 = sim.energy();
    let scale = kinetic_energy(model, data, q, qd).abs() + potential_energy(model, data, q).abs();
    let tau = vec![0.0; model.nv()];
    let mut worst = 0.0f64;
    for k in 0..10_000 {
        sim.step(&tau).unwrap();
        if k % 50 == 49 {
            worst = worst.max((sim.energy() - e0).abs());
        }
    }
    assert!((sim.time() - 10.0).abs() < 1e-9);
    worst / scale
}

#[test]
fn passive_arm_conserves_energy_under_rk4() {
    // The 2-dof arms from random states: 10 s at 1 kHz, T + V kept to 1e-6 of |T0| + |V0|
    // (measured: 1e-11 to 1e-9).
    for name in ["two-link", "two-link-g3"] {
        let model = common::bundled(name).unwrap();
        let data = std::cell::RefCell::new(Data::new(&model));
        let mut runner = TestRunner::new(Config {
            cases: 3,
            ..Config::default()
        });
        runner
            .run(&state(model.nv()), |(u, v, w)| {
                let (q, qd, _) = scale(&model, &u, &v, &w);
                let drift = passive_drift(&model, &mut data.borrow_mut(), &q, &qd);
                assert!(drift <= 1e-6, "{name}: relative energy drift {drift:e}");
                Ok(())
            })
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn passive_seven_dof_arms_drift_little_under_rk4() {
    // Passive 7-dof arms fall through their (unenforced) limits and whip their light wrists to
    // 100-300 rad/s, where 1 ms is no longer a small step for RK4: over 10 s the drift is 1e-7
    // to 1e-4 of |T0| + |V0| depending on the start (halving dt cuts it by about 10-30x). From
    // these fixed starts it is 2.7e-6 (wam7) and 3.5e-7 (panda); the bound catches regressions.
    for name in ["wam7", "panda"] {
        let model = common::bundled(name).unwrap();
        let mut data = Data::new(&model);
        let n = model.nv();
        let q: Vec<f64> = (0..n).map(|i| ((i as f64) * 1.3).sin()).collect();
        let qd: Vec<f64> = (0..n)
            .map(|i| 2.0 * ((i as f64) * 0.7 + 0.3).cos())
            .collect();
        let drift = passive_drift(&model, &mut data, &q, &qd);
        eprintln!("{name}: relative energy drift {drift:e}");
        assert!(drift <= 1e-5, "{name}: relative energy drift {drift:e}");
    }
}
