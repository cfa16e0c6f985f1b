//! The predictor's canonical queries (q, p) and the canonical rollouts, for the structured
//! and the black-box Hamiltonian priors, against references the predictor does not share:
//! central differences of H(q, p) built from the candle model (M^-1 and V, or the network's
//! own value), the (q, qd) queries' Legendre map and forward dynamics, the (q, qd) rollout
//! of the same model, energy along a passive rollout, and the refusals.
// Index loops over joints read like the equations they check.
#![allow(clippy::needless_range_loop)]
#[path = "common/tensors.rs"]
mod tensors;
use tensors::{host, rows};
#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations;

use candle_core::{DType, Device, Tensor};
use delan_core::predictor::Predictor;
use delan_core::prior::blackbox_hamiltonian::BlackboxHamiltonianConfig;
use delan_core::prior::Registry;
use delan_core::rollout::{rollout, rollout_canonical, Integrator};
use delan_core::{Activation, Delan, Error, Features, InverseDynamics, Model, NetworkConfig};
use rand::{Rng, SeedableRng};

const N: usize = 2;

/// The row-major values as an (len / N, N) tensor.
fn t(v: &[f64]) -> Tensor {
    rows(v, N)
}

/// Four states (q, qd) and torques, (4, 2) row-major.
const Q: [f64; 8] = [0.3, -0.2, 1.1, 0.7, -0.9, 2.0, 0.05, -1.4];
const QD: [f64; 8] = [0.4, -0.3, -0.8, 0.2, 0.1, 0.9, -0.5, -0.6];
const TAU: [f64; 8] = [0.2, -0.1, 1.5, 0.3, -0.7, 0.4, 0.0, 0.9];

/// A 2-dof DeLaN (two tanh layers of 12, [cos q, sin q]) with the prior `name`, its weights
/// drawn from U(-scale, scale) so that the network's part of H is not negligible.
fn model(name: &str, seed: u64, scale: f64) -> Delan {
    model_with(name, seed, scale, |_| false)
}

/// [`model`] with the weights `zero(name)` picks set to zero.
fn model_with(name: &str, seed: u64, scale: f64, zero: impl Fn(&str) -> bool) -> Delan {
    let d = Delan::new(
        NetworkConfig {
            n_dof: N,
            width: 12,
            depth: 2,
            activation: Activation::Tanh,
        },
        Features::Trig,
        Registry::core().resolve(name, None).unwrap(),
        &Registry::core(),
        DType::F64,
        seed,
    )
    .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut w = std::collections::BTreeMap::new();
    for (k, p) in d.params().snapshot().unwrap() {
        let v: Vec<f64> = (0..p.elem_count())
            .map(|_| rng.gen_range(-scale..scale))
            .map(|v| if zero(&k) { 0.0 } else { v })
            .collect();
        w.insert(k, Tensor::from_vec(v, p.shape(), &Device::Cpu).unwrap());
    }
    d.params().load(&w).unwrap();
    d
}

/// H(q, p) of either prior from the candle model alone: the structured prior's
/// 1/2 p^T M^-1(q) p + V(q) (M from the model, inverted here), the black-box one's
/// network value at [features(q), p] plus c/2 p^T p.
fn h_of(d: &Delan, prior: &str, q: &[f64], p: &[f64]) -> f64 {
    if prior == "hamiltonian" {
        let m = host(&d.mass_matrix(&t(q)).unwrap());
        let det = m[0] * m[3] - m[1] * m[2];
        let minv = [m[3] / det, -m[1] / det, -m[2] / det, m[0] / det];
        let v = host(&d.potential_energy(&t(q)).unwrap().unwrap())[0];
        let mut k = 0.0;
        for i in 0..N {
            for j in 0..N {
                k += p[i] * minv[i * N + j] * p[j];
            }
        }
        0.5 * k + v
    } else {
        let c = BlackboxHamiltonianConfig::default().kinetic;
        let out = d.network_outputs(&t(q), &t(p), &t(&[0.0; N])).unwrap();
        host(out[0].value())[0] + 0.5 * c * p.iter().map(|v| v * v).sum::<f64>()
    }
}

/// The test states as (index, q, qd, tau).
fn states() -> impl Iterator<Item = (usize, &'static [f64], &'static [f64], &'static [f64])> {
    (0..Q.len() / N).map(|s| {
        let r = s * N..(s + 1) * N;
        (s, &Q[r.clone()], &QD[r.clone()], &TAU[r])
    })
}

const PRIORS: [&str; 2] = ["hamiltonian", "blackbox-hamiltonian"];

fn predictor(d: Delan) -> Predictor<f64> {
    let p = Predictor::<f64>::new(&Model::Delan(d)).unwrap();
    assert!(p.is_realtime() && p.is_canonical());
    p
}

fn bump(v: &[f64], i: usize, e: f64) -> Vec<f64> {
    let mut w = v.to_vec();
    w[i] += e;
    w
}

/// qdot = dH/dp and pdot = tau - dH/dq against central differences of the candle model's
/// H at states with p from the model's own Legendre map.
#[test]
fn hamiltons_equations_are_central_differences_of_h() {
    for prior in PRIORS {
        let d = model(prior, 5, 0.4);
        let mut pred = predictor(model(prior, 5, 0.4));
        let h = 1e-5;
        for (s, q, qd, tau) in states() {
            let mut p = [0.0; N];
            pred.momentum(q, qd, &mut p).unwrap();
            let (mut qdot, mut pdot) = ([0.0; N], [0.0; N]);
            pred.hamilton(q, &p, tau, &mut qdot, &mut pdot).unwrap();
            for i in 0..N {
                let dh_dp = (h_of(&d, prior, q, &bump(&p, i, h))
                    - h_of(&d, prior, q, &bump(&p, i, -h)))
                    / (2.0 * h);
                let dh_dq = (h_of(&d, prior, &bump(q, i, h), &p)
                    - h_of(&d, prior, &bump(q, i, -h), &p))
                    / (2.0 * h);
                assert!(
                    (qdot[i] - dh_dp).abs() < 1e-8 * (1.0 + dh_dp.abs()),
                    "{prior} state {s}: qdot[{i}] {} vs dH/dp {dh_dp}",
                    qdot[i]
                );
                let want = tau[i] - dh_dq;
                assert!(
                    (pdot[i] - want).abs() < 1e-8 * (1.0 + want.abs()),
                    "{prior} state {s}: pdot[{i}] {} vs tau - dH/dq {want}",
                    pdot[i]
                );
            }
        }
    }
}

/// The canonical queries against the (q, qd) ones of the same predictor: velocity inverts
/// momentum (qd = dH/dp at p(q, qd)), and pdot is the rate of p(q, qd) along the motion
/// that forward dynamics gives (central difference in time).
#[test]
fn canonical_queries_agree_with_the_velocity_form() {
    for prior in PRIORS {
        let mut pred = predictor(model(prior, 8, 0.4));
        let h = 1e-5;
        for (s, q, qd, tau) in states() {
            let mut p = [0.0; N];
            pred.momentum(q, qd, &mut p).unwrap();
            let mut back = [0.0; N];
            pred.velocity(q, &p, &mut back).unwrap();
            let mut qdd = [0.0; N];
            pred.forward_f64(q, qd, tau, &mut qdd).unwrap();
            let along = |pred: &mut Predictor<f64>, e: f64| -> [f64; N] {
                let qe: Vec<f64> = (0..N).map(|i| q[i] + e * qd[i]).collect();
                let qde: Vec<f64> = (0..N).map(|i| qd[i] + e * qdd[i]).collect();
                let mut pe = [0.0; N];
                pred.momentum(&qe, &qde, &mut pe).unwrap();
                pe
            };
            let (pp, pm) = (along(&mut pred, h), along(&mut pred, -h));
            let (mut qdot, mut pdot) = ([0.0; N], [0.0; N]);
            pred.hamilton(q, &p, tau, &mut qdot, &mut pdot).unwrap();
            for i in 0..N {
                assert!(
                    (back[i] - qd[i]).abs() < 1e-10 * (1.0 + qd[i].abs()),
                    "{prior} state {s}: velocity(momentum(qd))[{i}] = {} vs {}",
                    back[i],
                    qd[i]
                );
                let rate = (pp[i] - pm[i]) / (2.0 * h);
                assert!(
                    (pdot[i] - rate).abs() < 1e-6 * (1.0 + rate.abs()),
                    "{prior} state {s}: pdot[{i}] {} vs dp/dt along forward dynamics {rate}",
                    pdot[i]
                );
            }
        }
    }
}

/// The same model integrated on (q, p) and on (q, qd), RK4 at dt = 1e-3 under a varying
/// torque: both integrate one ODE in two coordinates, so they agree to the integrators'
/// O(dt^4) error.
#[test]
fn canonical_and_velocity_rollouts_of_one_model_agree() {
    for prior in PRIORS {
        let mut pred = predictor(model(prior, 11, 0.4));
        let (q0, qd0) = (&Q[..N], &QD[..N]);
        let steps = 300;
        let tau: Vec<f64> = (0..steps * N)
            .map(|k| 0.5 * ((k / N) as f64 * 0.01 + (k % N) as f64).sin())
            .collect();
        let mut p0 = [0.0; N];
        pred.momentum(q0, qd0, &mut p0).unwrap();
        let a = rollout(&mut pred, Integrator::Rk4, 1e-3, q0, qd0, &tau).unwrap();
        let b = rollout_canonical(&mut pred, Integrator::Rk4, 1e-3, q0, &p0, &tau).unwrap();
        assert_eq!(b.steps, steps);
        for k in [1, 100, steps] {
            let mut qd = [0.0; N];
            pred.velocity(b.q_at(k), b.p_at(k), &mut qd).unwrap();
            for i in 0..N {
                let (dq, dv) = (a.q_at(k)[i] - b.q_at(k)[i], a.qd_at(k)[i] - qd[i]);
                assert!(
                    dq.abs() < 1e-9 && dv.abs() < 1e-8,
                    "{prior} step {k} joint {i}: q differs by {dq:e}, qd by {dv:e}"
                );
            }
        }
    }
}

/// Passive motion (tau = 0) keeps H. With a constant M^-1 (the heads of L without weights,
/// so H = 1/2 p^T M^-1 p + V(q) is separable) symplectic Euler is symplectic: over 8,000
/// steps of dt = 0.01 its energy error stays bounded (its last quarter's largest error no
/// larger than its first quarter's, up to a margin), while explicit Euler's grows
/// secularly; RK4's is far smaller than either.
#[test]
fn passive_canonical_rollouts_keep_the_energy_by_integrator() {
    let prior = "hamiltonian";
    let constant_mass = |k: &str| k.starts_with("head.l_") && !k.contains("bias");
    let d = model_with(prior, 2, 0.4, constant_mass);
    let mut pred = predictor(model_with(prior, 2, 0.4, constant_mass));
    let m = host(&d.mass_matrix(&t(&[0.0, 0.0])).unwrap());
    let m2 = host(&d.mass_matrix(&t(&[1.0, -2.0])).unwrap());
    assert!(
        m.iter().zip(&m2).all(|(a, b)| a == b),
        "M(q) not constant: {m:?} vs {m2:?}"
    );
    let (q0, qd0) = ([0.6, -0.4], [0.8, 0.5]);
    let mut p0 = [0.0; N];
    pred.momentum(&q0, &qd0, &mut p0).unwrap();
    let h0 = h_of(&d, prior, &q0, &p0);
    let steps = 8000;
    let tau = vec![0.0; steps * N];
    // Largest |H - H0| over the first and over the last quarter of the rollout.
    let quarters = |pred: &mut Predictor<f64>, integrator| -> (f64, f64) {
        let r = rollout_canonical(pred, integrator, 0.01, &q0, &p0, &tau).unwrap();
        let err = |k: usize| (h_of(&d, prior, r.q_at(k), r.p_at(k)) - h0).abs();
        let max = |a: usize, b: usize| (a..=b).step_by(25).map(err).fold(0.0, f64::max);
        (max(0, steps / 4), max(3 * steps / 4, steps))
    };
    let euler = quarters(&mut pred, Integrator::Euler);
    let symplectic = quarters(&mut pred, Integrator::SymplecticEuler);
    let rk4 = quarters(&mut pred, Integrator::Rk4);
    let msg = format!(
        "max |H - H0| (H0 = {h0}) in the first / last quarter: explicit Euler {euler:?}, \
         symplectic Euler {symplectic:?}, RK4 {rk4:?}"
    );
    assert!(euler.1 > 2.0 * euler.0, "{msg}");
    assert!(symplectic.1 < 1.5 * symplectic.0, "{msg}");
    assert!(
        symplectic.1 < euler.1 / 4.0 && rk4.1 < symplectic.1 / 100.0,
        "{msg}"
    );
    eprintln!("{msg}");
}

/// Hamilton's equations allocate nothing; the momentum solve of the black-box prior
/// neither.
#[test]
fn canonical_queries_do_not_allocate() {
    for prior in PRIORS {
        let mut pred = predictor(model(prior, 4, 0.3));
        let (q, qd, tau) = (&Q[..N], &QD[..N], &TAU[..N]);
        let (mut p, mut qdot, mut pdot) = ([0.0; N], [0.0; N], [0.0; N]);
        pred.momentum(q, qd, &mut p).unwrap();
        pred.hamilton(q, &p, tau, &mut qdot, &mut pdot).unwrap();
        let before = allocations();
        for _ in 0..10 {
            pred.momentum(q, qd, &mut p).unwrap();
            pred.hamilton(q, &p, tau, &mut qdot, &mut pdot).unwrap();
            pred.velocity(q, &p, &mut qdot).unwrap();
        }
        assert_eq!(
            allocations(),
            before,
            "{prior}: a canonical query allocated"
        );
    }
}

/// A model without H(q, p) is refused by name; wrong lengths and non-finite input are
/// errors naming the argument, never a panic or NaN.
#[test]
fn models_without_h_and_bad_input_are_refused() {
    let thesis = Predictor::<f64>::new(&Model::Delan(model("thesis", 1, 0.3))).unwrap();
    assert!(!thesis.is_canonical());
    let mut thesis = thesis;
    let mut out = ([0.0; N], [0.0; N]);
    let e = thesis
        .hamilton(&[0.0; N], &[0.0; N], &[0.0; N], &mut out.0, &mut out.1)
        .unwrap_err();
    assert!(e.to_string().contains("no Hamiltonian"), "{e}");
    assert!(thesis.momentum(&[0.0; N], &[0.0; N], &mut out.0).is_err());

    let mut pred = predictor(model("hamiltonian", 1, 0.3));
    let e = pred
        .hamilton(&[0.0; 3], &[0.0; N], &[0.0; N], &mut out.0, &mut out.1)
        .unwrap_err();
    assert!(matches!(e, Error::Length { name: "q", .. }), "{e}");
    let e = pred
        .hamilton(
            &[0.0; N],
            &[f64::NAN, 0.0],
            &[0.0; N],
            &mut out.0,
            &mut out.1,
        )
        .unwrap_err();
    assert!(
        matches!(
            e,
            Error::NonFinite {
                name: "p",
                index: 0
            }
        ),
        "{e}"
    );
    let e = pred
        .hamilton(&[0.0; N], &[0.0; N], &[0.0; N], &mut [0.0; 1], &mut out.1)
        .unwrap_err();
    assert!(matches!(e, Error::Length { name: "qdot", .. }), "{e}");
    let e = rollout_canonical(
        &mut pred,
        Integrator::Rk4,
        0.0,
        &[0.0; N],
        &[0.0; N],
        &[0.0; N],
    )
    .unwrap_err();
    assert!(e.to_string().contains("dt"), "{e}");
    let e = rollout_canonical(
        &mut pred,
        Integrator::Rk4,
        0.01,
        &[0.0; N],
        &[0.0; 3],
        &[0.0; N],
    )
    .unwrap_err();
    assert!(e.to_string().contains("p0"), "{e}");
}

/// The f32 network agrees with the f64 one to its precision.
#[test]
fn the_f32_network_agrees_with_f64() {
    for prior in PRIORS {
        let d = model(prior, 6, 0.3);
        let m = Model::Delan(d);
        let mut p64 = Predictor::<f64>::new(&m).unwrap();
        let mut p32 = Predictor::<f32>::new(&m).unwrap();
        assert!(p32.is_canonical());
        let (q, p, tau) = (&Q[2..4], &QD[2..4], &TAU[2..4]);
        let (mut a, mut b) = (([0.0; N], [0.0; N]), ([0.0; N], [0.0; N]));
        p64.hamilton(q, p, tau, &mut a.0, &mut a.1).unwrap();
        p32.hamilton(q, p, tau, &mut b.0, &mut b.1).unwrap();
        for i in 0..N {
            for (x, y) in [(a.0[i], b.0[i]), (a.1[i], b.1[i])] {
                assert!(
                    (x - y).abs() < 1e-5 * (1.0 + x.abs()),
                    "{prior}: {x} vs f32 {y}"
                );
            }
        }
    }
}
