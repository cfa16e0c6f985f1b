//! Model kinds (GPR, SVR, LWPR) through the common model interface: fitted on character
//! data, evaluated without a decomposition (absent, not zero), saved and reloaded with
//! bit-equal predictions, compiled into an allocation-free predictor; online forms; and the
//! errors bad settings, bad checkpoints and decomposition requests get.
use candle_core::{DType, Device, Tensor};
use delan_core::io::checkpoint::{self, Normalisation};
use delan_core::learners::kinds::FitInput;
use delan_core::learners::FitControl;
use delan_core::model::fit_kind;
use delan_core::predictor::Predictor;
use delan_core::train::metrics::{evaluate, predict};
use delan_core::{Error, InverseDynamics, Registry, Samples, TrajectoryDataset};
use serde_json::json;
use std::path::PathBuf;

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("delan-kinds-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Every third sample of characters a-d (train), of g (validation) and e (test).
fn data() -> (Samples, Samples, Samples) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");
    let ds = TrajectoryDataset::load_npz(path).unwrap();
    let take = |labels: &[&str]| {
        let t: Vec<_> = labels.iter().map(|l| ds.get(l).unwrap()).collect();
        let s = Samples::from_trajectories(&t).unwrap();
        let idx: Vec<usize> = (0..s.len()).step_by(3).collect();
        s.select(&idx)
    };
    (take(&["a", "b", "c", "d"]), take(&["g"]), take(&["e"]))
}

/// Small, fast settings of each shipped kind.
fn small(kind: &str) -> serde_json::Value {
    let o = match kind {
        "gpr" => json!({"fit": {"hyper_subset": 150, "max_iters": 15}}),
        "svr" => {
            json!({"fit": {"c_grid": [10.0], "epsilon_grid": [0.01], "gamma_grid": [0.2, 0.8]}})
        }
        "lwpr" => json!({"fit": {"passes": 3}}),
        other => panic!("{other}"),
    };
    delan_core::Registry::core()
        .resolve_model(kind, Some(&o))
        .unwrap()
}

fn total_variance(s: &Samples) -> f64 {
    s.tau_variance().iter().sum()
}

#[test]
fn every_kind_fits_saves_reloads_and_predicts_in_real_time() {
    let registry = delan_core::Registry::core();
    let (train, val, test) = data();
    assert!(
        test.truth.is_some(),
        "the character data has the decomposition"
    );
    for kind in ["gpr", "svr", "lwpr"] {
        let settings = small(kind);
        let input = FitInput {
            train: &train,
            validation: Some(&val),
            seed: 3,
            control: &FitControl::new(),
        };
        let model = fit_kind(&registry, kind, &settings, &input).unwrap();
        assert!(!model.has_decomposition());
        let m = evaluate(&model, &test).unwrap();
        // It learned: far below predicting the mean torque.
        assert!(
            m.torque_mse < 0.2 * total_variance(&test),
            "{kind}: test MSE {} vs variance {}",
            m.torque_mse,
            total_variance(&test)
        );
        // No decomposition: absent, not zero, although the data has the ground truth.
        assert_eq!(m.inertial_mse, None, "{kind}");
        assert_eq!(m.coriolis_mse, None, "{kind}");
        assert_eq!(m.gravity_mse, None, "{kind}");
        assert!(m.non_conservative.is_none());
        let q = Tensor::from_slice(&test.q[..2], (1, 2), &Device::Cpu).unwrap();
        match model.decompose(&q, &q, &q) {
            Err(Error::NoDecomposition { kind: k, .. }) => assert_eq!(k, kind),
            other => panic!("{kind}: decomposition gave {other:?}"),
        }

        // Round trip: bit-equal predictions from the reloaded checkpoint.
        let dir = tmp(kind);
        checkpoint::save(&dir, &model, Normalisation::default(), json!({})).unwrap();
        assert!(dir.join(checkpoint::STATE_FILE).exists());
        assert!(!dir.join(checkpoint::WEIGHTS_FILE).exists());
        let ck = checkpoint::load(&dir, &registry).unwrap();
        assert_eq!(ck.config.model.kind(), kind);
        assert_eq!(ck.config.model, model.config());
        let a = predict(&model, &test).unwrap().torque;
        let b = predict(&ck.model, &test).unwrap().torque;
        assert_eq!(a, b, "{kind}: reloaded predictions differ");

        // The real-time predictor: the same numbers, no allocation, no decomposition.
        let mut p = Predictor::<f64>::new(&ck.model).unwrap();
        assert!(p.is_realtime() && !p.is_lagrangian());
        assert_eq!(p.baseline_kind(), Some(kind));
        let mut tau = [0.0; 2];
        let before = allocations();
        for s in 0..test.len() {
            let r = 2 * s..2 * s + 2;
            p.inverse(
                &test.q[r.clone()],
                &test.qd[r.clone()],
                &test.qdd[r],
                &mut tau,
            )
            .unwrap();
            assert_eq!(&tau[..], &a[2 * s..2 * s + 2], "{kind}: sample {s}");
        }
        assert_eq!(allocations() - before, 0, "{kind}: the predictor allocated");
        let mut c = p.components();
        assert!(matches!(
            p.decompose(&test.q[..2], &test.qd[..2], &test.qdd[..2], &mut c),
            Err(Error::NoDecomposition { .. })
        ));
        assert!(matches!(
            p.mass_matrix(&test.q[..2], &mut [0.0; 4]),
            Err(Error::NoDecomposition { .. })
        ));
        // f32 inputs through the f64 model.
        let q32 = Tensor::from_slice(&test.q[..4], (2, 2), &Device::Cpu)
            .unwrap()
            .to_dtype(DType::F32)
            .unwrap();
        assert_eq!(model.inverse(&q32, &q32, &q32).unwrap().dtype(), DType::F32);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn gpr_variance_is_exposed_and_grows_away_from_the_data() {
    let registry = delan_core::Registry::core();
    let (train, _, test) = data();
    let input = FitInput {
        train: &train,
        validation: None,
        seed: 0,
        control: &FitControl::new(),
    };
    let model = fit_kind(&registry, "gpr", &small("gpr"), &input).unwrap();
    let mut fitted = model.as_baseline().unwrap().fitted();
    let x: Vec<f64> = [&test.q[..2], &test.qd[..2], &test.qdd[..2]].concat();
    let (mut near, mut far) = ([0.0; 2], [0.0; 2]);
    assert!(fitted.variance(&x, &mut near));
    let x_far: Vec<f64> = x.iter().map(|v| v + 50.0).collect();
    assert!(fitted.variance(&x_far, &mut far));
    for j in 0..2 {
        assert!(
            near[j] > 0.0 && far[j] > 10.0 * near[j],
            "joint {j}: {near:?} {far:?}"
        );
    }
    // SVR has no variance.
    let svr = fit_kind(&registry, "svr", &small("svr"), &input).unwrap();
    assert!(!svr.as_baseline().unwrap().fitted().variance(&x, &mut near));
}

#[test]
fn online_forms_learn_from_executed_trajectories() {
    let registry = delan_core::Registry::core();
    let (train, _, test) = data();
    let half = train.len() / 2;
    let first = train.select(&(0..half).collect::<Vec<_>>());
    let second = train.select(&(half..train.len()).collect::<Vec<_>>());
    let mut overrides = json!({"online_window": 400});
    for kind in ["gpr", "svr", "lwpr"] {
        if kind == "lwpr" {
            overrides = json!({});
        }
        let mut settings = small(kind);
        delan_core::prior::registry::merge(&mut settings, &overrides);
        let entry = registry.model_entry(kind).unwrap();
        let mut form = (entry.online)(&settings, 2, 1).unwrap();
        assert!(
            form.snapshot().is_err(),
            "{kind}: a model before any sample"
        );
        form.add(&first).unwrap();
        form.add(&second).unwrap();
        let fitted = form.snapshot().unwrap();
        let model =
            delan_core::Model::Baseline(delan_core::model::BaselineModel::new(fitted).unwrap());
        let m = evaluate(&model, &test).unwrap();
        assert!(
            m.torque_mse < 0.3 * total_variance(&test),
            "{kind} online: test MSE {} vs variance {}",
            m.torque_mse,
            total_variance(&test)
        );
    }
}

#[test]
fn bad_settings_kinds_and_checkpoints_are_named() {
    let registry = delan_core::Registry::core();
    let msg = |r: Result<serde_json::Value, Error>| r.unwrap_err().to_string();
    let e = msg(registry.resolve_model("gpr", Some(&json!({"fit": {"max_iters": 0}}))));
    assert!(e.contains("max_iters"), "{e}");
    let e = msg(registry.resolve_model("svr", Some(&json!({"fit": {"c_grid": [-1.0]}}))));
    assert!(e.contains("c_grid"), "{e}");
    let e = msg(registry.resolve_model("lwpr", Some(&json!({"bogus": 1}))));
    assert!(e.contains("bogus"), "{e}");
    let e = msg(registry.resolve_model("svr", Some(&json!({"online_window": 1}))));
    assert!(e.contains("online_window"), "{e}");
    // Counts that size a kernel matrix or a solver's history are bounded before anything is
    // allocated (issue 32: 2^64 - 1 overflowed a capacity, 1e12 aborted on allocation).
    for (kind, settings, field) in [
        (
            "gpr",
            json!({"online_window": u64::MAX}),
            "gpr.online_window",
        ),
        (
            "gpr",
            json!({"online_window": 1_000_000_000_000u64}),
            "gpr.online_window",
        ),
        (
            "gpr",
            json!({"fit": {"lbfgs_memory": u64::MAX}}),
            "gpr.lbfgs_memory",
        ),
        (
            "gpr",
            json!({"fit": {"max_exact": 20_001}}),
            "gpr.max_exact",
        ),
        (
            "gpr",
            json!({"fit": {"hyper_subset": 1e8 as u64}}),
            "gpr.hyper_subset",
        ),
        (
            "gpr",
            json!({"fit": {"sparse": {"inducing": 1e9 as u64, "selection": "random", "kmeans_iters": 5}}}),
            "gpr.sparse.inducing",
        ),
        (
            "svr",
            json!({"online_window": u64::MAX}),
            "svr.online_window",
        ),
        (
            "svr",
            json!({"fit": {"max_train": u64::MAX}}),
            "svr.max_train",
        ),
    ] {
        let e = msg(registry.resolve_model(kind, Some(&settings)));
        assert!(
            e.contains(field) && e.contains("must be <="),
            "{kind} {settings}: {e}"
        );
    }
    // The bound itself is allowed.
    registry
        .resolve_model("gpr", Some(&json!({"online_window": 20_000})))
        .unwrap();
    match registry.model_entry("gp") {
        Err(Error::UnknownModel { name, known }) => {
            assert_eq!(name, "gp");
            assert!(known.contains("gpr") && known.contains("lwpr"), "{known}");
        }
        other => panic!("{other:?}"),
    }
    let mut r = delan_core::Registry::core();
    assert!(
        r.register_model(delan_core::learners::GPR).is_err(),
        "a taken name"
    );

    // A checkpoint: of another kind than expected, of an unregistered kind, damaged.
    let (train, _, _) = data();
    let input = FitInput {
        train: &train,
        validation: None,
        seed: 0,
        control: &FitControl::new(),
    };
    let model = fit_kind(&registry, "lwpr", &small("lwpr"), &input).unwrap();
    let dir = tmp("bad");
    checkpoint::save(&dir, &model, Normalisation::default(), json!({})).unwrap();
    let e = checkpoint::load_expecting(&dir, &registry, 2, Some("gpr"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("'lwpr'") && e.contains("'gpr'"), "{e}");
    let e = checkpoint::load_expecting(&dir, &registry, 7, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("2 joints"), "{e}");
    let e = checkpoint::load(&dir, &Registry::empty())
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown model kind 'lwpr'"), "{e}");
    let state = dir.join(checkpoint::STATE_FILE);
    let mut bytes = std::fs::read(&state).unwrap();
    let k = bytes.len() / 2;
    bytes[k] ^= 0x10;
    std::fs::write(&state, &bytes).unwrap();
    let e = checkpoint::load(&dir, &registry).unwrap_err().to_string();
    assert!(e.contains("SHA-256") && e.contains("model.state"), "{e}");
    std::fs::remove_file(&state).unwrap();
    let e = checkpoint::load(&dir, &registry).unwrap_err().to_string();
    assert!(e.contains("missing model state"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every kind counts the steps it announced, and a cancel (from another thread, as Python's
/// Ctrl-C poller does) ends its fit with Error::Cancelled before the last step.
#[test]
fn every_kind_reports_its_steps_and_stops_when_cancelled() {
    let registry = delan_core::Registry::core();
    let (train, val, _) = data();
    for kind in ["gpr", "svr", "lwpr"] {
        let settings = small(kind);
        let control = FitControl::new();
        let input = FitInput {
            train: &train,
            validation: Some(&val),
            seed: 3,
            control: &control,
        };
        fit_kind(&registry, kind, &settings, &input).unwrap();
        let (done, total) = control.progress();
        // gpr: 2 joints x (search + factor); svr: 2 joints x 2 grid points + the refit;
        // lwpr: 3 passes.
        let expected = match kind {
            "gpr" => 4,
            "svr" => 5,
            _ => 3,
        };
        assert_eq!((done, total), (expected, expected), "{kind}");

        // Cancelled before it starts: no model, the error says so.
        let control = FitControl::new();
        control.cancel();
        let input = FitInput {
            control: &control,
            ..input
        };
        assert!(
            matches!(
                fit_kind(&registry, kind, &settings, &input),
                Err(Error::Cancelled)
            ),
            "{kind}"
        );

        // Cancelled by a watcher once the first step is done: no model comes back.
        let control = FitControl::new();
        let input = FitInput {
            control: &control,
            ..input
        };
        let out = std::thread::scope(|s| {
            s.spawn(|| {
                while control.progress().0 < 1 {
                    std::thread::yield_now();
                }
                control.cancel();
            });
            fit_kind(&registry, kind, &settings, &input)
        });
        // Cancelled, however far it got: on a loaded machine the watcher may be scheduled only
        // as the last step ends (which checks too), so how early is not asserted here; the
        // Python tests time it.
        assert!(matches!(out, Err(Error::Cancelled)), "{kind}: {out:?}");
        let (done, total) = control.progress();
        assert!(done >= 1 && done <= total, "{kind}: {done} of {total}");
    }
}
