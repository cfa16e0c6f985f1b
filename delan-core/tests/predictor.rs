//! The real-time predictor equals the candle model it was compiled from, never allocates
//! after construction, and refuses bad input.
#[path = "common/tensors.rs"]
mod tensors;
use candle_core::{DType, Device, Tensor};
use delan_core::predictor::Predictor;
use delan_core::{
    Activation, Error, Features, InverseDynamics, MassMatrixConfig, Model, ModelConfig,
    NetworkConfig, PriorConfig,
};
use rand::{Rng, SeedableRng};
use tensors::host;

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations;

fn configs(n: usize) -> Vec<ModelConfig> {
    let net = |activation| NetworkConfig {
        n_dof: n,
        width: 24,
        depth: 2,
        activation,
    };
    let mass = MassMatrixConfig {
        diag_offset: 0.05,
        diag_shift: 0.5,
        ..Default::default()
    };
    let no_eps = MassMatrixConfig {
        eps: 0.0,
        // Large enough that H stays well conditioned with a dead ReLU diagonal: forward
        // dynamics of an ill-conditioned H differ between any two summation orders.
        diag_offset: 0.5,
        diag_activation: Activation::Relu,
        ..Default::default()
    };
    vec![
        ModelConfig::Delan {
            network: net(Activation::SOFTPLUS),
            features: Features::Raw,
            prior: PriorConfig::energy(mass),
        },
        ModelConfig::Delan {
            network: net(Activation::Tanh),
            features: Features::Trig,
            prior: PriorConfig::thesis(mass),
        },
        ModelConfig::Delan {
            network: net(Activation::Tanh),
            features: Features::Trig,
            prior: PriorConfig::energy(MassMatrixConfig {
                separate_gravity: true,
                ..mass
            }),
        },
        ModelConfig::Delan {
            network: net(Activation::Cos),
            features: Features::Raw,
            prior: PriorConfig::energy(no_eps),
        },
        ModelConfig::Delan {
            network: net(Activation::Softplus { beta: 2.0 }),
            features: Features::Trig,
            prior: PriorConfig::thesis(no_eps),
        },
        ModelConfig::Delan {
            network: net(Activation::SOFTPLUS),
            features: Features::Raw,
            prior: PriorConfig::new(
                "friction",
                serde_json::json!({
                    "base": PriorConfig::energy(mass),
                    "coulomb_velocity": 0.05,
                    "stribeck_velocity": 0.2,
                    "offset": true,
                    "initial_viscous": 0.3,
                    "initial_coulomb": 0.2,
                    "initial_stribeck": 0.1,
                    "lr_scale": 1.0,
                }),
            ),
        },
        ModelConfig::Delan {
            network: net(Activation::Tanh),
            features: Features::Trig,
            prior: PriorConfig::new(
                "residual",
                serde_json::json!({
                    "base": PriorConfig::thesis(mass),
                    "join": {"epochs": 0},
                    "freeze_base": false,
                    "penalty": 0.0,
                    "width": 16,
                    "depth": 1,
                    "activation": null,
                }),
            ),
        },
        ModelConfig::Delan {
            network: net(Activation::Tanh),
            features: Features::Trig,
            prior: PriorConfig::new(
                "blackbox-lagrangian",
                serde_json::json!({
                    "features": null,
                    "width": null,
                    "depth": null,
                    "activation": null,
                    "forward_regularisation": 0.5,
                }),
            ),
        },
        ModelConfig::Delan {
            network: net(Activation::Tanh),
            features: Features::Trig,
            prior: PriorConfig::new(
                "blackbox-hamiltonian",
                serde_json::json!({
                    "features": null,
                    "width": null,
                    "depth": null,
                    "activation": null,
                    // c well above the random network's curvature in p: Newton's solve
                    // then converges at every random state (at c = 1 it need not).
                    "kinetic": 5.0,
                    "newton_steps": 20,
                    "tolerance": 1e-12,
                }),
            ),
        },
        ModelConfig::Ffnn {
            network: net(Activation::SOFTPLUS),
        },
    ]
}

/// Sets every weight to a random value of the order of the initial ones, so that terms that
/// start at zero (the residual's output layer, a sensor offset) are exercised too.
fn randomise(model: &Model, seed: u64) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut w = std::collections::BTreeMap::new();
    for (name, t) in model.params().snapshot().unwrap() {
        let v: Vec<f64> = (0..t.elem_count())
            .map(|_| rng.gen_range(-0.6..0.6))
            .collect();
        let r = Tensor::from_vec(v, t.shape(), &Device::Cpu)
            .unwrap()
            .to_dtype(t.dtype())
            .unwrap();
        w.insert(name, r);
    }
    model.params().load(&w).unwrap();
}

fn rel_close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

fn row(v: &[f64], dtype: DType) -> Tensor {
    Tensor::from_slice(v, (1, v.len()), &Device::Cpu)
        .unwrap()
        .to_dtype(dtype)
        .unwrap()
}

fn random_state(rng: &mut impl Rng, n: usize) -> [Vec<f64>; 4] {
    let mut v = || {
        (0..n)
            .map(|_| rng.gen_range(-2.0..2.0))
            .collect::<Vec<f64>>()
    };
    [v(), v(), v(), v()]
}

#[test]
fn f64_predictor_equals_candle_model() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    for n in [2, 7] {
        for (ci, cfg) in configs(n).iter().enumerate() {
            let model = Model::new(
                cfg,
                &delan_core::Registry::core(),
                DType::F64,
                10 + ci as u64,
            )
            .unwrap();
            randomise(&model, ci as u64);
            let mut p = Predictor::<f64>::new(&model).unwrap();
            assert!(
                p.is_realtime(),
                "{cfg:?}: shipped priors have a compiled path"
            );
            for _ in 0..10 {
                let [q, qd, qdd, tau_in] = random_state(&mut rng, n);
                let (tq, tqd, tqdd) = (
                    row(&q, DType::F64),
                    row(&qd, DType::F64),
                    row(&qdd, DType::F64),
                );
                let d = model.decompose(&tq, &tqd, &tqdd).unwrap();
                let mut tau = vec![0.0; n];
                p.inverse(&q, &qd, &qdd, &mut tau).unwrap();
                let mut comp = p.components();
                p.decompose(&q, &qd, &qdd, &mut comp).unwrap();
                for (ours, theirs, what) in [
                    (&tau, host(&d.torque), "tau"),
                    (&comp.inertial, host(&d.inertial), "inertial"),
                    (&comp.coriolis, host(&d.coriolis), "coriolis"),
                    (&comp.gravity, host(&d.gravity), "gravity"),
                ] {
                    for (a, b) in ours.iter().zip(&theirs) {
                        assert!(rel_close(*a, *b, 1e-10), "{cfg:?} {what}: {a} vs {b}");
                    }
                }
                assert_eq!(comp.parts.len(), d.non_conservative.len());
                assert_eq!(
                    p.non_conservative_parts(),
                    d.non_conservative
                        .iter()
                        .map(|(n, _)| *n)
                        .collect::<Vec<_>>()
                );
                for (ours, (name, theirs)) in comp.parts.iter().zip(&d.non_conservative) {
                    for (a, b) in ours.iter().zip(&host(theirs)) {
                        assert!(rel_close(*a, *b, 1e-10), "{cfg:?} {name}: {a} vs {b}");
                    }
                }
                if let Model::Delan(delan) = &model {
                    let affine = delan.prior().properties().affine_in_qdd;
                    let mut qdd_p = vec![0.0; n];
                    let ours = p.forward(&q, &qd, &tau_in, &mut qdd_p);
                    let theirs = delan.forward(&tq, &tqd, &row(&tau_in, DType::F64));
                    // An indefinite (black-box) mass matrix may fail to factor: then both fail.
                    let pd = delan.prior().properties().mass_matrix_pd;
                    assert_eq!(
                        ours.is_ok(),
                        theirs.is_ok(),
                        "{cfg:?}: {ours:?} vs {theirs:?}"
                    );
                    if !affine || pd {
                        assert_eq!(ours.is_ok(), affine, "{cfg:?} forward: {ours:?}");
                    }
                    if ours.is_ok() {
                        for (a, b) in qdd_p.iter().zip(&host(&theirs.unwrap())) {
                            assert!(rel_close(*a, *b, 1e-10), "{cfg:?} forward {a} vs {b}");
                        }
                    }
                    let h = host(&delan.mass_matrix(&tq).unwrap());
                    let mut hp = vec![0.0; n * n];
                    p.mass_matrix(&q, &mut hp).unwrap();
                    for (a, b) in hp.iter().zip(&h) {
                        assert!(rel_close(*a, *b, 1e-10), "H {a} vs {b}");
                    }
                    let t = host(&delan.kinetic_energy(&tq, &tqd).unwrap())[0];
                    let (tp, vp) = p.energy(&q, &qd).unwrap();
                    assert!(rel_close(tp, t, 1e-10), "T {tp} vs {t}");
                    let v = delan.potential_energy(&tq).unwrap().map(|v| host(&v)[0]);
                    assert_eq!(vp.is_some(), v.is_some());
                    if let (Some(a), Some(b)) = (vp, v) {
                        assert!(rel_close(a, b, 1e-10), "V {a} vs {b}");
                    }
                } else {
                    assert!(p.forward(&q, &qd, &tau_in, &mut vec![0.0; n]).is_err());
                }
            }
        }
    }
}

#[test]
fn f32_predictor_equals_candle_model() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    for cfg in configs(3) {
        let model = Model::new(&cfg, &delan_core::Registry::core(), DType::F32, 3).unwrap();
        randomise(&model, 3);
        let mut p = Predictor::<f32>::new(&model).unwrap();
        for _ in 0..10 {
            let [q, qd, qdd, _] = random_state(&mut rng, 3);
            let want = host(
                &model
                    .inverse(
                        &row(&q, DType::F32),
                        &row(&qd, DType::F32),
                        &row(&qdd, DType::F32),
                    )
                    .unwrap(),
            );
            let f = |v: &[f64]| v.iter().map(|x| *x as f32).collect::<Vec<f32>>();
            let mut tau = vec![0.0f32; 3];
            p.inverse(&f(&q), &f(&qd), &f(&qdd), &mut tau).unwrap();
            for (a, b) in tau.iter().zip(&want) {
                assert!(rel_close(*a as f64, *b, 1e-5), "{cfg:?}: {a} vs {b}");
            }
        }
    }
}

/// `forward_f64` of an f32 predictor (a rollout's f64 state through an f32 network) is its
/// `forward` before the final rounding: on a state that f32 holds exactly, the f64
/// accelerations rounded to f32 are the f32 ones, bit for bit, and it allocates nothing.
#[test]
fn f32_predictor_forward_f64_is_its_forward_unrounded() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for cfg in configs(3) {
        let model = Model::new(&cfg, &delan_core::Registry::core(), DType::F32, 3).unwrap();
        randomise(&model, 4);
        let mut p = Predictor::<f32>::new(&model).unwrap();
        if !p.is_lagrangian() {
            continue;
        }
        for _ in 0..10 {
            let [q, qd, _, tau] = random_state(&mut rng, 3);
            let f = |v: &[f64]| v.iter().map(|x| *x as f32).collect::<Vec<f32>>();
            let w = |v: &[f32]| v.iter().map(|x| *x as f64).collect::<Vec<f64>>();
            let (q32, qd32, tau32) = (f(&q), f(&qd), f(&tau));
            let mut qdd32 = vec![0.0f32; 3];
            let mut qdd64 = vec![0.0f64; 3];
            let a = p.forward(&q32, &qd32, &tau32, &mut qdd32);
            let (q64, qd64, tau64) = (w(&q32), w(&qd32), w(&tau32));
            let before = allocations();
            let b = p.forward_f64(&q64, &qd64, &tau64, &mut qdd64);
            // An error (a prior without forward dynamics) allocates its message.
            assert!(b.is_err() || allocations() == before, "{cfg:?} allocated");
            assert_eq!(a.is_ok(), b.is_ok(), "{cfg:?}: {a:?} vs {b:?}");
            if a.is_ok() {
                assert_eq!(qdd32, f(&qdd64), "{cfg:?}");
            }
        }
    }
}

#[test]
fn predictions_allocate_nothing_after_construction() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    for cfg in configs(7) {
        let model = Model::new(&cfg, &delan_core::Registry::core(), DType::F64, 4).unwrap();
        let mut p = Predictor::<f64>::new(&model).unwrap();
        let mut clone = p.clone();
        let states: Vec<[Vec<f64>; 4]> = (0..300).map(|_| random_state(&mut rng, 7)).collect();
        let mut tau = vec![0.0; 7];
        let mut qdd = vec![0.0; 7];
        let mut h = vec![0.0; 49];
        let mut comp = p.components();
        let affine = model
            .as_delan()
            .is_none_or(|d| d.prior().properties().affine_in_qdd);
        let before = allocations();
        for [q, qd, a, _] in &states {
            p.inverse(q, qd, a, &mut tau).unwrap();
            clone.decompose(q, qd, a, &mut comp).unwrap();
            if p.is_lagrangian() {
                // A regularised black-box mass matrix can still fail to factor: an error is
                // fine, an allocation is not.
                if affine {
                    let _ = p.forward(q, qd, &tau, &mut qdd);
                }
                p.mass_matrix(q, &mut h).unwrap();
                p.energy(q, qd).unwrap();
            }
        }
        let after = allocations();
        assert_eq!(after - before, 0, "{cfg:?} allocated");
    }
}

#[test]
fn bad_input_is_an_error_not_garbage() {
    let model = Model::new(&configs(2)[0], &delan_core::Registry::core(), DType::F64, 0).unwrap();
    let mut p = Predictor::<f64>::new(&model).unwrap();
    let mut tau = [0.0; 2];
    let e = p
        .inverse(&[0.0; 3], &[0.0; 2], &[0.0; 2], &mut tau)
        .unwrap_err();
    assert!(
        matches!(
            e,
            Error::Length {
                name: "q",
                expected: 2,
                got: 3
            }
        ),
        "{e}"
    );
    let e = p
        .inverse(&[0.0; 2], &[0.0, f64::NAN], &[0.0; 2], &mut tau)
        .unwrap_err();
    assert!(
        matches!(
            e,
            Error::NonFinite {
                name: "qd",
                index: 1
            }
        ),
        "{e}"
    );
    let e = p
        .inverse(&[0.0; 2], &[0.0; 2], &[f64::INFINITY, 0.0], &mut tau)
        .unwrap_err();
    assert!(
        matches!(
            e,
            Error::NonFinite {
                name: "qdd",
                index: 0
            }
        ),
        "{e}"
    );
    assert!(p
        .inverse(&[0.0; 2], &[0.0; 2], &[0.0; 2], &mut [0.0; 1])
        .is_err());
    assert!(p
        .forward(&[0.0; 2], &[0.0; 2], &[f64::NAN, 0.0], &mut [0.0; 2])
        .is_err());
    assert!(p.mass_matrix(&[0.0; 2], &mut [0.0; 3]).is_err());
}

#[test]
fn predictor_is_send_and_loads_from_a_checkpoint() {
    fn send<T: Send + Clone>(_: &T) {}
    let model = Model::new(&configs(2)[1], &delan_core::Registry::core(), DType::F32, 8).unwrap();
    let dir = std::env::temp_dir().join(format!("delan-predictor-ck-{}", std::process::id()));
    delan_core::io::checkpoint::save(&dir, &model, Default::default(), serde_json::Value::Null)
        .unwrap();
    let mut a = Predictor::<f64>::from_checkpoint(&dir, &delan_core::Registry::core()).unwrap();
    let mut b = Predictor::<f64>::new(&model).unwrap();
    send(&a);
    let (mut ta, mut tb) = ([0.0; 2], [0.0; 2]);
    a.inverse(&[0.3, 0.1], &[1.0, -1.0], &[0.5, 0.2], &mut ta)
        .unwrap();
    b.inverse(&[0.3, 0.1], &[1.0, -1.0], &[0.5, 0.2], &mut tb)
        .unwrap();
    assert_eq!(ta, tb);
}

/// Every kernel level this CPU runs (portable, AVX2, AVX-512) answers as the portable one
/// to 1e-12 in f64 (1e-5 in f32): inverse, decomposition, mass matrix, forward dynamics
/// and energy, for every shipped prior and the FF-NN at 2 and 7 dof, and at the
/// benchmark's 7-dof width of 128, whose padded columns fill every kernel's tile groups.
#[test]
fn every_kernel_level_answers_as_the_portable_one() {
    use delan_core::predictor::KernelLevel;
    let levels = KernelLevel::available();
    assert_eq!(levels[0], KernelLevel::Portable);
    assert_eq!(KernelLevel::best(), *levels.last().unwrap());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let wide = ModelConfig::Delan {
        network: NetworkConfig {
            n_dof: 7,
            width: 128,
            depth: 2,
            activation: Activation::SOFTPLUS,
        },
        features: Features::Raw,
        // An offset on H's diagonal keeps it well conditioned under random weights: forward
        // dynamics amplify the kernels' round-off by H's condition number.
        prior: PriorConfig::energy(MassMatrixConfig {
            diag_offset: 0.5,
            ..Default::default()
        }),
    };
    let cases = configs(2).into_iter().chain(configs(7)).chain([wide]);
    for (ci, cfg) in cases.enumerate() {
        let n = match &cfg {
            ModelConfig::Delan { network, .. } | ModelConfig::Ffnn { network } => network.n_dof,
            _ => unreachable!("delan and ffnn configs only"),
        };
        let model = Model::new(&cfg, &delan_core::Registry::core(), DType::F64, ci as u64).unwrap();
        randomise(&model, 20 + ci as u64);
        let lagrangian = matches!(model, Model::Delan(_));
        // One predictor's answers at one state, at one level: every answer but the
        // forward dynamics, then the forward dynamics (None where H does not factor).
        type Answers = (Vec<f64>, Option<Vec<f64>>);
        let answers = |p: &mut Predictor<f64>, s: &[Vec<f64>; 4]| -> Answers {
            let [q, qd, qdd, tau_in] = s;
            let mut out = vec![0.0; n];
            p.inverse(q, qd, qdd, &mut out).unwrap();
            let mut c = p.components();
            p.decompose(q, qd, qdd, &mut c).unwrap();
            out.extend(c.inertial.iter().chain(&c.coriolis).chain(&c.gravity));
            c.parts.iter().for_each(|v| out.extend(v));
            if !lagrangian {
                return (out, None);
            }
            let mut h = vec![0.0; n * n];
            p.mass_matrix(q, &mut h).unwrap();
            out.extend(h);
            let (t, v) = p.energy(q, qd).unwrap();
            out.push(t);
            out.extend(v);
            let mut qdd_p = vec![0.0; n];
            let forward = p.forward(q, qd, tau_in, &mut qdd_p).ok().map(|_| qdd_p);
            (out, forward)
        };
        let close = |got: &[f64], want: &[f64], tol: f64, what: &str| {
            assert_eq!(got.len(), want.len(), "{what}");
            for (k, (a, b)) in got.iter().zip(want).enumerate() {
                assert!(
                    rel_close(*a, *b, tol),
                    "{what}, answer {k}: {a} vs portable {b}"
                );
            }
        };
        let mut p = Predictor::<f64>::new(&model).unwrap();
        for _ in 0..4 {
            let s = random_state(&mut rng, n);
            p.set_kernel_level(KernelLevel::Portable).unwrap();
            let (want, want_fwd) = answers(&mut p, &s);
            for &level in &levels[1..] {
                p.set_kernel_level(level).unwrap();
                assert_eq!(p.kernel_level(), level);
                let (got, got_fwd) = answers(&mut p, &s);
                close(&got, &want, 1e-12, &format!("{cfg:?} at {level}"));
                // Forward dynamics solve with H, which multiplies the kernels' round-off by
                // H's condition number (about 1e3 at width 128 under random weights).
                assert_eq!(got_fwd.is_some(), want_fwd.is_some(), "{cfg:?} at {level}");
                if let (Some(g), Some(w)) = (&got_fwd, &want_fwd) {
                    close(g, w, 1e-9, &format!("{cfg:?} forward at {level}"));
                }
            }
        }
        // f32: the same levels (AVX-512 runs the AVX2 kernel there) to f32 round-off.
        let m32 = Model::new(&cfg, &delan_core::Registry::core(), DType::F32, ci as u64).unwrap();
        randomise(&m32, 20 + ci as u64);
        let mut p32 = Predictor::<f32>::new(&m32).unwrap();
        let [q, qd, qdd, _] = random_state(&mut rng, n);
        let f = |v: &[f64]| v.iter().map(|x| *x as f32).collect::<Vec<f32>>();
        let tau = |p: &mut Predictor<f32>, level| {
            p.set_kernel_level(level).unwrap();
            let mut t = vec![0.0f32; n];
            p.inverse(&f(&q), &f(&qd), &f(&qdd), &mut t).unwrap();
            t
        };
        let want = tau(&mut p32, KernelLevel::Portable);
        for &level in &levels[1..] {
            for (a, b) in tau(&mut p32, level).iter().zip(&want) {
                assert!(
                    rel_close(*a as f64, *b as f64, 1e-5),
                    "{cfg:?} f32 at {level}: {a} vs {b}"
                );
            }
        }
    }
}

/// A level the CPU lacks is refused by name, listing what it has; a level's name that
/// does not exist is refused, listing the names.
#[test]
fn a_kernel_level_the_cpu_lacks_is_an_error() {
    use delan_core::predictor::KernelLevel;
    let model = Model::new(&configs(2)[0], &delan_core::Registry::core(), DType::F64, 0).unwrap();
    let mut p = Predictor::<f64>::new(&model).unwrap();
    let have = KernelLevel::available();
    for level in KernelLevel::ALL {
        let r = p.set_kernel_level(level);
        if have.contains(&level) {
            r.unwrap();
        } else {
            let e = r.unwrap_err().to_string();
            assert!(
                e.contains(level.name()) && e.contains("available: portable"),
                "{e}"
            );
            // The predictor keeps its level.
            assert_ne!(p.kernel_level(), level);
        }
    }
    for level in KernelLevel::ALL {
        assert_eq!(level.name().parse::<KernelLevel>().unwrap(), level);
    }
    let e = "sse9".parse::<KernelLevel>().unwrap_err().to_string();
    assert!(
        e.contains("sse9") && e.contains("portable, avx2, avx512"),
        "{e}"
    );
}

/// The forward-trained FF-NN (`ffnn-forward`, (q, qd, tau) -> qdd) compiles too: its
/// `forward` equals the candle model's to 1e-12 in f64 without allocating, and asking it
/// for inverse dynamics is an error that says what it is.
#[test]
fn a_forward_ffnn_answers_forward_and_refuses_inverse() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let net = NetworkConfig {
        n_dof: 7,
        width: 32,
        depth: 2,
        activation: Activation::Tanh,
    };
    let model = Model::new(
        &ModelConfig::FfnnForward { network: net },
        &delan_core::Registry::core(),
        DType::F64,
        1,
    )
    .unwrap();
    randomise(&model, 2);
    let mut p = Predictor::<f64>::new(&model).unwrap();
    let states: Vec<[Vec<f64>; 4]> = (0..50).map(|_| random_state(&mut rng, 7)).collect();
    let mut qdd = vec![0.0; 7];
    let mut answers = Vec::with_capacity(states.len());
    let before = allocations();
    for [q, qd, tau, _] in &states {
        p.forward(q, qd, tau, &mut qdd).unwrap();
        answers.push(qdd.clone());
    }
    // One allocation per pushed clone, none in the predictor.
    assert_eq!(allocations() - before, states.len());
    for ([q, qd, tau, _], got) in states.iter().zip(&answers) {
        let want = host(
            &model
                .forward(
                    &row(q, DType::F64),
                    &row(qd, DType::F64),
                    &row(tau, DType::F64),
                )
                .unwrap(),
        );
        for (g, w) in got.iter().zip(&want) {
            assert!(rel_close(*g, *w, 1e-12), "{g} vs {w}");
        }
    }
    let e = p
        .inverse(&states[0][0], &states[0][1], &states[0][2], &mut qdd)
        .unwrap_err();
    assert!(e.to_string().contains("no inverse dynamics"), "{e}");
}
