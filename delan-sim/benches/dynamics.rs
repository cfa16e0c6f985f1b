//! Per-call cost of RNEA, CRBA, ABA and gravity for the 7-dof arms, to set beside Pinocchio 4.1
//! (C++, g++ -O3, same URDFs, same machine class): RNEA 0.96 us, CRBA 0.49 us, ABA 2.07 us,
//! gravity 0.56 us.
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use delan_sim::{
    aba, crba, gravity, model_from_str, nonlinear_effects, rnea, robots, Data, Simulator,
    SimulatorConfig, UrdfOptions,
};

fn bench(c: &mut Criterion) {
    for (name, urdf) in [("wam7", robots::WAM7_URDF), ("panda", robots::PANDA_URDF)] {
        let model = model_from_str(urdf, &UrdfOptions::new()).unwrap();
        let mut data = Data::new(&model);
        let n = model.nv();
        let q: Vec<f64> = (0..n).map(|i| 0.3 + 0.1 * i as f64).collect();
        let qd: Vec<f64> = (0..n).map(|i| 0.5 - 0.2 * i as f64).collect();
        let qdd: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let mut g = c.benchmark_group(name);
        g.bench_function("rnea", |b| {
            b.iter(|| {
                rnea(
                    &model,
                    &mut data,
                    black_box(&q),
                    black_box(&qd),
                    black_box(&qdd),
                )[0]
            })
        });
        g.bench_function("crba", |b| {
            b.iter(|| crba(&model, &mut data, black_box(&q))[(0, 0)])
        });
        g.bench_function("aba", |b| {
            b.iter(|| {
                aba(
                    &model,
                    &mut data,
                    black_box(&q),
                    black_box(&qd),
                    black_box(&qdd),
                )[0]
            })
        });
        g.bench_function("gravity", |b| {
            b.iter(|| gravity(&model, &mut data, black_box(&q))[0])
        });
        g.bench_function("nle", |b| {
            b.iter(|| nonlinear_effects(&model, &mut data, black_box(&q), black_box(&qd))[0])
        });
        // One plant step at 1 kHz: four ABA calls and the RK4 bookkeeping.
        let mut sim = Simulator::new(model.clone(), SimulatorConfig::new(1e-3)).unwrap();
        sim.set_state(&q, &qd).unwrap();
        let tau = vec![0.0; n];
        g.bench_function("simulator_step_rk4", |b| {
            b.iter(|| {
                sim.set_state(&q, &qd).unwrap();
                sim.step(black_box(&tau)).unwrap().qdd[0]
            })
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
