//! The black-box Hamiltonian prior against independent references: an analytic H(q, p)
//! (no network) whose torque is rebuilt from Hamilton's equations by central differences in
//! time, central differences of the network's own H for a trained-shape model, the Newton
//! solve's residual and its refusal when it does not converge, forward(inverse(x)) = x, the
//! predictor's compiled path against the candle model, a short training run and the refused
//! settings.
// Index loops over joints read like the equations they check.
#![allow(clippy::needless_range_loop)]
#[path = "common/tensors.rs"]
mod tensors;
use candle_core::{DType, Device, Tensor};
use delan_core::dataset::{Samples, TrajectoryDataset, DEFAULT_TEST_LABELS};
use delan_core::nn::layer::Jet2;
use delan_core::predictor::Predictor;
use delan_core::prior::blackbox_hamiltonian::{
    BlackboxHamiltonianConfig, BlackboxHamiltonianPrior, NAME,
};
use delan_core::prior::{NetworkAt, NetworkOutput, Prior, PriorInput, Registry};
use delan_core::train::{train, Fit, TrainConfig};
use delan_core::{
    Activation, Delan, Error, Features, InverseDynamics, Model, ModelConfig, NetworkConfig,
    PriorConfig,
};
use rand::{Rng, SeedableRng};
use serde_json::json;
use tensors::{host, rows};

const N: usize = 2;

/// The row-major values as an (len / N, N) tensor.
fn t(v: &[f64]) -> Tensor {
    rows(v, N)
}

/// A known Hamiltonian of two joints, not quadratic in p and coupling p with q:
///
/// ```text
/// H = 1/2 (a1 p1^2 + a2 p2^2) + G/4 (p1^4 + p2^4) + B cos(q1) p1 p2 + V(q),
/// a1 = 2 + cos q2,  a2 = 1.5 + 0.5 sin q1,  V = 3 cos q1 + sin(q1 + q2)
/// ```
#[derive(Debug)]
struct Analytic;

const G: f64 = 0.1;
const B: f64 = 0.3;

impl Analytic {
    /// (dH/dq, dH/dp, H_pp, H_pq) at one state, by hand.
    #[allow(clippy::type_complexity)]
    fn derivatives(q: &[f64], p: &[f64]) -> ([f64; 2], [f64; 2], [[f64; 2]; 2], [[f64; 2]; 2]) {
        let (a1, a2) = (2.0 + q[1].cos(), 1.5 + 0.5 * q[0].sin());
        let dh_dp = [
            a1 * p[0] + G * p[0].powi(3) + B * q[0].cos() * p[1],
            a2 * p[1] + G * p[1].powi(3) + B * q[0].cos() * p[0],
        ];
        let dh_dq = [
            0.25 * q[0].cos() * p[1] * p[1] - B * q[0].sin() * p[0] * p[1] - 3.0 * q[0].sin()
                + (q[0] + q[1]).cos(),
            -0.5 * q[1].sin() * p[0] * p[0] + (q[0] + q[1]).cos(),
        ];
        let h_pp = [
            [a1 + 3.0 * G * p[0] * p[0], B * q[0].cos()],
            [B * q[0].cos(), a2 + 3.0 * G * p[1] * p[1]],
        ];
        let h_pq = [
            [-B * q[0].sin() * p[1], -q[1].sin() * p[0]],
            [0.5 * q[0].cos() * p[1] - B * q[0].sin() * p[0], 0.0],
        ];
        (dh_dq, dh_dp, h_pp, h_pq)
    }

    fn value(q: &[f64], p: &[f64]) -> f64 {
        let (a1, a2) = (2.0 + q[1].cos(), 1.5 + 0.5 * q[0].sin());
        0.5 * (a1 * p[0] * p[0] + a2 * p[1] * p[1])
            + 0.25 * G * (p[0].powi(4) + p[1].powi(4))
            + B * q[0].cos() * p[0] * p[1]
            + 3.0 * q[0].cos()
            + (q[0] + q[1]).sin()
    }

    /// p with dH/dp(q, p) = qd by Newton's method on the host, to rounding.
    fn momentum(q: &[f64], qd: &[f64]) -> [f64; 2] {
        let mut p = [qd[0], qd[1]];
        for _ in 0..50 {
            let (_, g, h, _) = Self::derivatives(q, &p);
            let r = [g[0] - qd[0], g[1] - qd[1]];
            let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
            p[0] -= (h[1][1] * r[0] - h[0][1] * r[1]) / det;
            p[1] -= (-h[1][0] * r[0] + h[0][0] * r[1]) / det;
        }
        p
    }
}

impl NetworkAt for Analytic {
    fn jet2_at(&self, network: usize, q: &Tensor, v: &Tensor) -> delan_core::Result<Jet2> {
        assert_eq!(network, 0);
        let (q, v) = (host(q), host(v));
        let b = q.len() / N;
        let (mut value, mut jac, mut hess) =
            (vec![0.0; b], vec![0.0; 2 * N * b], vec![0.0; N * 2 * N * b]);
        for s in 0..b {
            let (qs, ps) = (&q[s * N..(s + 1) * N], &v[s * N..(s + 1) * N]);
            value[s] = Self::value(qs, ps);
            let (dq, dp, hpp, hpq) = Self::derivatives(qs, ps);
            for k in 0..N {
                jac[k * b + s] = dq[k];
                jac[(N + k) * b + s] = dp[k];
            }
            for i in 0..N {
                for k in 0..N {
                    hess[(i * 2 * N + k) * b + s] = hpq[i][k];
                    hess[(i * 2 * N + N + k) * b + s] = hpp[i][k];
                }
            }
        }
        let dev = &Device::Cpu;
        Ok(Jet2 {
            value: Tensor::from_vec(value, (b, 1), dev)?,
            jac: Tensor::from_vec(jac, (2 * N, b, 1), dev)?,
            hess: Tensor::from_vec(hess, (N, 2 * N, b, 1), dev)?,
            row0: N,
            col0: 0,
        })
    }
}

/// The prior over the analytic H alone (kinetic 0): its settings otherwise the defaults.
fn analytic_prior(newton_steps: usize) -> BlackboxHamiltonianPrior {
    BlackboxHamiltonianPrior::new(BlackboxHamiltonianConfig {
        kinetic: 0.0,
        newton_steps,
        ..BlackboxHamiltonianConfig::default()
    })
}

fn analytic_forces(
    prior: &BlackboxHamiltonianPrior,
    q: &[f64],
    qd: &[f64],
    qdd: &[f64],
) -> delan_core::Result<delan_core::prior::Forces> {
    let (q, qd, qdd) = (t(q), t(qd), t(qdd));
    let networks = [NetworkOutput::Jet2(Analytic.jet2_at(0, &q, &qd)?)];
    prior.forces(&PriorInput {
        q: &q,
        qd: &qd,
        qdd: &qdd,
        heads: &[],
        networks: &networks,
        network_at: Some(&Analytic),
    })
}

const Q: [f64; 6] = [0.3, -1.1, 2.2, 0.4, -0.8, 1.9];
const QD: [f64; 6] = [1.7, -0.9, -2.5, 3.1, 0.2, 0.05];
const QDD: [f64; 6] = [-0.6, 2.0, 1.4, -3.2, 0.7, 0.1];

/// tau = pd + dH/dq with p(q, qd) from an independent host Newton solve and pd its central
/// difference along the motion (q + h qd, qd + h qdd): Hamilton's equations, no jet.
#[test]
fn torque_of_a_known_hamiltonian_is_hamiltons_equations() {
    let prior = analytic_prior(20);
    let f = analytic_forces(&prior, &Q, &QD, &QDD).unwrap();
    let tau = host(&f.total().unwrap());
    let h = 1e-5;
    for s in 0..Q.len() / N {
        let r = s * N..(s + 1) * N;
        let (q, qd, qdd) = (&Q[r.clone()], &QD[r.clone()], &QDD[r]);
        let along = |e: f64| -> [f64; 2] {
            let qe: Vec<f64> = (0..N).map(|i| q[i] + e * qd[i]).collect();
            let qde: Vec<f64> = (0..N).map(|i| qd[i] + e * qdd[i]).collect();
            Analytic::momentum(&qe, &qde)
        };
        let (pp, pm) = (along(h), along(-h));
        let p = Analytic::momentum(q, qd);
        // dH/dq by central differences of the value too.
        let bump = |i: usize, e: f64| -> f64 {
            let mut w = q.to_vec();
            w[i] += e;
            Analytic::value(&w, &p)
        };
        for i in 0..N {
            let pd = (pp[i] - pm[i]) / (2.0 * h);
            let dh_dq = (bump(i, h) - bump(i, -h)) / (2.0 * h);
            let want = pd + dh_dq;
            let got = tau[s * N + i];
            assert!(
                (got - want).abs() < 1e-7 * (1.0 + want.abs()),
                "sample {s} tau[{i}]: {got} vs Hamilton's equations {want}"
            );
        }
    }
    // Newton needed several steps (H is quartic in p) and reached rounding.
    let stats = prior.stats();
    assert_eq!(stats.solves, 1);
    assert!(stats.most_steps >= 3, "{stats:?}");
    assert!(stats.largest_residual < 1e-13, "{stats:?}");
    assert_eq!(prior.report().unwrap()["newton"]["solves"], json!(1));
}

/// The solved momentum satisfies dH/dp(q, p) = qd (checked on the analytic H's own
/// gradient), and the forward model qdd = H_pq qd + H_pp (tau - dH/dq) inverts the torque.
#[test]
fn newton_residual_is_rounding_and_forward_inverts_inverse() {
    let prior = analytic_prior(20);
    let (q, qd, qdd) = (t(&Q), t(&QD), t(&QDD));
    let networks = [NetworkOutput::Jet2(Analytic.jet2_at(0, &q, &qd).unwrap())];
    let x = PriorInput {
        q: &q,
        qd: &qd,
        qdd: &qdd,
        heads: &[],
        networks: &networks,
        network_at: Some(&Analytic),
    };
    let m = prior.momentum(&x).unwrap();
    let p = host(&m.p);
    for s in 0..Q.len() / N {
        let (_, g, _, _) = Analytic::derivatives(&Q[s * N..][..N], &p[s * N..][..N]);
        for i in 0..N {
            assert!((g[i] - QD[s * N + i]).abs() < 1e-12, "sample {s}: {g:?}");
        }
        assert!(m.residual[s] < 1e-13, "{:?}", m.residual);
    }
    let tau = prior.forces(&x).unwrap().total().unwrap();
    // Delan::forward's formula: qdd = H_pp (tau - f(q, qd, 0)).
    let zero = qd.zeros_like().unwrap();
    let x0 = PriorInput { qdd: &zero, ..x };
    let rest = prior.forces(&x0).unwrap().total().unwrap();
    let h_pp = prior.inverse_mass_matrix(&x0).unwrap().unwrap();
    let back = host(&delan_core::prior::mass::matvec(&h_pp, &(tau - rest).unwrap()).unwrap());
    for (a, b) in back.iter().zip(&QDD) {
        assert!((a - b).abs() < 1e-12, "forward(inverse(qdd)) {a} vs {b}");
    }
}

/// One Newton step is not enough for the quartic H: a clear error naming the solve, not a
/// torque from an unsolved p; with no model to evaluate the network at, an error too.
#[test]
fn non_convergence_is_an_error_naming_the_residual() {
    let prior = analytic_prior(1);
    let e = analytic_forces(&prior, &Q, &QD, &QDD).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, Error::Numerical { .. }), "{e:?}");
    assert!(
        msg.contains("Newton") && msg.contains("no convergence after 2 steps"),
        "{msg}"
    );
    assert!(prior.stats().largest_residual > 1e-9);
    let (q, qd) = (t(&Q), t(&QD));
    let networks = [NetworkOutput::Jet2(Analytic.jet2_at(0, &q, &qd).unwrap())];
    let e = analytic_prior(20)
        .forces(&PriorInput {
            q: &q,
            qd: &qd,
            qdd: &qd,
            heads: &[],
            networks: &networks,
            network_at: None,
        })
        .unwrap_err();
    assert!(e.to_string().contains("network_at"), "{e}");
}

fn net(width: usize) -> NetworkConfig {
    NetworkConfig {
        n_dof: N,
        width,
        depth: 2,
        activation: Activation::SOFTPLUS,
    }
}

fn prior(overrides: serde_json::Value) -> PriorConfig {
    Registry::core().resolve(NAME, Some(&overrides)).unwrap()
}

/// A model whose weights are moved off their initial values (so H's network part is not
/// negligible next to c/2 p^T p).
fn model(dtype: DType, seed: u64) -> Delan {
    let d = Delan::new(
        net(10),
        Features::Trig,
        prior(json!({})),
        &Registry::core(),
        dtype,
        seed,
    )
    .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut w = std::collections::BTreeMap::new();
    for (name, t) in d.params().snapshot().unwrap() {
        let v: Vec<f64> = (0..t.elem_count())
            .map(|_| rng.gen_range(-0.3..0.3))
            .collect();
        w.insert(
            name,
            Tensor::from_vec(v, t.shape(), &Device::Cpu)
                .unwrap()
                .to_dtype(t.dtype())
                .unwrap(),
        );
    }
    d.params().load(&w).unwrap();
    d
}

/// The network's torque against central differences of its own H(q, p) =
/// net([cos q, sin q, p]) + p^T p / 2, read through the public `network_outputs` (the
/// network's value at [features(q), v]): dH/dp(q, p*) = qd at the solved momentum, and
/// tau = pd + dH/dq with pd the central difference of p* along the motion.
#[test]
fn network_torque_is_hamiltons_equations_of_its_own_h() {
    let d = model(DType::F64, 3);
    let hv = |q: &[f64], p: &[f64]| -> f64 {
        let z = [0.0; N];
        let out = d.network_outputs(&t(q), &t(p), &t(&z)).unwrap();
        host(out[0].value())[0] + 0.5 * p.iter().map(|v| v * v).sum::<f64>()
    };
    let momentum = |q: &[f64], qd: &[f64]| -> Vec<f64> {
        let (q, qd) = (t(q), t(qd));
        let heads = d.heads(&q).unwrap();
        let networks = d.network_outputs(&q, &qd, &qd).unwrap();
        // The prior has no parameters of its own: one with the model's settings solves as
        // the model's does.
        let m = BlackboxHamiltonianPrior::new(BlackboxHamiltonianConfig::default())
            .momentum(&PriorInput {
                q: &q,
                qd: &qd,
                qdd: &qd,
                heads: &heads,
                networks: &networks,
                network_at: Some(&d),
            })
            .unwrap();
        host(&m.p)
    };
    let h = 1e-4;
    let bump = |v: &[f64], i: usize, e: f64| -> Vec<f64> {
        let mut w = v.to_vec();
        w[i] += e;
        w
    };
    for s in 0..Q.len() / N {
        let r = s * N..(s + 1) * N;
        let (q, qd, qdd) = (&Q[r.clone()], &QD[r.clone()], &QDD[r]);
        let p = momentum(q, qd);
        let tau = host(&d.inverse(&t(q), &t(qd), &t(qdd)).unwrap());
        let along = |e: f64| -> Vec<f64> {
            let qe: Vec<f64> = (0..N).map(|i| q[i] + e * qd[i]).collect();
            let qde: Vec<f64> = (0..N).map(|i| qd[i] + e * qdd[i]).collect();
            momentum(&qe, &qde)
        };
        let (pp, pm) = (along(h), along(-h));
        for i in 0..N {
            let dh_dp = (hv(q, &bump(&p, i, h)) - hv(q, &bump(&p, i, -h))) / (2.0 * h);
            assert!(
                (dh_dp - qd[i]).abs() < 1e-7 * (1.0 + qd[i].abs()),
                "sample {s}: dH/dp_{i} = {dh_dp} at the solved p, qd = {}",
                qd[i]
            );
            let dh_dq = (hv(&bump(q, i, h), &p) - hv(&bump(q, i, -h), &p)) / (2.0 * h);
            let want = (pp[i] - pm[i]) / (2.0 * h) + dh_dq;
            assert!(
                (tau[i] - want).abs() < 1e-6 * (1.0 + want.abs()),
                "sample {s} tau[{i}]: {} vs finite differences {want}",
                tau[i]
            );
        }
    }
}

/// forward(q, qd, inverse(q, qd, qdd)) = qdd in f64 over a batch; the real-time
/// predictor's compiled path (Newton on host f64 over the predictor's own network jets)
/// answers every query as the candle model does: torque, the three-evaluation
/// decomposition, forward dynamics, the mass matrix at qd = 0 and the kinetic energy.
#[test]
fn forward_inverts_inverse_and_the_compiled_predictor_equals_candle() {
    let d = model(DType::F64, 5);
    let (q, qd, qdd) = (t(&Q), t(&QD), t(&QDD));
    let tau = d.inverse(&q, &qd, &qdd).unwrap();
    let back = host(&d.forward(&q, &qd, &tau).unwrap());
    for (a, b) in back.iter().zip(&QDD) {
        assert!((a - b).abs() < 1e-10, "forward(inverse(qdd)) {a} vs {b}");
    }
    let dec = d.decompose(&q, &qd, &qdd).unwrap();
    let mass = host(&d.mass_matrix(&q).unwrap());
    let kinetic = host(&d.kinetic_energy(&q, &qd).unwrap());
    let model = Model::Delan(d);
    let mut pred = Predictor::<f64>::new(&model).unwrap();
    assert!(pred.is_realtime(), "the compiled path, not the fallback");
    let want = host(&tau);
    let close = |a: f64, b: f64, what: &str| {
        assert!(
            (a - b).abs() < 1e-12 * (1.0 + b.abs()),
            "{what}: predictor {a} vs candle {b}"
        )
    };
    let mut out = [0.0; N];
    let mut h = [0.0; N * N];
    let mut comp = pred.components();
    for s in 0..Q.len() / N {
        let r = s * N..(s + 1) * N;
        let (qs, qds, qdds) = (&Q[r.clone()], &QD[r.clone()], &QDD[r.clone()]);
        pred.inverse(qs, qds, qdds, &mut out).unwrap();
        for i in 0..N {
            close(out[i], want[s * N + i], "tau");
        }
        pred.decompose(qs, qds, qdds, &mut comp).unwrap();
        for (ours, theirs, what) in [
            (&comp.inertial, &dec.inertial, "inertial"),
            (&comp.coriolis, &dec.coriolis, "coriolis"),
            (&comp.gravity, &dec.gravity, "gravity"),
        ] {
            let theirs = host(theirs);
            for i in 0..N {
                close(ours[i], theirs[s * N + i], what);
            }
        }
        pred.forward(qs, qds, &want[r.clone()], &mut out).unwrap();
        for i in 0..N {
            close(out[i], back[s * N + i], "forward vs candle");
            assert!(
                (out[i] - QDD[s * N + i]).abs() < 1e-10,
                "forward(inverse(qdd))"
            );
        }
        pred.mass_matrix(qs, &mut h).unwrap();
        for k in 0..N * N {
            close(h[k], mass[s * N * N + k], "mass matrix");
        }
        let (t_kin, _) = pred.energy(qs, qds).unwrap();
        close(t_kin, kinetic[s], "kinetic energy");
    }
    // In f32 the network runs in single precision and Newton stops at 1000 f32 epsilons.
    let mut p32 = Predictor::<f32>::new(&model).unwrap();
    let mut o32 = [0.0f32; N];
    for s in 0..Q.len() / N {
        let r = s * N..(s + 1) * N;
        let f = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x as f32).collect() };
        p32.inverse(
            &f(&Q[r.clone()]),
            &f(&QD[r.clone()]),
            &f(&QDD[r.clone()]),
            &mut o32,
        )
        .unwrap();
        for i in 0..N {
            let b = want[s * N + i];
            assert!(
                (o32[i] as f64 - b).abs() < 1e-3 * (1.0 + b.abs()),
                "f32 tau {} vs {b}",
                o32[i]
            );
        }
    }
}

/// The compiled path refuses an unsolved p as the candle prior does: with four Newton steps
/// (plus the final one) and the tightest tolerance (1000 f64 epsilons) the network's p is
/// not reached at some state, and both say so at that state.
#[test]
fn the_compiled_predictor_refuses_an_unsolved_momentum_as_candle_does() {
    // The trained-shape weights tripled and c = 0.5: H is then far from quadratic in p.
    let w: std::collections::BTreeMap<_, _> = model(DType::F64, 5)
        .params()
        .snapshot()
        .unwrap()
        .into_iter()
        .map(|(k, v)| (k, v.affine(3.0, 0.0).unwrap()))
        .collect();
    let build = |steps: usize| {
        let d = Delan::new(
            net(10),
            Features::Trig,
            prior(json!({"newton_steps": steps, "tolerance": 1e-15, "kinetic": 0.5})),
            &Registry::core(),
            DType::F64,
            5,
        )
        .unwrap();
        d.params().load(&w).unwrap();
        d
    };
    // A state where four steps (plus the final one) leave p unsolved: found by a search
    // over q in [-3, 3]^2, qd in [-1.5, 1.5]^2; the zero state the predictor is built at
    // converges within them.
    let (q, qd, qdd) = ([0.0072, 2.927], [-0.970, 1.435], [0.0, 0.0]);
    let d = build(4);
    let candle = d.inverse(&t(&q), &t(&qd), &t(&qdd)).unwrap_err();
    let mut pred = Predictor::<f64>::new(&Model::Delan(d)).unwrap();
    let mut out = [0.0; N];
    let ours = pred.inverse(&q, &qd, &qdd, &mut out).unwrap_err();
    for e in [&candle, &ours] {
        assert!(matches!(e, Error::Numerical { .. }), "{e:?}");
        assert!(
            e.to_string().contains("no convergence after 5 steps"),
            "{e}"
        );
    }
    // The same network with the default budget solves it, in both, to the same torque.
    let d = build(20);
    let want = host(&d.inverse(&t(&q), &t(&qd), &t(&qdd)).unwrap());
    let mut ok = Predictor::<f64>::new(&Model::Delan(d)).unwrap();
    ok.inverse(&q, &qd, &qdd, &mut out).unwrap();
    for i in 0..N {
        assert!((out[i] - want[i]).abs() < 1e-10 * (1.0 + want[i].abs()));
    }
}

/// A short training run on the character data falls, with the inverse and the combined
/// loss; the report carries the Newton solves' statistics.
#[test]
fn training_lowers_the_loss_and_reports_the_newton_residual() {
    let data = TrajectoryDataset::load_npz(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/character_data.npz"
    ))
    .unwrap();
    let (tr, _) = data.split_by_labels(&DEFAULT_TEST_LABELS).unwrap();
    let all = Samples::from_trajectories(&tr[..4]).unwrap();
    let s = all.select(&(0..600.min(all.len())).collect::<Vec<_>>());
    for fit in [Fit::Inverse, Fit::Combined] {
        let cfg = ModelConfig::Delan {
            network: net(16),
            features: Features::Trig,
            prior: prior(json!({})),
        };
        let m = Model::new(&cfg, &Registry::core(), DType::F64, 1).unwrap();
        let tc = TrainConfig {
            epochs: 15,
            batch_size: 128,
            lr: 1e-2,
            fit,
            ..TrainConfig::default()
        };
        let r = train(&m, &s, None, &tc, &mut |_| {}).unwrap();
        let (first, last) = (r.loss_history[0], *r.loss_history.last().unwrap());
        assert!(last < 0.5 * first, "{fit:?}: loss {first} -> {last}");
        let stats = m.as_delan().unwrap().prior().report().unwrap();
        assert!(stats["newton"]["solves"].as_u64().unwrap() > 0, "{stats}");
        assert!(
            stats["newton"]["largest_residual"].as_f64().unwrap() < 1e-9,
            "{stats}"
        );
    }
}

/// Settings out of range are refused naming the prior and the field.
#[test]
fn bad_settings_are_refused() {
    let r = Registry::core();
    for (bad, field) in [
        (json!({"kinetic": -1.0}), "kinetic"),
        (json!({"newton_steps": 0}), "newton_steps"),
        (json!({"newton_steps": 1000}), "newton_steps"),
        (json!({"tolerance": 0.0}), "tolerance"),
        (json!({"tolerance": 2.0}), "tolerance"),
        (json!({"width": 0}), "width"),
        (json!({"depth": 100000}), "depth"),
        (json!({"newton": 3}), "newton"),
    ] {
        let e = r.resolve(NAME, Some(&bad)).unwrap_err().to_string();
        assert!(
            e.contains(NAME) && e.contains(field),
            "{bad}: {e} names neither the prior nor '{field}'"
        );
    }
}
