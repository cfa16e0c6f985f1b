//! The baseline model kinds in delan-control: `rne-residual` (nominal RNE + GP on its
//! error) against the plain RNE and the data, and every kind learning online in the
//! control loop.
use delan_control::Catalog;
use delan_control::{run_online, ModelKind, OnlineConfig};
use delan_core::io::checkpoint::{self, Normalisation};
use delan_core::learners::kinds::FitInput;
use delan_core::learners::FitControl;
use delan_core::model::fit_kind;
use delan_core::train::metrics::{evaluate, predict};
use delan_core::{Samples, TrajectoryDataset};
use serde_json::json;

fn data() -> (Samples, Samples) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");
    let ds = TrajectoryDataset::load_npz(path).unwrap();
    let take = |labels: &[&str]| {
        let t: Vec<_> = labels.iter().map(|l| ds.get(l).unwrap()).collect();
        let s = Samples::from_trajectories(&t).unwrap();
        s.select(&(0..s.len()).step_by(3).collect::<Vec<_>>())
    };
    (take(&["a", "b", "c", "d"]), take(&["e", "q"]))
}

#[test]
fn rne_residual_corrects_a_wrong_nominal_model_and_round_trips() {
    let r = Catalog::builtin().registry;
    let (train, test) = data();
    let input = FitInput {
        train: &train,
        validation: None,
        seed: 0,
        control: &FitControl::new(),
    };
    let fit = |perturbation: f64| {
        let settings = r
            .resolve_model(
                "rne-residual",
                Some(&json!({
                    "perturbation": perturbation,
                    "perturbation_seed": 4,
                    "residual": {"fit": {"hyper_subset": 150, "max_iters": 15}}
                })),
            )
            .unwrap();
        fit_kind(&r, "rne-residual", &settings, &input).unwrap()
    };
    // The exact URDF: the data are its dynamics, so the residual has nothing to learn.
    let exact = evaluate(&fit(0.0), &test).unwrap();
    assert!(
        exact.torque_mse < 1e-4,
        "exact nominal: {}",
        exact.torque_mse
    );
    // A 30 % wrong nominal model: RNE alone is far off, the GP removes most of its error.
    let wrong = fit(0.3);
    let with_gp = evaluate(&wrong, &test).unwrap().torque_mse;
    let mut rne = delan_control::feedforward::Rne::perturbed("two-link", 0.3, 4).unwrap();
    let n = 2;
    let mut tau = [0.0; 2];
    let mut rne_err = 0.0;
    for s in 0..test.len() {
        let r = s * n..(s + 1) * n;
        use delan_control::feedforward::FeedForward;
        rne.inverse(
            &test.q[r.clone()],
            &test.qd[r.clone()],
            &test.qdd[r.clone()],
            &mut tau,
        )
        .unwrap();
        rne_err += tau
            .iter()
            .zip(&test.tau[r])
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>();
    }
    rne_err /= test.len() as f64;
    assert!(
        with_gp < rne_err / 10.0,
        "RNE + GP {with_gp} vs RNE alone {rne_err}"
    );
    let dir = std::env::temp_dir().join(format!("delan-rne-residual-{}", std::process::id()));
    checkpoint::save(&dir, &wrong, Normalisation::default(), json!({})).unwrap();
    let back = checkpoint::load(&dir, &r).unwrap();
    assert_eq!(
        predict(&wrong, &test).unwrap().torque,
        predict(&back.model, &test).unwrap().torque
    );
    // Data of another robot is refused, naming both joint counts.
    let settings = r
        .resolve_model("rne-residual", Some(&json!({"robot": "wam7"})))
        .unwrap();
    let e = fit_kind(&r, "rne-residual", &settings, &input)
        .unwrap_err()
        .to_string();
    assert!(e.contains("2 joints") && e.contains('7'), "{e}");
    let e = r
        .resolve_model("rne-residual", Some(&json!({"robot": "r2d2"})))
        .unwrap_err()
        .to_string();
    assert!(e.contains("r2d2"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_kind_learns_online_in_the_control_loop() {
    let mut cfg = OnlineConfig {
        train: vec!["a".into(), "b".into()],
        test: vec!["e".into()],
        iterations: 1,
        data: concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz").into(),
        ..OnlineConfig::default()
    };
    cfg.model = ModelKind::Pd;
    let pd = run_online(&cfg, &Catalog::builtin())
        .unwrap()
        .test
        .tracking_error;
    for kind in ["gpr", "svr", "lwpr", "rne-residual"] {
        cfg.model = kind.parse().unwrap();
        cfg.learner.baseline = match kind {
            "gpr" => json!({"online_window": 300, "fit": {"hyper_subset": 150, "max_iters": 10}}),
            "svr" => json!({"online_window": 300}),
            "rne-residual" => json!({"perturbation": 0.3, "residual": {"online_window": 300,
                "fit": {"hyper_subset": 150, "max_iters": 10}}}),
            _ => json!({}),
        };
        let r = run_online(&cfg, &Catalog::builtin()).unwrap();
        assert!(
            r.trainer_failures.is_empty(),
            "{kind}: {:?}",
            r.trainer_failures
        );
        assert!(r.model_swaps > 0, "{kind}: no model was swapped in");
        assert!(
            r.test.tracking_error < pd,
            "{kind}: tracking {} vs PD {pd}",
            r.test.tracking_error
        );
    }
    // An unknown kind is refused before anything runs, listing the known ones.
    cfg.model = "gp".parse().unwrap();
    let e = run_online(&cfg, &Catalog::builtin())
        .unwrap_err()
        .to_string();
    assert!(e.contains("'gp'") && e.contains("gpr"), "{e}");
}
