use candle_core::DType;
use delan_core::predictor::Predictor;
use delan_core::*;
use std::time::Instant;
fn main() {
    let n: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(2);
    let w: usize = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(64);
    let m = Model::new(&ModelConfig::Delan { network: NetworkConfig { n_dof: n, width: w, depth: 2, activation: Activation::SOFTPLUS }, features: Features::Raw, prior: PriorConfig::Energy(MassMatrixConfig::default()) }, DType::F64, 0).unwrap();
    let mut p = Predictor::<f64>::new(&m).unwrap();
    let q: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
    let mut tau = vec![0.0; n];
    let mut best = f64::MAX;
    for _ in 0..2000 {
        let t0 = Instant::now();
        for _ in 0..100 { p.inverse(std::hint::black_box(&q), &q, &q, &mut tau).unwrap(); std::hint::black_box(&tau); }
        best = best.min(t0.elapsed().as_secs_f64() * 1e4);
    }
    println!("min {:.3} us", best);
}
