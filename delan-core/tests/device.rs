//! The path a GPU takes (`--device cuda|metal`: candle ops instead of the fused CPU kernels,
//! [`delan_core::device::composed_ops`]), run on the CPU against the fused kernels: every
//! shipped prior and the FF-NN train to the same losses and weights, in f64. What it does not
//! cover is the device itself: no GPU has run this (the README says so).
use candle_core::DType;
use delan_core::dataset::Samples;
#[path = "common/samples.rs"]
mod samples;
use delan_core::device::composed_ops;
use delan_core::nn::params::Initializer;
use delan_core::{
    train, Activation, Features, InverseDynamics, MassMatrixConfig, Model, ModelConfig,
    NetworkConfig, PriorConfig, Registry, TrainConfig,
};

const N: usize = 3;

fn samples(len: usize) -> Samples {
    let v = |k: f64, s: f64| -> Vec<f64> {
        (0..len * N)
            .map(|i| ((i as f64 * 0.37 + k) * 1.9).sin() * s)
            .collect()
    };
    samples::friction_like(N, v(0.1, 2.0), v(0.7, 2.0), v(1.3, 3.0))
}

/// (loss history, every weight) after a few epochs.
fn run(config: &ModelConfig, registry: &Registry) -> (Vec<f64>, Vec<f64>) {
    let model = Model::build(config, registry, DType::F64, Initializer::new(4)).unwrap();
    let cfg = TrainConfig {
        epochs: 4,
        batch_size: 32,
        lr: 3e-3,
        ..TrainConfig::default()
    };
    let report = train(&model, &samples(96), None, &cfg, &mut |_| {}).unwrap();
    let weights = model
        .params()
        .snapshot()
        .unwrap()
        .values()
        .flat_map(|t| t.flatten_all().unwrap().to_vec1::<f64>().unwrap())
        .collect();
    (report.loss_history, weights)
}

#[test]
fn the_gpu_path_trains_as_the_fused_cpu_kernels_do() {
    let registry = delan_core::Registry::core();
    let network = |activation| NetworkConfig {
        n_dof: N,
        width: 12,
        depth: 2,
        activation,
    };
    let mut configs: Vec<(String, ModelConfig)> = registry
        .names()
        .into_iter()
        .map(|name| {
            (
                name.to_string(),
                ModelConfig::Delan {
                    network: network(Activation::SOFTPLUS),
                    features: Features::Raw,
                    prior: registry.resolve(name, None).unwrap(),
                },
            )
        })
        .collect();
    configs.push((
        "energy, tanh, trig, jax mass".into(),
        ModelConfig::Delan {
            network: network(Activation::Tanh),
            features: Features::Trig,
            // A shifted diagonal and a gravity trunk of its own.
            prior: PriorConfig::energy(MassMatrixConfig::PUBLIC_JAX),
        },
    ));
    configs.push((
        "ffnn".into(),
        ModelConfig::Ffnn {
            network: network(Activation::SOFTPLUS),
        },
    ));
    for (name, config) in &configs {
        let fused = run(config, &registry);
        let composed = composed_ops(|| run(config, &registry));
        for (what, (a, e)) in [
            ("loss", (&fused.0, &composed.0)),
            ("weights", (&fused.1, &composed.1)),
        ] {
            assert_eq!(a.len(), e.len(), "{name} {what}");
            for (x, y) in a.iter().zip(e) {
                assert!(
                    (x - y).abs() <= 1e-9 * (1.0 + y.abs()),
                    "{name} {what}: fused {x} composed {y}"
                );
            }
        }
        // The losses moved: the comparison is of training, not of two initial states.
        assert!(fused.0.last() < fused.0.first(), "{name}: {:?}", fused.0);
    }
}
