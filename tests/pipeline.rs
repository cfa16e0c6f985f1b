//! The whole chain through public API, crate to crate: delan-sim's two-link arm tracks
//! cosines under PD in delan-control, which records the run to MCAP; delan-core's one
//! dataset entry point reads the recording back; DeLaN trains on it, is saved, reloaded and
//! compiled into the real-time predictor; and that predictor, as the feed-forward of the
//! control loop, tracks the trajectories it was trained on better than PD alone.
use candle_core::{DType, Device, Tensor};
use delan::control::feedforward::FeedForward;
use delan::control::Catalog;
use delan::control::{run_online_with, Hooks, ModelKind, OnlineConfig, TrajectoryKind};
use delan::core::dataset::{load, LoadOptions, Samples};
use delan::core::io::checkpoint;
use delan::core::nn::params::Initializer;
use delan::core::predictor::Predictor;
use delan::core::train::TrainConfig;
use delan::core::{InverseDynamics, Model, ModelConfig, NetworkConfig, Registry};

/// The compiled predictor as the loop's feed-forward.
struct Compiled(Predictor<f64>);

impl FeedForward for Compiled {
    fn inverse(
        &mut self,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        tau: &mut [f64],
    ) -> delan::control::Result<()> {
        Ok(self.0.inverse(q, qd, qdd, tau)?)
    }
}

fn scratch(tag: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("delan-pipeline-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// PD on the two-link arm over cos_0 and cos_1 at 1x (4 s each), tested on cos_0 at 1.5x.
fn pd_run() -> OnlineConfig {
    OnlineConfig {
        trajectories: TrajectoryKind::Cosine,
        train: vec!["cos_0".into(), "cos_1".into()],
        test: vec!["cos_0@1.5".into()],
        model: ModelKind::Pd,
        iterations: 1,
        cosine_duration: 4.0,
        ..OnlineConfig::default()
    }
}

#[test]
fn recorded_pd_run_trains_a_delan_whose_predictor_beats_pd_in_the_loop() {
    let dir = scratch("chain");
    let recording = dir.join("pd.mcap");
    let mut cfg = pd_run();
    cfg.record = Some(recording.clone());
    let pd = run_online_with(&cfg, &Catalog::builtin(), Hooks::default()).unwrap();

    // Executions 0, 1: the training pass; 2, 3: the test phase over the training
    // trajectories (the same motion again under PD); 4: cos_0 at 1.5x. Whole trajectories:
    // train on the training pass, test on the faster cosine.
    let data = load(&[recording], &LoadOptions::default()).unwrap().dataset;
    assert_eq!(
        data.labels(),
        ["cos_0#0", "cos_1#1", "cos_0#2", "cos_1#3", "cos_0@1.5#4"]
    );
    let pick = |labels: &[&str]| {
        let ts: Vec<_> = labels.iter().map(|l| data.get(l).unwrap()).collect();
        Samples::from_trajectories(&ts).unwrap()
    };
    let (train, test) = (pick(&["cos_0#0", "cos_1#1"]), pick(&["cos_0@1.5#4"]));

    let registry = Registry::core();
    let config = ModelConfig::Delan {
        network: NetworkConfig {
            n_dof: 2,
            width: 32,
            depth: 2,
            activation: delan::core::Activation::SOFTPLUS,
        },
        features: delan::core::Features::Raw,
        prior: registry.resolve("energy", None).unwrap(),
    };
    let model = Model::build(&config, &registry, DType::F64, Initializer::new(0)).unwrap();
    let budget = TrainConfig {
        epochs: 150,
        lr: 3e-3,
        ..TrainConfig::default()
    };
    delan::core::train(&model, &train, None, &budget, &mut |_| {}).unwrap();
    let test_mse = delan::core::train::metrics::evaluate(&model, &test)
        .unwrap()
        .torque_mse;
    let zero_mse = test.tau.iter().map(|t| t * t).sum::<f64>() / test.len() as f64;
    assert!(
        test_mse < 0.2 * zero_mse,
        "learned: test MSE {test_mse} vs {zero_mse} for zero torque"
    );

    // Saved and reloaded, compiled: the predictor answers what candle answers.
    let ck = dir.join("ck");
    checkpoint::save(&ck, &model, Default::default(), serde_json::Value::Null).unwrap();
    let reloaded = checkpoint::load(&ck, &registry).unwrap().model;
    let mut predictor = Predictor::<f64>::new(&reloaded).unwrap();
    assert!(predictor.is_realtime());
    let rows = |v: &[f64]| Tensor::from_slice(v, (test.len(), 2), &Device::Cpu).unwrap();
    let want: Vec<f64> = model
        .inverse(&rows(&test.q), &rows(&test.qd), &rows(&test.qdd))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let mut tau = [0.0; 2];
    for s in 0..test.len() {
        let r = 2 * s..2 * s + 2;
        predictor
            .inverse(
                &test.q[r.clone()],
                &test.qd[r.clone()],
                &test.qdd[r.clone()],
                &mut tau,
            )
            .unwrap();
        for j in 0..2 {
            assert!((tau[j] - want[2 * s + j]).abs() <= 1e-10 * (1.0 + want[2 * s + j].abs()));
        }
    }

    // In the loop: PD plus the learned feed-forward against PD alone.
    let learned = run_online_with(
        &pd_run(),
        &Catalog::builtin(),
        Hooks {
            feedforward: Some(Box::new(Compiled(predictor))),
            ..Hooks::default()
        },
    )
    .unwrap();
    assert_eq!(learned.realtime.deadline_misses, 0);
    for (label, with) in &learned.train.per_trajectory {
        let without = pd.train.per_trajectory[label];
        assert!(
            *with < 0.5 * without,
            "{label}: tracking error {with} with the learned feed-forward, {without} PD alone"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
