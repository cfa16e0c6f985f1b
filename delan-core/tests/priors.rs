//! The shipped plug-in priors (friction, residual, black-box Lagrangian) and the prior
//! contract itself, against independent references: finite differences of the network's own
//! outputs and of the loss, the friction formula evaluated by hand, and the registry's and
//! trainer's refusals.
// Index loops over joints read like the equations they check.
#![allow(clippy::needless_range_loop)]
#[path = "common/tensors.rs"]
mod tensors;
use candle_core::{DType, Device, Tensor, Var};
use delan_core::dataset::Samples;
use delan_core::io::checkpoint;
use delan_core::predictor::Predictor;
use delan_core::prior::friction::FrictionCoefficients;
use delan_core::prior::{EnergyPrior, Forces, HeadSpec, ParamStore, Prior, PriorEntry, PriorInput};
use delan_core::train::metrics::evaluate;
use delan_core::train::{batch_loss, LossKind, Objective, TrainConfig};
use delan_core::{
    Activation, Delan, Error, Features, InverseDynamics, MassMatrixConfig, Model, ModelConfig,
    NetworkConfig, PriorConfig,
};
use proptest::prelude::*;
use tensors::{host, rows as t};
#[path = "common/samples.rs"]
mod samples;
use rand::{Rng, SeedableRng};
use serde_json::json;

fn net(n_dof: usize, activation: Activation) -> NetworkConfig {
    NetworkConfig {
        n_dof,
        width: 12,
        depth: 2,
        activation,
    }
}

const N: usize = 3;
const Q: [f64; 6] = [0.3, -1.1, 0.7, -0.4, 0.9, 2.1];
const QD: [f64; 6] = [1.2, -0.5, 0.8, 0.3, -1.7, 0.04];
const QDD: [f64; 6] = [-0.6, 2.0, 0.1, 1.4, 0.2, -0.9];

fn mass() -> MassMatrixConfig {
    MassMatrixConfig {
        diag_offset: 0.05,
        diag_shift: 0.3,
        ..Default::default()
    }
}

fn friction(stribeck: bool, offset: bool) -> PriorConfig {
    PriorConfig::new(
        "friction",
        json!({
            "base": PriorConfig::energy(mass()),
            "coulomb_velocity": 0.1,
            "stribeck_velocity": if stribeck { json!(0.3) } else { json!(null) },
            "offset": offset,
            "initial_viscous": 0.4,
            "initial_coulomb": 0.25,
            "initial_stribeck": 0.15,
            "lr_scale": 1.0,
        }),
    )
}

fn residual(join: serde_json::Value) -> PriorConfig {
    PriorConfig::new(
        "residual",
        json!({
            "base": PriorConfig::thesis(mass()),
            "join": join,
            "freeze_base": false,
            "penalty": 0.0,
            "width": 10,
            "depth": 2,
            "activation": null,
        }),
    )
}

fn blackbox() -> PriorConfig {
    let r = delan_core::Registry::core();
    r.resolve("blackbox-lagrangian", None).unwrap()
}

/// Every weight random of the order of the initial ones (so zero-initialised terms are
/// exercised too).
fn randomise(model: &dyn InverseDynamics, seed: u64) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut w = std::collections::BTreeMap::new();
    for (name, t) in model.params().snapshot().unwrap() {
        let v: Vec<f64> = (0..t.elem_count())
            .map(|_| rng.gen_range(-0.5..0.5))
            .collect();
        w.insert(
            name,
            Tensor::from_vec(v, t.shape(), &Device::Cpu)
                .unwrap()
                .to_dtype(t.dtype())
                .unwrap(),
        );
    }
    model.params().load(&w).unwrap();
}

fn model(prior: PriorConfig, act: Activation, features: Features, seed: u64) -> Delan {
    let d = Delan::new(
        net(N, act),
        features,
        prior,
        &delan_core::Registry::core(),
        DType::F64,
        seed,
    )
    .unwrap();
    randomise(&d, seed + 100);
    d
}

#[test]
fn friction_is_the_stated_formula_and_rides_on_the_base_prior() {
    for (stribeck, offset) in [(false, false), (true, true)] {
        let d = model(
            friction(stribeck, offset),
            Activation::SOFTPLUS,
            Features::Raw,
            3,
        );
        let c: FrictionCoefficients = serde_json::from_value(d.prior().report().unwrap()).unwrap();
        assert!(c.viscous.iter().chain(&c.coulomb).all(|v| *v > 0.0));
        let f = d.forces(&t(&Q, N), &t(&QD, N), &t(&QDD, N)).unwrap();
        let names: Vec<&str> = f.non_conservative.iter().map(|(n, _)| *n).collect();
        assert_eq!(
            names,
            if offset {
                vec!["friction", "offset"]
            } else {
                vec!["friction"]
            }
        );
        let tau_f = host(&f.non_conservative[0].1);
        for s in 0..2 {
            for j in 0..N {
                let qd = QD[s * N + j];
                let sign = (qd / 0.1).tanh();
                let mut want = c.viscous[j] * qd + c.coulomb[j] * sign;
                if let Some(st) = &c.stribeck {
                    want += st[j] * (-(qd / 0.3).powi(2)).exp() * sign;
                }
                let got = tau_f[s * N + j];
                assert!((got - want).abs() < 1e-12, "tau_f[{s},{j}] {got} vs {want}");
            }
        }
        if offset {
            let b = host(&f.non_conservative[1].1);
            for s in 0..2 {
                for j in 0..N {
                    assert_eq!(b[s * N + j], c.offset.as_ref().unwrap()[j]);
                }
            }
        }
        // The conservative part is the energy prior's on the same trunk and heads.
        let heads = d.heads(&t(&Q, N)).unwrap();
        let base = EnergyPrior { mass: mass() };
        let zero: Vec<delan_core::prior::NetworkOutput> = Vec::new();
        let want: Forces = base
            .forces(&PriorInput {
                q: &t(&Q, N),
                qd: &t(&QD, N),
                qdd: &t(&QDD, N),
                heads: &heads,
                networks: &zero,
                network_at: None,
            })
            .unwrap();
        assert_eq!(
            host(&f.conservative().unwrap()),
            host(&want.total().unwrap())
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]
    /// qd^T tau_f >= 0 for any coefficients and any velocity: friction only dissipates.
    #[test]
    fn friction_is_dissipative(seed in 0u64..100_000, qd in prop::collection::vec(-5.0f64..5.0, N)) {
        let d = Delan::new(net(N, Activation::Tanh), Features::Raw, friction(true, true), &delan_core::Registry::core(), DType::F64, seed).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut w = std::collections::BTreeMap::new();
        for (name, t) in d.params().snapshot().unwrap() {
            // Raw coefficients far into both tails of the softplus.
            let v: Vec<f64> = (0..t.elem_count()).map(|_| rng.gen_range(-20.0..20.0)).collect();
            w.insert(name, Tensor::from_vec(v, t.shape(), &Device::Cpu).unwrap());
        }
        d.params().load(&w).unwrap();
        let f = d.forces(&t(&Q[..N], N), &t(&qd, N), &t(&QDD[..N], N)).unwrap();
        let tau_f = host(&f.non_conservative[0].1);
        let power: f64 = tau_f.iter().zip(&qd).map(|(a, b)| a * b).sum();
        prop_assert!(power >= 0.0, "qd^T tau_f = {}", power);
    }
}

/// d2L/dqd_i dqd_j, d2L/dqd_i dq_j and dL/dq by central differences of the network's value
/// alone, then tau = M qdd + C qd - dL/dq: an independent reference for the input jets.
#[test]
fn blackbox_torque_is_the_euler_lagrange_equation_of_its_network() {
    for (act, features) in [
        (Activation::Tanh, Features::Trig),
        (Activation::SOFTPLUS, Features::Raw),
    ] {
        let d = model(blackbox(), act, features, 5);
        let l = |q: &[f64], qd: &[f64]| -> f64 {
            let z = vec![0.0; N];
            let out = d.network_outputs(&t(q, N), &t(qd, N), &t(&z, N)).unwrap();
            host(out[0].value())[0]
        };
        let (q, qd, qdd) = (&Q[..N], &QD[..N], &QDD[..N]);
        let h = 1e-4;
        let bump = |v: &[f64], i: usize, e: f64| -> Vec<f64> {
            let mut w = v.to_vec();
            w[i] += e;
            w
        };
        // dL/dqd_i as a function, by central differences.
        let dl_dqd = |q: &[f64], qd: &[f64], i: usize| -> f64 {
            (l(q, &bump(qd, i, h)) - l(q, &bump(qd, i, -h))) / (2.0 * h)
        };
        let tau = host(&d.inverse(&t(q, N), &t(qd, N), &t(qdd, N)).unwrap());
        for i in 0..N {
            let dl_dq = (l(&bump(q, i, h), qd) - l(&bump(q, i, -h), qd)) / (2.0 * h);
            let mut want = -dl_dq;
            for j in 0..N {
                let m =
                    (dl_dqd(q, &bump(qd, j, h), i) - dl_dqd(q, &bump(qd, j, -h), i)) / (2.0 * h);
                let c =
                    (dl_dqd(&bump(q, j, h), qd, i) - dl_dqd(&bump(q, j, -h), qd, i)) / (2.0 * h);
                want += m * qdd[j] + c * qd[j];
            }
            assert!(
                (tau[i] - want).abs() < 2e-5 * (1.0 + want.abs()),
                "{act} {features:?} tau[{i}]: {} vs finite differences {want}",
                tau[i]
            );
        }
        // The mass matrix is d2L/dqd2, symmetric; not positive definite by construction, so
        // the evaluation reports its smallest eigenvalue.
        let m = host(&d.mass_matrix_at(&t(q, N), &t(qd, N)).unwrap());
        for i in 0..N {
            for j in 0..N {
                assert!((m[i * N + j] - m[j * N + i]).abs() < 1e-12);
            }
        }
        assert!(!d.prior().properties().mass_matrix_pd);
    }
}

/// The black-box forces from the two Hessian-vector products (the training path) equal
/// those from the full input Hessian times qdd and qd, term by term, in f64; both
/// features, a batch of several samples.
#[test]
fn blackbox_hessian_vector_forces_equal_the_full_hessian_forces() {
    for (act, features) in [
        (Activation::Tanh, Features::Trig),
        (Activation::SOFTPLUS, Features::Raw),
    ] {
        let d = model(blackbox(), act, features, 7);
        let b = 3;
        let wave = |k: f64| -> Tensor {
            let v: Vec<f64> = (0..b * N).map(|i| ((i as f64 + k) * 0.9).sin()).collect();
            t(&v, N)
        };
        let (q, qd, qdd) = (wave(0.3), wave(1.1), wave(2.7));
        let hvp = d.forces(&q, &qd, &qdd).unwrap();
        let heads = d.heads(&q).unwrap();
        let networks = d.network_outputs(&q, &qd, &qdd).unwrap();
        let x = PriorInput {
            q: &q,
            qd: &qd,
            qdd: &qdd,
            heads: &heads,
            networks: &networks,
            network_at: Some(&d),
        };
        let full = d.prior().forces(&x).unwrap();
        for (what, a, e) in [
            ("inertial", &hvp.inertial, &full.inertial),
            ("coriolis", &hvp.coriolis, &full.coriolis),
            ("gravity", &hvp.gravity, &full.gravity),
        ] {
            let (a, e) = (host(a), host(e));
            assert_eq!(a.len(), b * N);
            for (x, y) in a.iter().zip(&e) {
                assert!(
                    (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                    "{act} {features:?} {what}: hvp {x} full {y}"
                );
            }
        }
    }
}

/// The loss's gradient with respect to every weight, the priors' own parameters included,
/// against central differences of the loss (the power term included).
#[test]
fn weight_gradients_of_every_shipped_prior_match_finite_differences() {
    let priors = [
        friction(true, true),
        residual(json!({"epochs": 0})),
        blackbox(),
    ];
    for (k, prior) in priors.into_iter().enumerate() {
        let d = model(
            prior.clone(),
            Activation::Tanh,
            Features::Trig,
            11 + k as u64,
        );
        let batch = [
            t(&Q, N),
            t(&QD, N),
            t(&QDD, N),
            t(&[0.5, -1.0, 2.0, 0.1, 0.3, -0.7], N),
        ];
        let objective = Objective {
            loss: LossKind::Normalized,
            inv_var: Tensor::new(&[[1.0, 0.5, 2.0]], &Device::Cpu).unwrap(),
            power_weight: 0.3,
            fit: delan_core::train::Fit::Inverse,
            inv_var_qdd: Tensor::ones((1, 3), DType::F64, &Device::Cpu).unwrap(),
        };
        let loss = || batch_loss(&d, &batch, &objective).unwrap();
        let grads = loss().backward().unwrap();
        let mut own = 0;
        for (name, var) in d.params().vars() {
            own += usize::from(name.starts_with("prior.") || name.starts_with("net."));
            let g = host(
                grads
                    .get(var.as_tensor())
                    .unwrap_or_else(|| panic!("{} {name} has no gradient", prior.name)),
            );
            let base = host(var.as_tensor());
            for idx in (0..base.len()).step_by((base.len() / 3).max(1)) {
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
                    "{} {name}[{idx}]: fd {fd} backward {}",
                    prior.name,
                    g[idx]
                );
            }
        }
        assert!(
            own > 0,
            "{}: its own parameters are in the store",
            prior.name
        );
    }
}

fn samples(seed: u64, len: usize) -> Samples {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut v = |s: f64| -> Vec<f64> { (0..len * N).map(|_| rng.gen_range(-s..s)).collect() };
    let (q, qd, qdd) = (v(2.0), v(2.0), v(3.0));
    samples::friction_like(N, q, qd, qdd)
}

fn quick(epochs: usize) -> TrainConfig {
    TrainConfig {
        epochs,
        batch_size: 64,
        lr: 3e-3,
        ..TrainConfig::default()
    }
}

#[test]
fn the_residual_is_zero_and_frozen_until_it_joins() {
    let data = samples(1, 256);
    for (join, frozen_epochs) in [(json!({"epochs": 3}), 3), (json!({"steps": 8}), 2)] {
        let m = Model::new(
            &ModelConfig::Delan {
                network: net(N, Activation::SOFTPLUS),
                features: Features::Raw,
                prior: residual(join.clone()),
            },
            &delan_core::Registry::core(),
            DType::F64,
            2,
        )
        .unwrap();
        let residual_weights = |m: &Model| -> Vec<Vec<f64>> {
            m.params()
                .vars()
                .filter(|(n, _)| n.starts_with("net.residual."))
                .map(|(_, v)| host(v.as_tensor()))
                .collect()
        };
        let start = residual_weights(&m);
        // 256 samples in batches of 64: 4 steps per epoch.
        delan_core::train(&m, &data, None, &quick(frozen_epochs), &mut |_| {}).unwrap();
        assert_eq!(
            residual_weights(&m),
            start,
            "{join}: residual moved before joining"
        );
        let d = m.decompose(&t(&Q, N), &t(&QD, N), &t(&QDD, N)).unwrap();
        assert!(host(&d.non_conservative[0].1).iter().all(|v| *v == 0.0));
        let m2 = Model::new(
            &ModelConfig::Delan {
                network: net(N, Activation::SOFTPLUS),
                features: Features::Raw,
                prior: residual(join.clone()),
            },
            &delan_core::Registry::core(),
            DType::F64,
            2,
        )
        .unwrap();
        delan_core::train(&m2, &data, None, &quick(frozen_epochs + 2), &mut |_| {}).unwrap();
        assert_ne!(
            residual_weights(&m2),
            start,
            "{join}: residual never joined"
        );
        let d = m2.decompose(&t(&Q, N), &t(&QD, N), &t(&QDD, N)).unwrap();
        assert!(host(&d.non_conservative[0].1).iter().any(|v| *v != 0.0));
        // Until it joined, the run with the later end trained exactly like the first one:
        // the base's weights after `frozen_epochs` do not depend on the residual.
    }
}

#[test]
fn every_shipped_prior_trains_saves_reloads_and_compiles() {
    let data = samples(3, 192);
    let registry = delan_core::Registry::core();
    for name in registry.names() {
        let prior = registry.resolve(name, None).unwrap();
        let cfg = ModelConfig::Delan {
            network: net(N, Activation::Tanh),
            features: Features::Trig,
            prior,
        };
        let m = Model::new(&cfg, &delan_core::Registry::core(), DType::F64, 4).unwrap();
        let report = delan_core::train(&m, &data, None, &quick(4), &mut |_| {}).unwrap();
        assert!(report.loss_history.iter().all(|l| l.is_finite()), "{name}");
        let dir = std::env::temp_dir().join(format!("delan-prior-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        checkpoint::save(&dir, &m, Default::default(), serde_json::Value::Null).unwrap();
        let back = checkpoint::load(&dir, &delan_core::Registry::core())
            .unwrap()
            .model;
        assert_eq!(back.config(), m.config(), "{name}");
        let (q, qd, qdd) = (t(&Q, N), t(&QD, N), t(&QDD, N));
        assert_eq!(
            host(&back.inverse(&q, &qd, &qdd).unwrap()),
            host(&m.inverse(&q, &qd, &qdd).unwrap()),
            "{name}: reloaded model differs"
        );
        let mut p = Predictor::<f64>::new(&back).unwrap();
        // Every shipped prior has a compiled path (the black-box Hamiltonian's runs its
        // Newton steps over the predictor's own network passes).
        assert!(p.is_realtime(), "{name}");
        let want = host(&m.inverse(&q, &qd, &qdd).unwrap());
        let mut tau = vec![0.0; N];
        p.inverse(&Q[..N], &QD[..N], &QDD[..N], &mut tau).unwrap();
        for (a, b) in tau.iter().zip(&want[..N]) {
            assert!(
                (a - b).abs() < 1e-10 * (1.0 + b.abs()),
                "{name}: {a} vs {b}"
            );
        }
        let metrics = evaluate(&m, &data).unwrap();
        let props = m.as_delan().unwrap().prior().properties();
        assert_eq!(
            metrics.mass_matrix_min_eigenvalue.is_some(),
            !props.mass_matrix_pd,
            "{name}"
        );
        let has_nc = !m.as_delan().unwrap().prior().non_conservative().is_empty();
        assert_eq!(metrics.non_conservative.is_some(), has_nc, "{name}");
        let json = serde_json::to_value(&metrics).unwrap();
        assert_eq!(
            json.get("non_conservative").is_some(),
            has_nc,
            "{name}: absent, not zero"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn registry_and_settings_errors_name_the_problem() {
    let r = delan_core::Registry::core();
    let e = r.resolve("frictoin", None).unwrap_err().to_string();
    assert!(
        e.contains("unknown prior 'frictoin'") && e.contains("friction"),
        "{e}"
    );
    let e = r
        .resolve("friction", Some(&json!({"stribek_velocity": 0.1})))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("stribek_velocity") && e.contains("friction"),
        "{e}"
    );
    let mut missing = r.resolve("residual", None).unwrap();
    missing.config.as_object_mut().unwrap().remove("join");
    let e = r.build(&missing).unwrap_err().to_string();
    assert!(
        e.contains("missing field `join`") && e.contains("residual"),
        "{e}"
    );
    let e = r
        .resolve("friction", Some(&json!({"coulomb_velocity": -1.0})))
        .unwrap_err()
        .to_string();
    assert!(e.contains("coulomb_velocity"), "{e}");
    let e = r
        .resolve(
            "friction",
            Some(&json!({"base": {"name": "friction", "config": r.resolve("friction", None).unwrap().config}})),
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("not conservative"), "{e}");
    let mut dup = delan_core::Registry::core();
    assert!(dup.register(delan_core::prior::energy::ENTRY).is_err());
}

/// A user prior that keeps a `Var` of its own instead of registering it: training must refuse
/// rather than silently never update it.
#[derive(Debug)]
struct Stray {
    base: EnergyPrior,
    damping: Var,
}

impl Prior for Stray {
    fn name(&self) -> &str {
        "stray"
    }
    fn config(&self) -> serde_json::Value {
        json!({})
    }
    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        self.base.heads(n)
    }
    fn forces(&self, x: &PriorInput<'_>) -> delan_core::Result<Forces> {
        let mut f = self.base.forces(x)?;
        let d =
            x.qd.broadcast_mul(&self.damping.as_tensor().unsqueeze(0)?)?;
        f.non_conservative.push(("damping", d));
        Ok(f)
    }
    fn non_conservative(&self) -> Vec<&'static str> {
        vec!["damping"]
    }
    fn mass_matrix(&self, x: &PriorInput<'_>) -> delan_core::Result<Tensor> {
        self.base.mass_matrix(x)
    }
}

#[test]
fn a_parameter_outside_the_store_is_refused_by_the_trainer() {
    let prior = Stray {
        base: EnergyPrior { mass: mass() },
        damping: Var::from_tensor(&Tensor::new(&[0.1f64, 0.1, 0.1], &Device::Cpu).unwrap())
            .unwrap(),
    };
    let d = Delan::with_prior(
        net(N, Activation::Tanh),
        Features::Raw,
        Box::new(prior),
        DType::F64,
        1,
    )
    .unwrap();
    let m = Model::Delan(d);
    let e = delan_core::train(&m, &samples(5, 64), None, &quick(1), &mut |_| {}).unwrap_err();
    assert!(matches!(e, Error::StrayParameter { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("[3]") && msg.contains("'stray'") && msg.contains("ParamStore"),
        "{msg}"
    );
    // Not built through a registry: no copy, so no predictor fallback either, and saying so.
    let e = Predictor::<f64>::new(&m).unwrap_err().to_string();
    assert!(e.contains("registry"), "{e}");
}

/// A registered user prior without a compiled path: the predictor falls back to candle at
/// batch 1, exactly, and says it is not real-time.
#[derive(Debug)]
struct Damped {
    base: EnergyPrior,
    d: Option<Tensor>,
}

impl Prior for Damped {
    fn name(&self) -> &str {
        "damped"
    }
    fn config(&self) -> serde_json::Value {
        json!({ "mass": self.base.mass })
    }
    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        self.base.heads(n)
    }
    fn register(&mut self, store: &mut ParamStore<'_>) -> delan_core::Result<()> {
        let n = store.n_dof();
        self.d = Some(store.add("d", vec![0.2; n], &[n])?);
        Ok(())
    }
    fn non_conservative(&self) -> Vec<&'static str> {
        vec!["damping"]
    }
    fn forces(&self, x: &PriorInput<'_>) -> delan_core::Result<Forces> {
        let mut f = self.base.forces(x)?;
        let d = self.d.as_ref().expect("registered");
        f.non_conservative
            .push(("damping", x.qd.broadcast_mul(&d.unsqueeze(0)?)?));
        Ok(f)
    }
    fn mass_matrix(&self, x: &PriorInput<'_>) -> delan_core::Result<Tensor> {
        self.base.mass_matrix(x)
    }
}

const DAMPED: PriorEntry = PriorEntry {
    name: "damped",
    about: "energy prior plus a learned diagonal damping (test)",
    default_config: || json!({ "mass": MassMatrixConfig::default() }),
    build: |v, _| {
        let mass: MassMatrixConfig = delan_core::prior::parse_config("damped", &v["mass"])?;
        Ok(Box::new(Damped {
            base: EnergyPrior { mass },
            d: None,
        }))
    },
};

#[test]
fn a_registered_prior_without_a_compiled_path_falls_back_to_candle() {
    let mut registry = delan_core::Registry::core();
    registry.register(DAMPED).unwrap();
    let cfg = ModelConfig::Delan {
        network: net(N, Activation::Tanh),
        features: Features::Raw,
        prior: registry.resolve("damped", None).unwrap(),
    };
    let m = Model::build(
        &cfg,
        &registry,
        DType::F64,
        delan_core::nn::params::Initializer::new(3),
    )
    .unwrap();
    delan_core::train(&m, &samples(7, 128), None, &quick(2), &mut |_| {}).unwrap();
    let mut p = Predictor::<f64>::new(&m).unwrap();
    assert!(!p.is_realtime());
    let want = host(&m.inverse(&t(&Q, N), &t(&QD, N), &t(&QDD, N)).unwrap());
    let mut tau = vec![0.0; N];
    p.inverse(&Q[..N], &QD[..N], &QDD[..N], &mut tau).unwrap();
    for (a, b) in tau.iter().zip(&want) {
        assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
    }
    // The fallback holds a copy: training the model further does not change the snapshot.
    delan_core::train(&m, &samples(8, 128), None, &quick(2), &mut |_| {}).unwrap();
    let mut again = vec![0.0; N];
    p.inverse(&Q[..N], &QD[..N], &QDD[..N], &mut again).unwrap();
    assert_eq!(tau, again);
    // Its checkpoint loads through the registry that knows it, and names it otherwise.
    let dir = std::env::temp_dir().join(format!("delan-damped-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    checkpoint::save(&dir, &m, Default::default(), serde_json::Value::Null).unwrap();
    assert!(checkpoint::load(&dir, &registry).is_ok());
    let e = checkpoint::load(&dir, &delan_core::Registry::core())
        .unwrap_err()
        .to_string();
    // No fall-back to the built-in priors: the error names the prior and what is known.
    assert!(e.contains("unknown prior 'damped'"), "{e}");
    assert!(e.contains("energy") && e.contains("friction"), "{e}");
    let e = Predictor::<f64>::from_checkpoint(&dir, &delan_core::Registry::empty())
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown prior 'damped'"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_frozen_base_stops_at_the_join_and_the_penalty_keeps_the_residual_small() {
    let data = samples(4, 256);
    let cfg = |freeze: bool, penalty: f64| ModelConfig::Delan {
        network: net(N, Activation::SOFTPLUS),
        features: Features::Raw,
        prior: PriorConfig::new(
            "residual",
            json!({
                "base": PriorConfig::energy(mass()),
                "join": {"epochs": 2},
                "freeze_base": freeze,
                "penalty": penalty,
                "width": 10,
                "depth": 1,
                "activation": null,
            }),
        ),
    };
    let base_weights = |m: &Model| -> Vec<Vec<f64>> {
        m.params()
            .vars()
            .filter(|(n, _)| !n.starts_with("net.residual."))
            .map(|(_, v)| host(v.as_tensor()))
            .collect()
    };
    let frozen = Model::new(
        &cfg(true, 0.0),
        &delan_core::Registry::core(),
        DType::F64,
        6,
    )
    .unwrap();
    delan_core::train(&frozen, &data, None, &quick(2), &mut |_| {}).unwrap();
    let at_join = base_weights(&frozen);
    // Training on from the same point: with the base frozen only nu moves.
    let frozen2 = Model::new(
        &cfg(true, 0.0),
        &delan_core::Registry::core(),
        DType::F64,
        6,
    )
    .unwrap();
    delan_core::train(&frozen2, &data, None, &quick(5), &mut |_| {}).unwrap();
    assert_eq!(
        base_weights(&frozen2),
        at_join,
        "the base moved after the join"
    );
    let free = Model::new(
        &cfg(false, 0.0),
        &delan_core::Registry::core(),
        DType::F64,
        6,
    )
    .unwrap();
    delan_core::train(&free, &data, None, &quick(5), &mut |_| {}).unwrap();
    assert_ne!(base_weights(&free), at_join);
    // A penalty shrinks nu against the same run without one.
    let size = |m: &Model| -> f64 {
        let d = m.decompose(&t(&Q, N), &t(&QD, N), &t(&QDD, N)).unwrap();
        host(&d.non_conservative[0].1).iter().map(|v| v * v).sum()
    };
    let penalised = Model::new(
        &cfg(false, 10.0),
        &delan_core::Registry::core(),
        DType::F64,
        6,
    )
    .unwrap();
    delan_core::train(&penalised, &data, None, &quick(5), &mut |_| {}).unwrap();
    assert!(
        size(&penalised) < 0.5 * size(&free),
        "{} vs {}",
        size(&penalised),
        size(&free)
    );
}

/// `--prior-config '{"join": {"epochs": 5000}}'` over the residual's default
/// `{"join": {"steps": 2000}}` switches the stage's variant (it failed as "expected map
/// with a single key" when the two were merged key by key); an unknown top-level key is
/// still named.
#[test]
fn prior_settings_switch_an_enum_variant_and_name_unknown_keys() {
    let r = delan_core::Registry::core();
    let cfg = r
        .resolve(
            "residual",
            Some(&json!({"join": {"epochs": 5000}, "freeze_base": true})),
        )
        .unwrap();
    assert_eq!(cfg.config["join"], json!({"epochs": 5000}));
    assert_eq!(cfg.config["freeze_base"], json!(true));
    let e = r
        .resolve("energy", Some(&json!({"bogus": 1})))
        .unwrap_err()
        .to_string();
    assert!(e.contains("bogus"), "{e}");
    // A nested object of several keys still merges key by key.
    let cfg = r
        .resolve("energy", Some(&json!({"mass": {"eps": 0.5}})))
        .unwrap();
    assert_eq!(cfg.config["mass"]["eps"], json!(0.5));
    assert!(cfg.config["mass"].get("diag_shift").is_some());
}

#[test]
fn an_epoch_count_is_a_budget_not_an_allocation() {
    // `--epochs 18446744073709551615` panicked with a capacity overflow and 1e15 aborted
    // allocating 8e15 bytes, both before the first epoch: the history was reserved up front.
    // The bounds table now caps a budget at MAX_STEPS (1e9 epochs, 8 GB of history if it
    // were reserved), so the largest accepted budget is the one that must not allocate,
    // and one more is refused by name before any work.
    let m = Model::new(
        &ModelConfig::Delan {
            network: net(N, Activation::SOFTPLUS),
            features: Features::Raw,
            prior: delan_core::Registry::core()
                .resolve("energy", None)
                .unwrap(),
        },
        &delan_core::Registry::core(),
        DType::F64,
        0,
    )
    .unwrap();
    let max = delan_core::bounds::MAX_STEPS;
    for over in [max + 1, usize::MAX] {
        let e =
            delan_core::train::train_until(&m, &samples(3, 64), None, &quick(over), &mut |_| {
                panic!("no epoch runs on a refused budget")
            })
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with(&format!("epochs = {over}: must be <= {max}")),
            "{e}"
        );
    }
    let mut seen = 0;
    let report = delan_core::train::train_until(&m, &samples(3, 64), None, &quick(max), &mut |e| {
        seen = e.epoch;
        e.epoch < 2
    })
    .unwrap();
    assert_eq!((seen, report.epochs, report.loss_history.len()), (2, 2, 2));
}
