//! `delan bench`: what the control loop can afford on this machine, as medians per call.
use anyhow::Result;
use candle_core::{DType, Device, Tensor};
use clap::Args;
use delan_control::Catalog;
use delan_core::nn::params::Initializer;
use delan_core::predictor::{KernelLevel, Predictor};
use delan_core::rollout::StepScratch;
use delan_core::train::optim::{Optimizer, OptimizerKind};
use delan_core::train::{batch_loss, LossKind, Objective};
use delan_core::{
    Activation, Features, InverseDynamics, MassMatrixConfig, Model, ModelConfig, NetworkConfig,
    PriorConfig, Registry,
};
use serde_json::{json, Map, Value};
use std::hint::black_box;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Fewer repetitions (a smoke run, not a measurement).
    #[arg(long)]
    pub quick: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Only these sections, comma-separated: predictor (the f64/f32 predictor and candle at
    /// batch 1), train-step, jax, priors, simulator, rollout. All by default.
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Instead of the benchmark, `N_DOF WIDTH CALLS`: that many f64 predictor `inverse`
    /// calls on the benchmark's DeLaN, for instruction counts under
    /// `valgrind --tool=callgrind` (repeatable where wall clocks are not).
    #[arg(long, num_args = 3, hide = true)]
    pub predictor_calls: Vec<usize>,
    /// The predictor section at these kernel levels, comma-separated: portable, avx2,
    /// avx512, or `all` (every level this CPU runs). Default: the best level only. Each
    /// level is timed in the same process, one after the other, beside its limit (the
    /// matrix flops of a call over the level's measured peak rate).
    #[arg(long, value_delimiter = ',')]
    pub kernel: Vec<String>,
}

/// The kernel levels of `--kernel`; an unknown name or a level this CPU lacks is an error.
fn kernel_levels(names: &[String]) -> Result<Vec<KernelLevel>> {
    if names.is_empty() {
        return Ok(vec![KernelLevel::best()]);
    }
    if names.iter().any(|n| n == "all") {
        return Ok(KernelLevel::available());
    }
    let have = KernelLevel::available();
    names
        .iter()
        .map(|n| {
            let level: KernelLevel = n.parse()?;
            anyhow::ensure!(
                have.contains(&level),
                "--kernel {level}: this CPU and build run {}",
                have.iter().map(|l| l.name()).collect::<Vec<_>>().join(", ")
            );
            Ok(level)
        })
        .collect()
}

const SECTIONS: [&str; 6] = [
    "predictor",
    "train-step",
    "jax",
    "priors",
    "simulator",
    "rollout",
];

/// `calls` f64 predictor `inverse` calls of an n-dof, width-w DeLaN (see
/// [`BenchArgs::predictor_calls`]); prints the mean of tau[0] so the work is not elided.
fn predictor_calls(n: usize, w: usize, calls: usize) -> Result<()> {
    let mut p = Predictor::<f64>::new(&delan(n, w, DType::F64)?)?;
    let [q, qd, qdd] = state(n, 0.1);
    let mut tau = vec![0.0; n];
    let mut sum = 0.0;
    for _ in 0..calls {
        p.inverse(black_box(&q), black_box(&qd), black_box(&qdd), &mut tau)?;
        sum += tau[0];
    }
    println!(
        "{n}-dof {w}x2: {calls} inverse calls, mean tau[0] = {:.17e}",
        sum / calls.max(1) as f64
    );
    Ok(())
}

/// Median over `samples` of the mean time per call of `inner` calls, in microseconds.
pub fn median_us(samples: usize, inner: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..inner.min(100) {
        f();
    }
    let mut t: Vec<f64> = (0..samples)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..inner {
                f();
            }
            start.elapsed().as_secs_f64() * 1e6 / inner as f64
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// The benched DeLaN of the energy prior: two SoftPlus layers of `width`, raw q.
fn delan(n_dof: usize, width: usize, dtype: DType) -> Result<Model> {
    delan_with(
        n_dof,
        width,
        dtype,
        PriorConfig::energy(MassMatrixConfig::default()),
    )
}

/// [`delan`] with another of delan-core's priors. The benched models are fixed references
/// (delan-core's own priors), so they resolve through [`Registry::core`], not a user's
/// catalog.
fn delan_with(n_dof: usize, width: usize, dtype: DType, prior: PriorConfig) -> Result<Model> {
    Ok(Model::new(
        &ModelConfig::Delan {
            network: NetworkConfig {
                n_dof,
                width,
                depth: 2,
                activation: Activation::SOFTPLUS,
            },
            features: Features::Raw,
            prior,
        },
        &Registry::core(),
        dtype,
        0,
    )?)
}

fn state(n: usize, phase: f64) -> [Vec<f64>; 3] {
    let v = |k: f64| (0..n).map(|i| (phase + k + i as f64 * 0.7).sin()).collect();
    [v(0.0), v(1.0), v(2.0)]
}

/// Per-call medians of the rigid-body algorithms on the 7-dof arms.
fn simulator(catalog: &Catalog, samples: usize, scale: usize) -> Result<Value> {
    use delan_sim::{aba, crba, gravity, rnea, Data};
    let mut out = Map::new();
    for name in ["wam7", "panda"] {
        let model = catalog.robot(name)?.model()?;
        let mut data = Data::new(&model);
        let n = model.nv();
        let [q, qd, qdd] = state(n, 0.3);
        let inner = 20_000 / scale;
        let mut t = Map::new();
        t.insert(
            "rnea".into(),
            json!(median_us(samples, inner, || {
                black_box(rnea(&model, &mut data, black_box(&q), &qd, &qdd)[0]);
            })),
        );
        t.insert(
            "crba".into(),
            json!(median_us(samples, inner, || {
                black_box(crba(&model, &mut data, black_box(&q))[(0, 0)]);
            })),
        );
        t.insert(
            "aba".into(),
            json!(median_us(samples, inner, || {
                black_box(aba(&model, &mut data, black_box(&q), &qd, &qdd)[0]);
            })),
        );
        t.insert(
            "gravity".into(),
            json!(median_us(samples, inner, || {
                black_box(gravity(&model, &mut data, black_box(&q))[0]);
            })),
        );
        out.insert(name.into(), Value::Object(t));
    }
    Ok(Value::Object(out))
}

/// Per-call medians of the f64 predictor's `inverse` for every registered prior (and the
/// FF-NN) at each size, with the prior's default settings, beside the candle model's
/// `inverse` at batch 1 (`candle_batch1_us`); `realtime` is false where the predictor has
/// no compiled path and runs that candle code itself (fewer repetitions then).
fn priors(
    registry: &Registry,
    samples: usize,
    scale: usize,
    sizes: &[(&str, usize, usize)],
) -> Result<Value> {
    let mut out = Map::new();
    for &(key, n, w) in sizes {
        let network = NetworkConfig {
            n_dof: n,
            width: w,
            depth: 2,
            activation: Activation::SOFTPLUS,
        };
        let mut row = Map::new();
        let mut configs: Vec<(String, ModelConfig)> = registry
            .names()
            .into_iter()
            .map(|name| -> Result<_> {
                Ok((
                    name.to_string(),
                    ModelConfig::Delan {
                        network,
                        features: Features::Raw,
                        prior: registry.resolve(name, None)?,
                    },
                ))
            })
            .collect::<Result<_>>()?;
        configs.push(("ffnn".into(), ModelConfig::Ffnn { network }));
        for (name, cfg) in configs {
            let m = Model::build(&cfg, registry, DType::F64, Initializer::new(0))?;
            let mut p = Predictor::<f64>::new(&m)?;
            let [q, qd, qdd] = state(n, 0.1);
            let mut tau = vec![0.0; n];
            let inner = (if n == 2 { 10_000 } else { 1_000 }) / scale;
            let inner = if p.is_realtime() {
                inner
            } else {
                (inner / 50).max(1)
            };
            let us = median_us(samples, inner, || {
                p.inverse(black_box(&q), black_box(&qd), black_box(&qdd), &mut tau)
                    .expect("finite input");
                black_box(&tau);
            });
            // The same query through the candle model at batch 1 (what a prior without a
            // compiled path costs), beside the predictor's.
            let t = |v: &[f64]| Tensor::from_slice(v, (1, n), &Device::Cpu);
            let (tq, tqd, tqdd) = (t(&q)?, t(&qd)?, t(&qdd)?);
            let candle_us = median_us(samples, (inner / 50).max(1), || {
                black_box(m.inverse(&tq, &tqd, &tqdd).expect("finite input"));
            });
            row.insert(
                name,
                json!({ "us": us, "realtime": p.is_realtime(), "candle_batch1_us": candle_us }),
            );
        }
        out.insert(key.into(), Value::Object(row));
    }
    Ok(Value::Object(out))
}

/// A deterministic batch of `b` samples of `n` joints: [q, qd, qdd, tau].
fn train_batch(b: usize, n: usize) -> Result<[Tensor; 4]> {
    let batch: Vec<Tensor> = (0..4)
        .map(|k| {
            let v: Vec<f32> = (0..b * n)
                .map(|i| ((i * 7 + k * 13) as f32 * 0.37).sin())
                .collect();
            Tensor::from_vec(v, (b, n), &Device::Cpu)
        })
        .collect::<candle_core::Result<_>>()?;
    Ok(batch.try_into().expect("four tensors"))
}

/// Median milliseconds of one training step (loss, backward, AMSGrad update) at batch 512
/// in f32.
fn train_step_ms(model: &Model, samples: usize, scale: usize) -> Result<f64> {
    let n = model.n_dof();
    let batch = train_batch(512, n)?;
    let objective = Objective {
        loss: LossKind::Mse,
        inv_var: Tensor::ones((1, n), DType::F32, &Device::Cpu)?,
        power_weight: 0.0,
        fit: delan_core::train::Fit::Inverse,
        inv_var_qdd: Tensor::ones((1, n), DType::F32, &Device::Cpu)?,
    };
    let mut opt = Optimizer::new(model.params(), OptimizerKind::Amsgrad, 1e-5, 1e-5)?;
    let reps = if n == 2 { 20 } else { 4 };
    Ok(
        median_us(samples.min(11), (reps / scale.min(4)).max(1), || {
            let loss = batch_loss(model, &batch, &objective).expect("loss");
            let grads = loss.backward().expect("backward");
            opt.step(&grads).expect("step");
        }) / 1e3,
    )
}

/// Multiply-adds of one forward pass at batch `b` (the backward pass costs about twice
/// that for either model): DeLaN's trunk and heads carry n + 1 rows per sample (value and
/// Jacobian, thesis eq. 3.11), the FF-NN one.
fn forward_macs(model: &Model, b: usize) -> usize {
    let layer = |l: &delan_core::nn::layer::LagrangianLayer| l.inputs() * l.outputs();
    match model {
        Model::Delan(d) => {
            let n = d.n_dof();
            let trunk: usize = d.trunk().iter().map(layer).sum::<usize>()
                + d.own_trunk().map_or(0, |t| t.iter().map(layer).sum());
            let heads: usize = d.head_layers().iter().map(layer).sum();
            b * (n + 1) * (trunk + heads)
        }
        Model::Ffnn(f) => b * f.layers().iter().map(layer).sum::<usize>(),
        // Not a network: the bench times only the two networks above.
        Model::Baseline(_) => 0,
    }
}

/// Wall seconds of `epochs` epochs of the public JAX code's configuration (trig features,
/// tanh, softplus(l_d + 2) + 0.1, eps 0, LeCun init, separate potential network, AdamW
/// 1e-4, normalised loss, batch 512, last partial batch dropped) on 2,459 samples of a
/// 2-dof arm, the size of the character data's training split (timing does not depend on
/// the values).
fn train_seconds_jax(registry: &Registry, epochs: usize) -> Result<f64> {
    use delan_core::nn::params::InitScheme;
    let cfg = ModelConfig::Delan {
        network: NetworkConfig {
            n_dof: 2,
            width: 64,
            depth: 2,
            activation: Activation::Tanh,
        },
        features: Features::Trig,
        prior: PriorConfig::energy(MassMatrixConfig::PUBLIC_JAX),
    };
    let model = Model::build(
        &cfg,
        registry,
        DType::F32,
        Initializer::with_scheme(0, InitScheme::Lecun),
    )?;
    let len = 2459;
    let v = |k: usize| -> Vec<f64> {
        (0..2 * len)
            .map(|i| ((i * 7 + k * 13) as f64 * 0.37).sin())
            .collect()
    };
    let samples = delan_core::Samples {
        n_dof: 2,
        q: v(0),
        qd: v(1),
        qdd: v(2),
        tau: v(3),
        truth: None,
    };
    let train_cfg = delan_core::TrainConfig {
        epochs,
        batch_size: 512,
        lr: 1e-4,
        weight_decay: 1e-5,
        optimizer: OptimizerKind::Adamw,
        loss: LossKind::Normalized,
        fit: delan_core::train::Fit::Inverse,
        power_weight: 0.0,
        drop_last: true,
        seed: 0,
        early_stopping: None,
    };
    let report = delan_core::train(&model, &samples, None, &train_cfg, &mut |_| {})?;
    Ok(report.train_seconds)
}

pub fn run(args: BenchArgs, catalog: &Catalog) -> Result<()> {
    let registry = &catalog.registry;
    if let [n, w, calls] = args.predictor_calls[..] {
        return predictor_calls(n, w, calls);
    }
    if let Some(bad) = args.only.iter().find(|s| !SECTIONS.contains(&s.as_str())) {
        anyhow::bail!(
            "--only: unknown section '{bad}' (sections: {})",
            SECTIONS.join(", ")
        );
    }
    let want = |s: &str| args.only.is_empty() || args.only.iter().any(|o| o == s);
    let (samples, scale) = if args.quick { (5, 10) } else { (31, 1) };
    let sizes = [("2dof_64x2", 2usize, 64usize), ("7dof_128x2", 7, 128)];
    let mut result = Map::new();
    result.insert(
        "threads".into(),
        json!(candle_core::utils::get_num_threads()),
    );
    if want("predictor") {
        let levels = kernel_levels(&args.kernel)?;
        // The top-level keys keep their meaning: the best level measured.
        let main = *levels.iter().max().expect("at least one level");
        let mut by_level = Map::new();
        let mut flops = Map::new();
        let mut peaks = Map::new();
        let mut candle1 = Map::new();
        // The core's physical limit: its peak rate of fused multiply-adds, at the best level
        // (a portable loop's own rate is its compiler's, not the core's).
        let peak = KernelLevel::best()
            .peak_flops(0.2)
            .expect("the best level runs");
        peaks.insert(KernelLevel::best().name().into(), json!(peak));
        for &level in &levels {
            let (mut pred, mut pred32, mut pps, mut limit) =
                (Map::new(), Map::new(), Map::new(), Map::new());
            for (key, n, w) in sizes {
                let m64 = delan(n, w, DType::F64)?;
                let mut p = Predictor::<f64>::new(&m64)?;
                p.set_kernel_level(level)?;
                let f = p.matrix_flops_per_inverse().expect("a compiled DeLaN");
                flops.insert(key.into(), json!(f));
                limit.insert(key.into(), json!(f as f64 / peak * 1e6));
                let [q, qd, qdd] = state(n, 0.1);
                let mut tau = vec![0.0; n];
                let inner = (if n == 2 { 20_000 } else { 2_000 }) / scale;
                let us = median_us(samples, inner, || {
                    p.inverse(black_box(&q), black_box(&qd), black_box(&qdd), &mut tau)
                        .expect("finite input");
                    black_box(&tau);
                });
                pred.insert(key.into(), json!(us));
                pps.insert(key.into(), json!(1e6 / us));

                let m32 = delan(n, w, DType::F32)?;
                let mut p32 = Predictor::<f32>::new(&m32)?;
                p32.set_kernel_level(level)?;
                let f = |v: &[f64]| v.iter().map(|x| *x as f32).collect::<Vec<f32>>();
                let (q32, qd32, qdd32) = (f(&q), f(&qd), f(&qdd));
                let mut tau32 = vec![0.0f32; n];
                let us32 = median_us(samples, inner, || {
                    p32.inverse(
                        black_box(&q32),
                        black_box(&qd32),
                        black_box(&qdd32),
                        &mut tau32,
                    )
                    .expect("finite input");
                    black_box(&tau32);
                });
                pred32.insert(key.into(), json!(us32));

                if level == main {
                    let t = |v: &[f32]| Tensor::from_slice(v, (1, n), &Device::Cpu);
                    let (tq, tqd, tqdd) = (t(&q32)?, t(&qd32)?, t(&qdd32)?);
                    let us_c = median_us(samples, 200 / scale.min(10), || {
                        black_box(m32.inverse(&tq, &tqd, &tqdd).expect("candle forward"));
                    });
                    candle1.insert(key.into(), json!(us_c));
                }
            }
            if level == main {
                result.insert("predictor_inverse_us".into(), Value::Object(pred.clone()));
                result.insert(
                    "predictor_inverse_f32_us".into(),
                    Value::Object(pred32.clone()),
                );
                result.insert(
                    "predictor_predictions_per_second".into(),
                    Value::Object(pps),
                );
                result.insert("predictor_kernel_level".into(), json!(level.name()));
            }
            by_level.insert(
                level.name().into(),
                json!({"inverse_us": pred, "inverse_f32_us": pred32, "limit_f64_us": limit}),
            );
        }
        result.insert("predictor_by_kernel_level".into(), Value::Object(by_level));
        result.insert("predictor_matrix_flops".into(), Value::Object(flops));
        result.insert("peak_flops_per_second".into(), Value::Object(peaks));
        result.insert("candle_batch1_us".into(), Value::Object(candle1));
    }
    if want("train-step") {
        let mut step = Map::new();
        for (key, n, w) in sizes {
            let m32 = delan(n, w, DType::F32)?;
            step.insert(key.into(), json!(train_step_ms(&m32, samples, scale)?));
        }
        // DeLaN's step beside the FF-NN's of the same sizes, with their forward multiply-adds.
        let mut macs = Map::new();
        let seven = NetworkConfig {
            n_dof: 7,
            width: 64,
            depth: 2,
            activation: Activation::SOFTPLUS,
        };
        let d7 = delan(7, 64, DType::F32)?;
        let f7 = Model::new(
            &ModelConfig::Ffnn { network: seven },
            &Registry::core(),
            DType::F32,
            0,
        )?;
        let (ms_d, ms_f) = (
            train_step_ms(&d7, samples, scale)?,
            train_step_ms(&f7, samples, scale)?,
        );
        step.insert("7dof_64x2".into(), json!(ms_d));
        step.insert("7dof_64x2_ffnn".into(), json!(ms_f));
        step.insert("7dof_64x2_delan_over_ffnn".into(), json!(ms_d / ms_f));
        // The black-box Lagrangian of the same sizes: its second-order jets (Hessian-vector
        // products through every layer) beside the energy prior's first-order ones.
        let b7 = delan_with(
            7,
            64,
            DType::F32,
            registry.resolve("blackbox-lagrangian", None)?,
        )?;
        let ms_b = train_step_ms(&b7, samples, scale)?;
        step.insert("7dof_64x2_blackbox".into(), json!(ms_b));
        step.insert("7dof_64x2_blackbox_over_delan".into(), json!(ms_b / ms_d));
        let (mac_d, mac_f) = (forward_macs(&d7, 512), forward_macs(&f7, 512));
        macs.insert("7dof_64x2".into(), json!(mac_d));
        macs.insert("7dof_64x2_ffnn".into(), json!(mac_f));
        macs.insert(
            "7dof_64x2_delan_over_ffnn".into(),
            json!(mac_d as f64 / mac_f as f64),
        );
        result.insert("train_step_b512_ms".into(), Value::Object(step));
        result.insert("train_step_b512_forward_macs".into(), Value::Object(macs));
    }
    if want("jax") {
        let jax_epochs = if args.quick { 50 } else { 500 };
        result.insert(
            "train_seconds_jax_config".into(),
            json!(train_seconds_jax(registry, jax_epochs)?),
        );
        result.insert("train_seconds_jax_config_epochs".into(), json!(jax_epochs));
    }
    if want("priors") {
        result.insert(
            "predictor_inverse_by_prior".into(),
            priors(registry, samples, scale, &sizes)?,
        );
    }
    if want("simulator") {
        result.insert("simulator_us".into(), simulator(catalog, samples, scale)?);
    }
    if want("rollout") {
        result.insert("rollout_steps_per_second".into(), rollouts(samples, scale)?);
    }
    let result = Value::Object(result);
    if args.json {
        println!("{}", serde_json::to_string(&result)?);
    } else {
        println!("{}", serde_json::to_string_pretty(&result)?);
    }
    Ok(())
}

/// RK4 steps per second of `one_step` over `batch` 2-dof states, started at q = 0.3 and a
/// second coordinate (qd or p) of 0.1 under tau = 0.05: the median of `samples` runs of
/// `steps` steps, the state reset whenever it leaves |q| <= 1e3, so repetitions stay bounded.
fn steps_per_second(
    samples: usize,
    batch: usize,
    steps: usize,
    mut one_step: impl FnMut(
        &mut [f64],
        &mut [f64],
        &[f64],
        &mut StepScratch,
    ) -> delan_core::error::Result<()>,
) -> f64 {
    let (mut q, mut v) = (vec![0.3; 2 * batch], vec![0.1; 2 * batch]);
    let tau = vec![0.05; 2 * batch];
    let mut scratch = StepScratch::new(2 * batch);
    let us = median_us(samples, steps, || {
        one_step(&mut q, &mut v, &tau, &mut scratch).expect("a finite rollout");
        if !q[0].is_finite() || q[0].abs() > 1e3 {
            q.iter_mut().for_each(|x| *x = 0.3);
            v.iter_mut().for_each(|x| *x = 0.1);
        }
        black_box(&q);
    });
    1e6 / us
}

/// Rollout throughput of the 2-dof public configuration (64x2 tanh, [cos q, sin q]) of the
/// energy (Lagrangian), Hamiltonian and black-box Hamiltonian priors, RK4 (four forward evaluations per step), f64:
/// steps per second at batch 1 through the real-time predictor and at batch 512 through the
/// candle model and through the predictor (each step advances all 512 states), and at batch
/// 1 through the predictor's f32 network (the state still f64); for the two Hamiltonian
/// priors also on the canonical state (q, p) (`canonical_*`, Hamilton's equations, the
/// public HNN's state). tools/jax_rollout.py times the public JAX code on the same
/// configuration.
fn rollouts(samples: usize, scale: usize) -> Result<Value> {
    use delan_core::rollout::{
        canonical_step, step, CanonicalStep, ForwardStep, Integrator, ModelStep,
    };
    let mut out = Map::new();
    for (name, prior) in [
        ("energy", PriorConfig::energy(MassMatrixConfig::PUBLIC_JAX)),
        (
            "hamiltonian",
            PriorConfig::new(
                "hamiltonian",
                json!({ "inverse_mass": delan_core::prior::hamiltonian::HamiltonianConfig::PUBLIC_HNN.inverse_mass }),
            ),
        ),
        (
            "blackbox-hamiltonian",
            Registry::core().resolve("blackbox-hamiltonian", None)?,
        ),
    ] {
        let model = Model::new(
            &ModelConfig::Delan {
                network: NetworkConfig {
                    n_dof: 2,
                    width: 64,
                    depth: 2,
                    activation: Activation::Tanh,
                },
                features: Features::Trig,
                prior,
            },
            &Registry::core(),
            DType::F64,
            0,
        )?;
        let dt = 0.01;
        let run = |m: &mut dyn ForwardStep, batch: usize, steps: usize| -> f64 {
            steps_per_second(samples.min(7), batch, steps, |q, qd, tau, scratch| {
                step(m, Integrator::Rk4, dt, q, qd, tau, scratch)
            })
        };
        let mut p = Predictor::<f64>::new(&model)?;
        anyhow::ensure!(p.is_realtime(), "{name}: the predictor fell back to candle");
        let ([q, qd, qdd], mut acc) = (state(2, 0.1), vec![0.0; 2]);
        let forward_us = median_us(samples, 20_000 / scale, || {
            p.forward(black_box(&q), black_box(&qd), black_box(&qdd), &mut acc)
                .expect("finite");
            black_box(&acc);
        });
        let inverse_us = median_us(samples, 20_000 / scale, || {
            p.inverse(black_box(&q), black_box(&qd), black_box(&qdd), &mut acc)
                .expect("finite");
            black_box(&acc);
        });
        let b1 = run(&mut p, 1, 2_000 / scale);
        let b512 = run(&mut ModelStep::new(&model)?, 512, (20 / scale).max(2));
        // The predictor at 512 states runs them one after another; the public JAX code
        // (tools/jax_rollout.py) computes in f32 by default, hence the f32 network beside.
        let p512 = run(&mut p, 512, (40 / scale).max(2));
        let mut p32 = Predictor::<f32>::new(&model)?;
        let b1_f32 = run(&mut p32, 1, 2_000 / scale);
        let mut row = json!({
            "batch_1_rk4": b1,
            "batch_512_rk4": b512,
            "batch_512_rk4_predictor": p512,
            "batch_1_rk4_f32": b1_f32,
            "predictor_forward_us": forward_us,
            "predictor_inverse_us": inverse_us,
        });
        if p.is_canonical() {
            // The public HNN's own state (q, p) with p = 0.1, as tools/jax_rollout.py runs
            // it: Hamilton's equations, first derivatives only (no solve for p).
            let run_c = |m: &mut dyn CanonicalStep, batch: usize, steps: usize| -> f64 {
                steps_per_second(samples.min(7), batch, steps, |q, mom, tau, scratch| {
                    canonical_step(m, Integrator::Rk4, dt, q, mom, tau, scratch)
                })
            };
            let (mut qdot, mut pdot) = (vec![0.0; 2], vec![0.0; 2]);
            let hamilton_us = median_us(samples, 20_000 / scale, || {
                p.hamilton(
                    black_box(&q),
                    black_box(&qd),
                    black_box(&qdd),
                    &mut qdot,
                    &mut pdot,
                )
                .expect("finite");
                black_box(&pdot);
            });
            row["canonical_batch_1_rk4"] = json!(run_c(&mut p, 1, 2_000 / scale));
            row["canonical_batch_1_rk4_f32"] = json!(run_c(&mut p32, 1, 2_000 / scale));
            row["canonical_batch_512_rk4_predictor"] =
                json!(run_c(&mut p, 512, (40 / scale).max(2)));
            row["predictor_hamilton_us"] = json!(hamilton_us);
        }
        out.insert(name.into(), row);
    }
    Ok(Value::Object(out))
}
