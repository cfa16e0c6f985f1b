//! The network's derivatives against independent references, in f64: central finite
//! differences of the network's own outputs and of the loss.
#[path = "common/tensors.rs"]
mod tensors;
use candle_core::{DType, Device, Tensor, Var};
use delan_core::prior::PriorConfig;
use delan_core::train::{batch_loss, LossKind, Objective};
use delan_core::{Activation, Delan, Features, InverseDynamics, MassMatrixConfig, NetworkConfig};
use tensors::{host, rows as t};

fn net(n_dof: usize, activation: Activation) -> NetworkConfig {
    NetworkConfig {
        n_dof,
        width: 16,
        depth: 2,
        activation,
    }
}

fn priors() -> Vec<PriorConfig> {
    let mass = MassMatrixConfig {
        diag_offset: 0.05,
        diag_shift: 0.3,
        ..Default::default()
    };
    let separate = MassMatrixConfig {
        separate_gravity: true,
        ..mass
    };
    vec![
        PriorConfig::thesis(mass),
        PriorConfig::energy(mass),
        PriorConfig::energy(separate),
    ]
}

fn models() -> Vec<Delan> {
    let mut out = Vec::new();
    for (i, act) in [Activation::SOFTPLUS, Activation::Tanh, Activation::Cos]
        .into_iter()
        .enumerate()
    {
        for prior in priors() {
            for features in [Features::Raw, Features::Trig] {
                out.push(
                    Delan::new(
                        net(3, act),
                        features,
                        prior.clone(),
                        &delan_core::Registry::core(),
                        DType::F64,
                        7 + i as u64,
                    )
                    .unwrap(),
                );
            }
        }
    }
    out
}

const Q: [f64; 6] = [0.3, -1.1, 0.7, -0.4, 0.9, 2.1];
const QD: [f64; 6] = [1.2, -0.5, 0.8, 0.3, -1.7, 0.4];
const QDD: [f64; 6] = [-0.6, 2.0, 0.1, 1.4, 0.2, -0.9];

#[test]
fn layer_chain_jacobian_matches_central_differences() {
    let h = 1e-6;
    for model in models() {
        let q = t(&Q, 3);
        let heads = model.heads(&q).unwrap();
        for (hi, head) in heads.iter().enumerate() {
            let jac = host(&head.jac); // (n, b, w)
            let w = head.value.dim(1).unwrap();
            for k in 0..3 {
                let mut qp = Q;
                let mut qm = Q;
                for b in 0..2 {
                    qp[b * 3 + k] += h;
                    qm[b * 3 + k] -= h;
                }
                let vp = host(&model.heads(&t(&qp, 3)).unwrap()[hi].value);
                let vm = host(&model.heads(&t(&qm, 3)).unwrap()[hi].value);
                for b in 0..2 {
                    for j in 0..w {
                        let fd = (vp[b * w + j] - vm[b * w + j]) / (2.0 * h);
                        let an = jac[(k * 2 + b) * w + j];
                        assert!(
                            (fd - an).abs() < 1e-7 * (1.0 + an.abs()),
                            "head {hi} d/dq{k} out {j}: fd {fd} analytic {an}"
                        );
                    }
                }
            }
        }
    }
}

/// c_i = sum_jk (dH_ij/dq_k - 1/2 dH_jk/dq_i) qd_j qd_k with dH/dq from differences of H.
#[test]
fn coriolis_matches_finite_differences_of_mass_matrix() {
    let h = 1e-6;
    let n = 3;
    for model in models() {
        let c = host(
            &model
                .forces(&t(&Q, n), &t(&QD, n), &t(&QDD, n))
                .unwrap()
                .coriolis,
        );
        let mut dh = vec![vec![0.0; 2 * n * n]; n]; // dh[k][b, i, j]
        for (k, dhk) in dh.iter_mut().enumerate() {
            let (mut qp, mut qm) = (Q, Q);
            for b in 0..2 {
                qp[b * n + k] += h;
                qm[b * n + k] -= h;
            }
            let hp = host(&model.mass_matrix(&t(&qp, n)).unwrap());
            let hm = host(&model.mass_matrix(&t(&qm, n)).unwrap());
            for e in 0..2 * n * n {
                dhk[e] = (hp[e] - hm[e]) / (2.0 * h);
            }
        }
        for b in 0..2 {
            let qd = &QD[b * n..(b + 1) * n];
            for i in 0..n {
                let mut ci = 0.0;
                for j in 0..n {
                    for k in 0..n {
                        let dhij_k = dh[k][b * n * n + i * n + j];
                        let dhjk_i = dh[i][b * n * n + j * n + k];
                        ci += (dhij_k - 0.5 * dhjk_i) * qd[j] * qd[k];
                    }
                }
                let an = c[b * n + i];
                assert!(
                    (ci - an).abs() < 1e-6 * (1.0 + an.abs()),
                    "c[{b},{i}]: fd {ci} analytic {an}"
                );
            }
        }
    }
}

#[test]
fn energy_prior_gravity_is_gradient_of_potential_and_power_is_energy_rate() {
    let n = 3;
    let prior = PriorConfig::energy(MassMatrixConfig::default());
    let model = Delan::new(
        net(n, Activation::SOFTPLUS),
        Features::Raw,
        prior,
        &delan_core::Registry::core(),
        DType::F64,
        3,
    )
    .unwrap();
    // Along q(t) = q0 + qd0 t + 1/2 qdd0 t^2: d/dt (T + V) at t = 0 equals qd^T (H qdd + c + g).
    let e = |s: f64| -> Vec<f64> {
        let q: Vec<f64> = (0..6)
            .map(|i| Q[i] + QD[i] * s + 0.5 * QDD[i] * s * s)
            .collect();
        let qd: Vec<f64> = (0..6).map(|i| QD[i] + QDD[i] * s).collect();
        let tk = host(&model.kinetic_energy(&t(&q, n), &t(&qd, n)).unwrap());
        let v = host(&model.potential_energy(&t(&q, n)).unwrap().unwrap());
        tk.iter().zip(&v).map(|(a, b)| a + b).collect()
    };
    let h = 1e-6;
    let (ep, em) = (e(h), e(-h));
    let power = host(&model.power(&t(&Q, n), &t(&QD, n), &t(&QDD, n)).unwrap());
    for b in 0..2 {
        let fd = (ep[b] - em[b]) / (2.0 * h);
        assert!(
            (fd - power[b]).abs() < 1e-6 * (1.0 + fd.abs()),
            "dE/dt fd {fd} vs {}",
            power[b]
        );
    }
}

#[test]
fn weight_gradients_match_finite_differences_of_the_loss() {
    let n = 3;
    for model in models().into_iter().step_by(3) {
        let (q, qd, qdd) = (t(&Q, n), t(&QD, n), t(&QDD, n));
        let tau = t(&[0.5, -1.0, 2.0, 0.1, 0.3, -0.7], n);
        let inv_var = Tensor::new(&[[1.0, 0.5, 2.0]], &Device::Cpu).unwrap();
        let objective = Objective {
            loss: LossKind::Normalized,
            inv_var,
            power_weight: 0.3,
            fit: delan_core::train::Fit::Inverse,
            inv_var_qdd: Tensor::ones((1, 3), DType::F64, &Device::Cpu).unwrap(),
        };
        let batch = [q.clone(), qd.clone(), qdd.clone(), tau.clone()];
        let loss = || batch_loss(&model, &batch, &objective).unwrap();
        let grads = loss().backward().unwrap();
        for (name, var) in model.params().vars() {
            let g = host(
                grads
                    .get(var.as_tensor())
                    .unwrap_or_else(|| panic!("{name} has no gradient")),
            );
            let base = host(var.as_tensor());
            // A few entries per tensor keep the test fast while touching every parameter.
            for idx in (0..base.len()).step_by((base.len() / 4).max(1)) {
                let h = 1e-6;
                let set = |v: f64| {
                    let mut w = base.clone();
                    w[idx] = v;
                    var.set(&Tensor::from_vec(w, var.shape(), &Device::Cpu).unwrap())
                        .unwrap();
                };
                set(base[idx] + h);
                let lp = loss().to_scalar::<f64>().unwrap();
                set(base[idx] - h);
                let lm = loss().to_scalar::<f64>().unwrap();
                set(base[idx]);
                let fd = (lp - lm) / (2.0 * h);
                assert!(
                    (fd - g[idx]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "{name}[{idx}]: fd {fd} backward {}",
                    g[idx]
                );
            }
        }
    }
    let _ = Var::zeros(1, DType::F64, &Device::Cpu);
}

#[test]
fn forward_dynamics_inverts_inverse_dynamics() {
    let n = 3;
    for model in models() {
        let tau = model.inverse(&t(&Q, n), &t(&QD, n), &t(&QDD, n)).unwrap();
        let qdd = host(&model.forward(&t(&Q, n), &t(&QD, n), &tau).unwrap());
        for (a, b) in qdd.iter().zip(QDD) {
            assert!((a - b).abs() < 1e-10 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }
}

#[test]
fn structural_decomposition_equals_three_evaluation_definition() {
    let n = 3;
    for model in models() {
        let (q, qd, qdd) = (t(&Q, n), t(&QD, n), t(&QDD, n));
        let d = model.decompose(&q, &qd, &qdd).unwrap();
        let zero = qd.zeros_like().unwrap();
        let g = host(&model.inverse(&q, &zero, &zero).unwrap());
        let c: Vec<f64> = host(&model.inverse(&q, &qd, &zero).unwrap())
            .iter()
            .zip(&g)
            .map(|(a, b)| a - b)
            .collect();
        let m: Vec<f64> = host(&model.inverse(&q, &zero, &qdd).unwrap())
            .iter()
            .zip(&g)
            .map(|(a, b)| a - b)
            .collect();
        for (x, y) in [
            (host(&d.gravity), g),
            (host(&d.coriolis), c),
            (host(&d.inertial), m),
        ] {
            for (a, b) in x.iter().zip(&y) {
                assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()));
            }
        }
    }
}

mod spd {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
        /// H is symmetric positive definite for any weights (seed) and any q, with a
        /// smallest eigenvalue of at least eps (+ offset^2 from the diagonal of L).
        #[test]
        fn mass_matrix_is_spd(seed in 0u64..10_000, relu in any::<bool>(), q in prop::collection::vec(-6.0f64..6.0, 4)) {
            let mass = MassMatrixConfig {
                diag_activation: if relu { Activation::Relu } else { Activation::SOFTPLUS },
                eps: 1e-3,
                ..Default::default()
            };
            let model = Delan::new(net(4, Activation::Tanh), Features::Raw, PriorConfig::energy(mass), &delan_core::Registry::core(), DType::F64, seed).unwrap();
            let h = host(&model.mass_matrix(&t(&q, 4)).unwrap());
            for i in 0..4 {
                for j in 0..4 {
                    prop_assert_eq!(h[i * 4 + j], h[j * 4 + i]);
                }
            }
            // x^T H x >= eps |x|^2 for a spread of directions.
            for d in 0..16u32 {
                let x: Vec<f64> = (0..4).map(|i| ((d * 7 + i * 3) as f64).sin()).collect();
                let xx: f64 = x.iter().map(|v| v * v).sum();
                let xhx: f64 = (0..4).flat_map(|i| (0..4).map(move |j| (i, j))).map(|(i, j)| x[i] * h[i * 4 + j] * x[j]).sum();
                prop_assert!(xhx >= 1e-3 * xx * (1.0 - 1e-9), "x^T H x = {} < eps |x|^2 = {}", xhx, 1e-3 * xx);
            }
        }
    }
}
