//! Training-step time (loss, backward, optimiser update) at batch 512 in f32 for the
//! configurations the speed figures are about, as medians; with `--profile NAME STEPS`
//! it runs only that configuration's steps (for `perf record` or `valgrind --tool=callgrind`).
//!
//! ```text
//! cargo bench -p delan-core --bench train_step                      # medians, all configs
//! cargo bench -p delan-core --bench train_step -- --profile jax 400 # one config, for perf
//! ```
use candle_core::{DType, Device, Tensor};
use delan_core::nn::params::{InitScheme, Initializer};
use delan_core::train::optim::{Optimizer, OptimizerKind};
use delan_core::train::{batch_loss, LossKind, Objective};
use delan_core::{
    Activation, Features, InverseDynamics, MassMatrixConfig, Model, ModelConfig, NetworkConfig,
    PriorConfig, Registry,
};
use std::hint::black_box;
use std::time::Instant;

// The allocator of the `delan` binary, so the figures are the binary's.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

struct Case {
    name: &'static str,
    config: ModelConfig,
    init: InitScheme,
    optimizer: OptimizerKind,
    loss: LossKind,
}

fn net(n_dof: usize, width: usize, activation: Activation) -> NetworkConfig {
    NetworkConfig {
        n_dof,
        width,
        depth: 2,
        activation,
    }
}

fn cases() -> Vec<Case> {
    let jax_mass = MassMatrixConfig::PUBLIC_JAX;
    let delan = |n, w, act, features, prior| ModelConfig::Delan {
        network: net(n, w, act),
        features,
        prior,
    };
    let energy = || PriorConfig::energy(MassMatrixConfig::default());
    let blackbox = || {
        Registry::core()
            .resolve("blackbox-lagrangian", None)
            .expect("registered")
    };
    let torch = |name, config| Case {
        name,
        config,
        init: InitScheme::Xavier,
        optimizer: OptimizerKind::Adam,
        loss: LossKind::Mse,
    };
    vec![
        Case {
            name: "jax",
            config: delan(
                2,
                64,
                Activation::Tanh,
                Features::Trig,
                PriorConfig::energy(jax_mass),
            ),
            init: InitScheme::Lecun,
            optimizer: OptimizerKind::Adamw,
            loss: LossKind::Normalized,
        },
        torch(
            "torch",
            delan(2, 64, Activation::SOFTPLUS, Features::Raw, energy()),
        ),
        torch(
            "7dof_64x2",
            delan(7, 64, Activation::SOFTPLUS, Features::Raw, energy()),
        ),
        torch(
            "7dof_64x2_ffnn",
            ModelConfig::Ffnn {
                network: net(7, 64, Activation::SOFTPLUS),
            },
        ),
        torch(
            "7dof_128x2",
            delan(7, 128, Activation::SOFTPLUS, Features::Raw, energy()),
        ),
        torch(
            "blackbox_2dof_64x2",
            delan(2, 64, Activation::SOFTPLUS, Features::Raw, blackbox()),
        ),
        torch(
            "blackbox_7dof_64x2",
            delan(7, 64, Activation::SOFTPLUS, Features::Raw, blackbox()),
        ),
    ]
}

/// A deterministic batch of `b` samples: [q, qd, qdd, tau].
fn batch(b: usize, n: usize) -> [Tensor; 4] {
    let v: Vec<Tensor> = (0..4)
        .map(|k| {
            let v: Vec<f32> = (0..b * n)
                .map(|i| ((i * 7 + k * 13) as f32 * 0.37).sin())
                .collect();
            Tensor::from_vec(v, (b, n), &Device::Cpu).unwrap()
        })
        .collect();
    v.try_into().unwrap()
}

/// A closure running one training step of the case.
fn stepper(case: &Case) -> impl FnMut() {
    let model = Model::build(
        &case.config,
        &Registry::core(),
        DType::F32,
        Initializer::with_scheme(0, case.init),
    )
    .unwrap();
    let n = case.config.network().expect("a network model").n_dof;
    let batch = batch(512, n);
    let objective = Objective {
        loss: case.loss,
        inv_var: Tensor::from_vec(
            (0..n).map(|i| 1.0 + 0.1 * i as f32).collect::<Vec<_>>(),
            (1, n),
            &Device::Cpu,
        )
        .unwrap(),
        power_weight: 0.0,
        fit: delan_core::train::Fit::Inverse,
        inv_var_qdd: Tensor::ones((1, n), DType::F32, &Device::Cpu).unwrap(),
    };
    let mut opt = Optimizer::new(model.params(), case.optimizer, 1e-4, 1e-5).unwrap();
    move || {
        let loss = batch_loss(&model, &batch, &objective).unwrap();
        let grads = loss.backward().unwrap();
        opt.step(&grads).unwrap();
        black_box(&loss);
    }
}

fn main() {
    // One thread unless told otherwise, as the `delan` binary (read when candle starts).
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--profile") {
        let name = args.get(i + 1).expect("--profile NAME STEPS");
        let steps: usize = args.get(i + 2).map_or(200, |s| s.parse().expect("steps"));
        let case = cases()
            .into_iter()
            .find(|c| c.name == name)
            .unwrap_or_else(|| panic!("unknown case {name}"));
        let mut step = stepper(&case);
        let start = Instant::now();
        for _ in 0..steps {
            step();
        }
        let ms = start.elapsed().as_secs_f64() * 1e3 / steps as f64;
        println!("{name}: {steps} steps, {ms:.3} ms per step");
        return;
    }
    let only: Vec<&String> = args[1..].iter().filter(|a| !a.starts_with('-')).collect();
    for case in cases() {
        if !only.is_empty() && !only.iter().any(|o| case.name.contains(o.as_str())) {
            continue;
        }
        let mut step = stepper(&case);
        let reps = if case.name.contains("blackbox_7") || case.name.contains("128") {
            3
        } else {
            10
        };
        for _ in 0..reps {
            step();
        }
        let mut t: Vec<f64> = (0..15)
            .map(|_| {
                let start = Instant::now();
                for _ in 0..reps {
                    step();
                }
                start.elapsed().as_secs_f64() * 1e3 / reps as f64
            })
            .collect();
        t.sort_by(f64::total_cmp);
        println!(
            "{:<22} {:>8.3} ms per step (median of 15, min {:.3})",
            case.name, t[7], t[0]
        );
    }
}
