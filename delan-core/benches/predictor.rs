//! Single-sample latency of the real-time predictor against the candle model at batch 1.
//! Targets (issue 13): 2-dof 64x2 inverse <= 2 us, 7-dof 128x2 <= 10 us in f64 (issue 11 had
//! set 3 / 20 us); the public PyTorch
//! DeLaN needs 480-560 us per single-sample prediction on this machine class.
use candle_core::{DType, Device, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use delan_core::predictor::Predictor;
use delan_core::{
    Activation, Features, InverseDynamics, MassMatrixConfig, Model, ModelConfig, NetworkConfig,
    PriorConfig,
};
use std::hint::black_box;

fn model(n_dof: usize, width: usize, dtype: DType) -> Model {
    let cfg = ModelConfig::Delan {
        network: NetworkConfig {
            n_dof,
            width,
            depth: 2,
            activation: Activation::SOFTPLUS,
        },
        features: Features::Raw,
        prior: PriorConfig::energy(MassMatrixConfig::default()),
    };
    Model::new(&cfg, &delan_core::Registry::core(), dtype, 0).unwrap()
}

fn bench(c: &mut Criterion) {
    for (name, n, w) in [("2dof_64x2", 2, 64), ("7dof_128x2", 7, 128)] {
        let q: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin()).collect();
        let qd: Vec<f64> = (0..n).map(|i| (i as f64 * 0.3).cos()).collect();
        let qdd: Vec<f64> = (0..n).map(|i| 0.2 * i as f64 - 0.5).collect();
        let mut g = c.benchmark_group(name);
        let m64 = model(n, w, DType::F64);
        let mut p = Predictor::<f64>::new(&m64).unwrap();
        let mut tau = vec![0.0; n];
        g.bench_function("predictor_inverse_f64", |b| {
            b.iter(|| p.inverse(black_box(&q), &qd, &qdd, &mut tau).unwrap())
        });
        let mut out = vec![0.0; n];
        g.bench_function("predictor_forward_f64", |b| {
            b.iter(|| p.forward(black_box(&q), &qd, &qdd, &mut out).unwrap())
        });
        let m32 = model(n, w, DType::F32);
        let mut p32 = Predictor::<f32>::new(&m32).unwrap();
        let f = |v: &[f64]| v.iter().map(|x| *x as f32).collect::<Vec<f32>>();
        let (q32, qd32, qdd32) = (f(&q), f(&qd), f(&qdd));
        let mut tau32 = vec![0.0f32; n];
        g.bench_function("predictor_inverse_f32", |b| {
            b.iter(|| {
                p32.inverse(black_box(&q32), &qd32, &qdd32, &mut tau32)
                    .unwrap()
            })
        });
        let t = |v: &[f32]| Tensor::from_slice(v, (1, n), &Device::Cpu).unwrap();
        let (tq, tqd, tqdd) = (t(&q32), t(&qd32), t(&qdd32));
        g.bench_function("candle_batch1_f32", |b| {
            b.iter(|| m32.inverse(black_box(&tq), &tqd, &tqdd).unwrap())
        });
        // A checkpoint trained before 6ac12bc (which flushes decayed weights in the optimiser)
        // can hold subnormal weights; here every 4th entry of every weight matrix is one.
        // The predictor flushes them when it is built, so this should match
        // predictor_inverse_f64; without that, every multiply by one takes a microcode assist.
        let sub = model(n, w, DType::F64);
        for (name, var) in sub.params().vars() {
            if name.ends_with(".weight") {
                let mut v: Vec<f64> = var.flatten_all().unwrap().to_vec1().unwrap();
                for x in v.iter_mut().step_by(4) {
                    *x = f64::MIN_POSITIVE.copysign(*x) / 16.0;
                }
                let t = Tensor::from_vec(v, var.shape(), &Device::Cpu).unwrap();
                var.set(&t).unwrap();
            }
        }
        let mut ps = Predictor::<f64>::new(&sub).unwrap();
        g.bench_function("predictor_inverse_f64_subnormal_weights", |b| {
            b.iter(|| ps.inverse(black_box(&q), &qd, &qdd, &mut tau).unwrap())
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
