//! Datasets, checkpoints and training: real data, round trips, error cases.
use candle_core::{DType, Device, Tensor};
use delan_core::dataset::{Samples, TrajectoryDataset, DEFAULT_TEST_LABELS};
use delan_core::io::checkpoint::{self, Normalisation};
use delan_core::train::{train, EarlyStopping, LossKind, TrainConfig};
use delan_core::{
    Activation, Error, Features, InverseDynamics, MassMatrixConfig, Model, ModelConfig,
    NetworkConfig, PriorConfig,
};
use std::path::{Path, PathBuf};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("delan-core-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn dataset() -> TrajectoryDataset {
    TrajectoryDataset::load_npz(DATA).unwrap()
}

fn small(n_dof: usize) -> NetworkConfig {
    NetworkConfig {
        n_dof,
        width: 16,
        depth: 2,
        activation: Activation::SOFTPLUS,
    }
}

fn configs() -> Vec<ModelConfig> {
    let mass = MassMatrixConfig::default();
    vec![
        ModelConfig::Delan {
            network: small(2),
            features: Features::Raw,
            prior: PriorConfig::energy(mass),
        },
        ModelConfig::Delan {
            network: small(2),
            features: Features::Trig,
            prior: PriorConfig::thesis(MassMatrixConfig {
                diag_offset: 0.1,
                diag_shift: 2.0,
                ..mass
            }),
        },
        ModelConfig::Ffnn { network: small(2) },
    ]
}

fn quick(epochs: usize) -> TrainConfig {
    TrainConfig {
        epochs,
        batch_size: 256,
        lr: 3e-3,
        ..TrainConfig::default()
    }
}

#[test]
fn shipped_character_dataset_loads_with_ground_truth() {
    let d = dataset();
    assert_eq!(d.n_dof, 2);
    assert_eq!(d.trajectories.len(), 20);
    let total: usize = d.trajectories.iter().map(|t| t.len()).sum();
    assert_eq!(total, 2913);
    let (train, test) = d.split_by_labels(&DEFAULT_TEST_LABELS).unwrap();
    assert_eq!(train.len(), 17);
    let test = Samples::from_trajectories(&test).unwrap();
    assert_eq!(test.len(), 135 + 172 + 147);
    // tau = m + c + g holds in the file; a loader that shuffled fields would break it.
    let (m, c, g) = test.truth.as_ref().unwrap();
    for i in 0..test.tau.len() {
        assert!((test.tau[i] - (m[i] + c[i] + g[i])).abs() < 1e-12);
    }
    let e = d.get("e").unwrap();
    assert_eq!(e.truth.as_ref().unwrap().h.as_ref().unwrap().len(), 135 * 4);
}

#[test]
fn selecting_joints_keeps_their_columns_and_truth() {
    let d = dataset();
    let all = Samples::from_trajectories(&[d.get("e").unwrap()]).unwrap();
    let one = all.select_joints(&[1]).unwrap();
    assert_eq!((one.n_dof, one.len()), (1, all.len()));
    let col = |v: &[f64]| v.chunks(2).map(|r| r[1]).collect::<Vec<_>>();
    assert_eq!(one.q, col(&all.q));
    assert_eq!(one.qdd, col(&all.qdd));
    assert_eq!(one.tau, col(&all.tau));
    let (m, c, g) = one.truth.as_ref().unwrap();
    for i in 0..one.len() {
        assert!((one.tau[i] - (m[i] + c[i] + g[i])).abs() < 1e-12);
    }
    assert_eq!(all.select_joints(&[0, 1]).unwrap().tau, all.tau);
    for bad in [&[][..], &[2]] {
        let e = all.select_joints(bad).unwrap_err().to_string();
        assert!(e.contains("outside the samples' joints 0..2"), "{e}");
    }
}

#[test]
fn random_split_is_seeded_and_disjoint() {
    let d = dataset();
    let (a, ta) = d.split_random(6, 11).unwrap();
    let (b, _) = d.split_random(6, 11).unwrap();
    let (c, _) = d.split_random(6, 12).unwrap();
    let labels =
        |v: &[&delan_core::Trajectory]| v.iter().map(|t| t.label.clone()).collect::<Vec<_>>();
    assert_eq!(labels(&a), labels(&b));
    assert_ne!(labels(&a), labels(&c));
    assert_eq!(a.len() + ta.len(), 20);
    assert!(labels(&a).iter().all(|l| !labels(&ta).contains(l)));
    assert!(d.split_random(0, 1).is_err());
    assert!(d.split_random(20, 1).is_err());
    assert!(d.split_by_labels(&["e", "nope"]).is_err());

    // Recorded repetitions `a#0`, `a#3` are selected by their base label.
    let mut rec = d.clone();
    for (i, t) in rec.trajectories.iter_mut().enumerate() {
        t.label = format!("{}#{i}", t.label);
    }
    let (tr, te) = rec.split_by_labels(&["e", "q"]).unwrap();
    assert_eq!(labels(&te), ["e#8", "q#19"]);
    assert_eq!(tr.len(), 18);
}

#[test]
fn appended_samples_equal_the_samples_of_both_trajectories() {
    let data = dataset();
    let (a, b) = (data.get("a").unwrap(), data.get("b").unwrap());
    let mut s = Samples::from_trajectories(&[a]).unwrap();
    s.append(&Samples::from_trajectories(&[b]).unwrap())
        .unwrap();
    assert_eq!(s, Samples::from_trajectories(&[a, b]).unwrap());
    // Truth survives only where both sides have it.
    let mut no_truth = Samples::from_trajectories(&[a]).unwrap();
    no_truth.truth = None;
    s.append(&no_truth).unwrap();
    assert!(s.truth.is_none());
    let other = Samples {
        n_dof: 3,
        q: vec![0.0; 3],
        qd: vec![0.0; 3],
        qdd: vec![0.0; 3],
        tau: vec![0.0; 3],
        truth: None,
    };
    let e = s.append(&other).unwrap_err().to_string();
    assert!(e.contains("3 joints, expected 2"), "{e}");
}

#[test]
fn column_variance_is_the_population_variance_per_column() {
    // Columns [1, 3] and [2, 6]: variances 1 and 4.
    let v = delan_core::dataset::column_variance(&[1.0, 2.0, 3.0, 6.0], 2);
    assert_eq!(v, vec![1.0, 4.0]);
}

fn write_npz(path: &Path, members: &[(&str, Tensor)]) {
    Tensor::write_npz(members, path).unwrap();
}

fn arr(rows: usize, cols: usize, v: f64) -> Tensor {
    Tensor::full(v, (rows, cols), &Device::Cpu).unwrap()
}

#[test]
fn bad_dataset_files_get_errors_naming_the_problem() {
    let dir = tmp("bad-npz");
    let missing = TrajectoryDataset::load_npz(dir.join("nothing.npz")).unwrap_err();
    assert!(matches!(missing, Error::Io { .. }), "{missing}");

    let garbage = dir.join("garbage.npz");
    std::fs::write(&garbage, b"this is not a zip archive").unwrap();
    let e = TrajectoryDataset::load_npz(&garbage).unwrap_err();
    assert!(matches!(e, Error::Npz { .. }), "{e}");

    let short = dir.join("short.npz");
    write_npz(
        &short,
        &[
            ("a/q", arr(5, 2, 0.1)),
            ("a/qd", arr(4, 2, 0.1)),
            ("a/qdd", arr(5, 2, 0.1)),
            ("a/tau", arr(5, 2, 0.1)),
        ],
    );
    let e = TrajectoryDataset::load_npz(&short).unwrap_err().to_string();
    assert!(
        e.contains("'a'") && e.contains("'qd'") && e.contains("4 samples"),
        "{e}"
    );

    let nan = dir.join("nan.npz");
    let mut tau = vec![0.5; 10];
    tau[7] = f64::NAN;
    write_npz(
        &nan,
        &[
            ("x/q", arr(5, 2, 0.1)),
            ("x/qd", arr(5, 2, 0.1)),
            ("x/qdd", arr(5, 2, 0.1)),
            (
                "x/tau",
                Tensor::from_vec(tau, (5, 2), &Device::Cpu).unwrap(),
            ),
        ],
    );
    let e = TrajectoryDataset::load_npz(&nan).unwrap_err().to_string();
    assert!(
        e.contains("'x'") && e.contains("'tau'") && e.contains("sample 3"),
        "{e}"
    );

    let no_tau = dir.join("no_tau.npz");
    write_npz(
        &no_tau,
        &[
            ("x/q", arr(5, 2, 0.1)),
            ("x/qd", arr(5, 2, 0.1)),
            ("x/qdd", arr(5, 2, 0.1)),
        ],
    );
    let e = TrajectoryDataset::load_npz(&no_tau)
        .unwrap_err()
        .to_string();
    assert!(e.contains("'tau'") && e.contains("missing"), "{e}");

    let unnamed = dir.join("unnamed.npz");
    write_npz(&unnamed, &[("q", arr(5, 2, 0.1))]);
    let e = TrajectoryDataset::load_npz(&unnamed).unwrap_err();
    assert!(matches!(e, Error::Dataset { .. }), "{e}");
}

#[test]
fn checkpoint_round_trip_rebuilds_identical_model() {
    let d = dataset();
    let (tr, te) = d.split_by_labels(&DEFAULT_TEST_LABELS).unwrap();
    let train_s = Samples::from_trajectories(&tr).unwrap();
    let test_s = Samples::from_trajectories(&te).unwrap();
    for (i, cfg) in configs().iter().enumerate() {
        for dtype in [DType::F32, DType::F64] {
            let model = Model::new(cfg, &delan_core::Registry::core(), dtype, 5).unwrap();
            train(&model, &train_s, None, &quick(2), &mut |_| {}).unwrap();
            let dir = tmp(&format!("ck-{i}-{dtype:?}"));
            checkpoint::save(
                &dir,
                &model,
                Normalisation::default(),
                serde_json::json!({"t": 1}),
            )
            .unwrap();
            let ck = checkpoint::load(&dir, &delan_core::Registry::core()).unwrap();
            assert_eq!(ck.config.model, *cfg);
            let a = delan_core::train::metrics::predict(&model, &test_s).unwrap();
            let b = delan_core::train::metrics::predict(&ck.model, &test_s).unwrap();
            assert_eq!(a.torque, b.torque, "{cfg:?} {dtype:?}");
            assert_eq!(a.coriolis, b.coriolis);
            // A freshly seeded model of the same structure differs: the weights came from disk.
            let fresh = Model::new(cfg, &delan_core::Registry::core(), dtype, 5).unwrap();
            let c = delan_core::train::metrics::predict(&fresh, &test_s).unwrap();
            assert_ne!(a.torque, c.torque);
        }
    }
}

#[test]
fn checkpoint_mismatch_and_corruption_are_errors() {
    let model = Model::new(&configs()[0], &delan_core::Registry::core(), DType::F32, 1).unwrap();
    let dir = tmp("ck-mismatch");
    checkpoint::save(
        &dir,
        &model,
        Normalisation::default(),
        serde_json::Value::Null,
    )
    .unwrap();
    let e = checkpoint::load_expecting(&dir, &delan_core::Registry::core(), 7, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("2 joints, expected 7"), "{e}");
    let e = checkpoint::load_expecting(&dir, &delan_core::Registry::core(), 2, Some("thesis"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("'energy', expected 'thesis'"), "{e}");
    assert!(
        checkpoint::load_expecting(&dir, &delan_core::Registry::core(), 2, Some("energy")).is_ok()
    );

    // Weights of another structure.
    let other = Model::new(
        &ModelConfig::Ffnn { network: small(2) },
        &delan_core::Registry::core(),
        DType::F32,
        1,
    )
    .unwrap();
    let dir2 = tmp("ck-other");
    checkpoint::save(
        &dir2,
        &other,
        Normalisation::default(),
        serde_json::Value::Null,
    )
    .unwrap();
    std::fs::copy(
        dir2.join(checkpoint::WEIGHTS_FILE),
        dir.join(checkpoint::WEIGHTS_FILE),
    )
    .unwrap();
    // The weights hash in config.json catches the swap before any tensor is read.
    let e = checkpoint::load(&dir, &delan_core::Registry::core()).unwrap_err();
    assert!(
        matches!(e, Error::Checkpoint { .. })
            && (e.to_string().contains("SHA-256") || e.to_string().contains("bytes, more than")),
        "{e}"
    );

    std::fs::write(dir.join(checkpoint::CONFIG_FILE), "{ not json").unwrap();
    assert!(checkpoint::load(&dir, &delan_core::Registry::core())
        .unwrap_err()
        .to_string()
        .contains("invalid JSON"));
    std::fs::remove_file(dir2.join(checkpoint::WEIGHTS_FILE)).unwrap();
    assert!(checkpoint::load(&dir2, &delan_core::Registry::core())
        .unwrap_err()
        .to_string()
        .contains("missing weights"));
}

#[test]
fn same_seed_gives_identical_losses_and_training_learns() {
    let d = dataset();
    let (tr, _) = d.split_by_labels(&DEFAULT_TEST_LABELS).unwrap();
    let s = Samples::from_trajectories(&tr).unwrap();
    let cfg = &configs()[0];
    let run = |seed: u64| {
        let m = Model::new(cfg, &delan_core::Registry::core(), DType::F32, seed).unwrap();
        let mut tc = quick(30);
        tc.seed = seed;
        train(&m, &s, None, &tc, &mut |_| {}).unwrap().loss_history
    };
    let (a, b, c) = (run(3), run(3), run(4));
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert!(
        a.last().unwrap() * 20.0 < a[0],
        "loss barely fell: {} -> {}",
        a[0],
        a.last().unwrap()
    );
}

#[test]
fn early_stopping_restores_the_best_weights() {
    let d = dataset();
    let (tr, _) = d.split_by_labels(&DEFAULT_TEST_LABELS).unwrap();
    let (val, fit) = tr.split_at(3);
    let fit = Samples::from_trajectories(fit).unwrap();
    let val = Samples::from_trajectories(val).unwrap();
    let m = Model::new(&configs()[2], &delan_core::Registry::core(), DType::F32, 0).unwrap();
    let mut tc = quick(400);
    tc.lr = 5e-2; // noisy enough that validation error goes up and down
    tc.early_stopping = Some(EarlyStopping {
        every: 5,
        patience: 3,
    });
    let r = train(&m, &fit, Some(&val), &tc, &mut |_| {}).unwrap();
    let best = r
        .validation_history
        .iter()
        .map(|e| e.1)
        .fold(f64::INFINITY, f64::min);
    let now = r.validation.as_ref().unwrap().torque_mse;
    assert!(
        (now - best).abs() <= 1e-9 * best,
        "restored {now}, best {best}"
    );
    assert!(r.epochs < 400, "never stopped early");
}

/// Under a forward fit, early stopping watches the validation *acceleration* error: the
/// recorded history is evaluate_forward's acceleration MSE (not the torque MSE), and the
/// restored weights are its best; the forward FF-NN trains the same way.
#[test]
fn forward_fit_early_stopping_watches_the_acceleration_error() {
    use delan_core::train::metrics::{evaluate, evaluate_forward};
    use delan_core::train::Fit;
    let d = dataset();
    let (tr, _) = d.split_by_labels(&DEFAULT_TEST_LABELS).unwrap();
    let (val, fit) = tr.split_at(3);
    let fit = Samples::from_trajectories(fit).unwrap();
    let val = Samples::from_trajectories(val).unwrap();
    let mut tc = quick(200);
    tc.lr = 3e-2; // noisy enough that the validation error goes up and down
    tc.fit = Fit::Forward;
    tc.early_stopping = Some(EarlyStopping {
        every: 5,
        patience: 3,
    });
    for cfg in [
        configs()[0].clone(),
        ModelConfig::FfnnForward { network: small(2) },
    ] {
        let m = Model::new(&cfg, &delan_core::Registry::core(), DType::F64, 0).unwrap();
        let r = train(&m, &fit, Some(&val), &tc, &mut |_| {}).unwrap();
        let best = r
            .validation_history
            .iter()
            .map(|e| e.1)
            .fold(f64::INFINITY, f64::min);
        let now = evaluate_forward(&m, &val).unwrap().acceleration_mse;
        assert!(
            (now - best).abs() <= 1e-9 * best,
            "{}: restored {now}, best {best}",
            cfg.kind()
        );
        if m.has_inverse() {
            // The torque error is a different number: what was watched is the forward one.
            let torque = evaluate(&m, &val).unwrap().torque_mse;
            assert!(
                (torque - best).abs() > 1e-6 * best,
                "torque {torque} = {best}"
            );
        } else {
            assert!(
                r.validation.is_none(),
                "a forward FF-NN reports no torque metrics"
            );
        }
    }
}

#[test]
fn non_finite_loss_stops_with_the_epoch_named() {
    let d = dataset();
    let (tr, _) = d.split_by_labels(&DEFAULT_TEST_LABELS).unwrap();
    let mut s = Samples::from_trajectories(&tr).unwrap();
    s.tau.iter_mut().for_each(|t| *t *= 1e25); // finite in f64, overflows once squared in f32
    let m = Model::new(&configs()[0], &delan_core::Registry::core(), DType::F32, 0).unwrap();
    let e = train(&m, &s, None, &quick(3), &mut |_| {}).unwrap_err();
    assert!(matches!(e, Error::NonFiniteLoss { epoch: 1, .. }), "{e}");
}

#[test]
fn out_of_range_configuration_is_rejected() {
    let bad_net = NetworkConfig {
        width: 0,
        ..small(2)
    };
    // One setting out of range: the error names it and the value given.
    match Model::new(
        &ModelConfig::Ffnn { network: bad_net },
        &delan_core::Registry::core(),
        DType::F32,
        0,
    ) {
        Err(Error::Invalid { field, value, .. }) => assert_eq!((&*field, &*value), ("width", "0")),
        other => panic!("expected Error::Invalid for width 0, got {other:?}"),
    }
    let bad_mass = MassMatrixConfig {
        eps: -1.0,
        ..Default::default()
    };
    let cfg = ModelConfig::Delan {
        network: small(2),
        features: Features::Raw,
        prior: PriorConfig::energy(bad_mass),
    };
    assert!(matches!(
        Model::new(&cfg, &delan_core::Registry::core(), DType::F32, 0),
        Err(Error::Config(_))
    ));
    let lin = MassMatrixConfig {
        diag_activation: Activation::Linear,
        ..Default::default()
    };
    let cfg = ModelConfig::Delan {
        network: small(2),
        features: Features::Raw,
        prior: PriorConfig::thesis(lin),
    };
    assert!(
        Model::new(&cfg, &delan_core::Registry::core(), DType::F32, 0)
            .unwrap_err()
            .to_string()
            .contains("non-negative")
    );
    let m = Model::new(&configs()[0], &delan_core::Registry::core(), DType::F32, 0).unwrap();
    let s = Samples::from_trajectories(&[dataset().get("a").unwrap()]).unwrap();
    for tc in [
        TrainConfig {
            lr: 0.0,
            ..quick(1)
        },
        TrainConfig {
            epochs: 0,
            ..quick(1)
        },
        TrainConfig {
            batch_size: 0,
            ..quick(1)
        },
        TrainConfig {
            weight_decay: -1.0,
            ..quick(1)
        },
    ] {
        let field = match train(&m, &s, None, &tc, &mut |_| {}) {
            Err(Error::Invalid { field, .. }) => field,
            other => panic!("{tc:?}: expected Error::Invalid, got {other:?}"),
        };
        assert!(
            ["lr", "epochs", "batch_size", "weight_decay"].contains(&&*field),
            "{field}"
        );
    }
    let _ = LossKind::Mse;
    assert_eq!(m.n_dof(), 2);
}
