//! Test torque MSE and fit / predict times of the baseline learners (GPR, SVR, LWPR) on the
//! 2-dof character data (train on every character but e, q, v; test on e, q, v) and on a
//! simulated 7-dof Barrett WAM dataset (whole trajectories held out), plus the cost of
//! their online forms. Hyperparameters are chosen on validation trajectories taken from
//! the training set, never on the test set.
//!
//! ```text
//! cargo run --release -p delan-bench --example baselines -- [char|char-gpr|char-svr|char-lwpr|wam|wam-gpr|wam-svr|wam-lwpr|online|ref|all]
//! ```
//!
//! Prints a table and one JSON object per result on lines starting with `json `. Times are
//! the CPU time of the (single) thread, read from Linux's /proc/thread-self/schedstat, so a
//! machine shared with other work does not inflate them; wall time where that is missing.
use anyhow::{Context, Result};
use delan_core::learners::{
    inverse_dynamics_rows, torque_mse, Gpr, GprConfig, InducingSelection, Lwpr, LwprConfig,
    OnlineGpr, Regressor, SparseConfig, Svr, SvrConfig,
};
use delan_core::{Samples, Trajectory, TrajectoryDataset};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

/// CPU time of this thread in seconds (wall-clock time since the first call where the
/// kernel does not say).
fn cpu_s() -> f64 {
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    let wall = START.get_or_init(Instant::now).elapsed().as_secs_f64();
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(wall, |ns| ns * 1e-9)
}

#[derive(Serialize)]
struct Row {
    dataset: &'static str,
    learner: String,
    train_samples: usize,
    test_samples: usize,
    fit_s: f64,
    predict_us_per_sample: f64,
    test_torque_mse: f64,
    note: String,
}

fn report(r: &Row) {
    println!(
        "{:<6} {:<34} train {:>6} test {:>5}  fit {:>8.2} s  predict {:>8.1} us  test MSE {:.3e}  {}",
        r.dataset,
        r.learner,
        r.train_samples,
        r.test_samples,
        r.fit_s,
        r.predict_us_per_sample,
        r.test_torque_mse,
        r.note
    );
    println!("json {}", serde_json::to_string(r).expect("plain data"));
}

/// One-sample predictions over the test rows (the real-time path), timed.
fn evaluate(model: &dyn Regressor, x: &[f64], y: &[f64]) -> (f64, f64) {
    let (d, n) = (model.input_dim(), model.output_dim());
    let mut pred = vec![0.0; y.len()];
    // Repeat the pass until 0.5 s of CPU time for a steady per-sample figure.
    let (t, mut passes) = (cpu_s(), 0);
    while passes == 0 || cpu_s() - t < 0.5 {
        for (xr, pr) in x.chunks_exact(d).zip(pred.chunks_exact_mut(n)) {
            model
                .predict(xr, pr)
                .expect("test rows have the model's width");
        }
        passes += 1;
    }
    let us = (cpu_s() - t) * 1e6 / (passes * x.len() / d) as f64;
    (torque_mse(&pred, y, n), us)
}

fn rows(trajs: &[&Trajectory]) -> Result<(Vec<f64>, Vec<f64>)> {
    Ok(inverse_dynamics_rows(&Samples::from_trajectories(trajs)?))
}

struct Split {
    name: &'static str,
    n: usize,
    train: (Vec<f64>, Vec<f64>),
    /// The training set less its validation trajectories, and those trajectories.
    fit: (Vec<f64>, Vec<f64>),
    val: (Vec<f64>, Vec<f64>),
    test: (Vec<f64>, Vec<f64>),
}

fn split(
    name: &'static str,
    train: &[&Trajectory],
    test: &[&Trajectory],
    n_val: usize,
) -> Result<Split> {
    let (fit, val) = train.split_at(train.len() - n_val);
    Ok(Split {
        name,
        n: train[0].n_dof,
        train: rows(train)?,
        fit: rows(fit)?,
        val: rows(val)?,
        test: rows(test)?,
    })
}

/// The reference scale: the test torque MSE of predicting the training set's mean torque.
fn run_mean(s: &Split) {
    let n = s.n;
    let rows = s.train.1.len() / n;
    let mean: Vec<f64> = (0..n)
        .map(|j| s.train.1.iter().skip(j).step_by(n).sum::<f64>() / rows as f64)
        .collect();
    let pred: Vec<f64> = (0..s.test.1.len()).map(|i| mean[i % n]).collect();
    report(&Row {
        dataset: s.name,
        learner: "training mean (reference)".into(),
        train_samples: rows,
        test_samples: s.test.1.len() / n,
        fit_s: 0.0,
        predict_us_per_sample: 0.0,
        test_torque_mse: torque_mse(&pred, &s.test.1, n),
        note: String::new(),
    });
}

fn run_gpr(s: &Split, cfg: &GprConfig, label: &str) -> Result<Gpr> {
    let d = 3 * s.n;
    let t = cpu_s();
    let gp = Gpr::fit(&s.train.0, d, &s.train.1, s.n, cfg)?;
    let fit_s = cpu_s() - t;
    let (mse, us) = evaluate(&gp, &s.test.0, &s.test.1);
    let ls: Vec<String> = gp
        .joints
        .iter()
        .map(|j| format!("sn={:.1e}", j.hyper.noise_std))
        .collect();
    report(&Row {
        dataset: s.name,
        learner: label.into(),
        train_samples: s.train.1.len() / s.n,
        test_samples: s.test.1.len() / s.n,
        fit_s,
        predict_us_per_sample: us,
        test_torque_mse: mse,
        note: format!("basis {} {}", gp.basis_len(), ls.join(" ")),
    });
    Ok(gp)
}

fn run_svr(s: &Split, cfg: &SvrConfig) -> Result<()> {
    let d = 3 * s.n;
    let t = cpu_s();
    let svr = Svr::fit_search(&s.fit.0, &s.fit.1, &s.val.0, &s.val.1, d, s.n, cfg)?;
    let fit_s = cpu_s() - t;
    let (mse, us) = evaluate(&svr, &s.test.0, &s.test.1);
    let chosen: Vec<String> = svr
        .joints
        .iter()
        .map(|j| {
            format!(
                "(C {}, eps {}, gamma {})",
                j.params.c, j.params.epsilon, j.params.gamma
            )
        })
        .collect();
    report(&Row {
        dataset: s.name,
        learner: format!(
            "svr (grid {} per joint, max_train {})",
            cfg.c_grid.len() * cfg.epsilon_grid.len() * cfg.gamma_grid.len(),
            cfg.max_train
        ),
        train_samples: (s.train.1.len() / s.n).min(cfg.max_train),
        test_samples: s.test.1.len() / s.n,
        fit_s,
        predict_us_per_sample: us,
        test_torque_mse: mse,
        note: format!("SVs {:?} {}", svr.support_counts(), chosen.join(" ")),
    });
    Ok(())
}

fn run_lwpr(s: &Split, base: &LwprConfig, init_ds: &[f64]) -> Result<()> {
    let d = 3 * s.n;
    // init_d by validation: fit on the training set less the validation trajectories.
    let mut best = (f64::INFINITY, init_ds[0]);
    let mut tried = Vec::new();
    for &init_d in init_ds {
        let cfg = LwprConfig {
            init_d,
            ..base.clone()
        };
        let m = Lwpr::fit(&s.fit.0, d, &s.fit.1, s.n, &cfg)?;
        let (mse, _) = evaluate(&m, &s.val.0, &s.val.1);
        tried.push(format!("{init_d}:{mse:.2e}"));
        if mse < best.0 {
            best = (mse, init_d);
        }
    }
    let cfg = LwprConfig {
        init_d: best.1,
        ..base.clone()
    };
    let t = cpu_s();
    let m = Lwpr::fit(&s.train.0, d, &s.train.1, s.n, &cfg)?;
    let fit_s = cpu_s() - t;
    let (mse, us) = evaluate(&m, &s.test.0, &s.test.1);
    let updates = (s.train.1.len() / s.n * cfg.passes) as f64;
    report(&Row {
        dataset: s.name,
        learner: format!("lwpr ({} passes, init_d {})", cfg.passes, cfg.init_d),
        train_samples: s.train.1.len() / s.n,
        test_samples: s.test.1.len() / s.n,
        fit_s,
        predict_us_per_sample: us,
        test_torque_mse: mse,
        note: format!(
            "{:.0} updates/s, fields {:?}, validation init_d:mse {}",
            updates / fit_s,
            m.field_counts(),
            tried.join(" ")
        ),
    });
    Ok(())
}

/// LWPR learning one pass over the first `samples` training samples in stream order, as
/// online: the update rate it sustains and its test error.
fn lwpr_stream(s: &Split, samples: usize, init_d: f64) -> Result<()> {
    let (d, n) = (3 * s.n, s.n);
    let cfg = LwprConfig {
        init_d,
        passes: 1,
        ..Default::default()
    };
    let (x, y) = (&s.train.0[..samples * d], &s.train.1[..samples * n]);
    let mut m = Lwpr::new(
        d,
        n,
        cfg,
        delan_core::learners::Standardizer::fit(x, d),
        delan_core::learners::Standardizer::fit(y, n),
    )?;
    let t = cpu_s();
    for (xr, yr) in x.chunks_exact(d).zip(y.chunks_exact(n)) {
        m.update(xr, yr)?;
    }
    let fit_s = cpu_s() - t;
    let (mse, us) = evaluate(&m, &s.test.0, &s.test.1);
    report(&Row {
        dataset: s.name,
        learner: format!("lwpr stream (1 pass, init_d {init_d})"),
        train_samples: samples,
        test_samples: s.test.1.len() / n,
        fit_s,
        predict_us_per_sample: us,
        test_torque_mse: mse,
        note: format!(
            "{:.0} updates/s, fields {:?}",
            samples as f64 / fit_s,
            m.field_counts()
        ),
    });
    Ok(())
}

fn character_split() -> Result<Split> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");
    let ds = TrajectoryDataset::load_npz(path).context("character data")?;
    let (train, test) = ds.split_by_labels(&["e", "q", "v"])?;
    split("char", &train, &test, 3)
}

/// A 7-dof WAM dataset: trajectories of 10 s at 100 Hz, each joint a sum of three sines
/// of random amplitude, frequency and phase around a random posture; tau = RNEA (no
/// friction, no noise).
fn wam_split(trajectories: usize, test: usize) -> Result<Split> {
    let model = delan_control::Catalog::builtin().robot("wam7")?.model()?;
    let mut data = delan_sim::Data::new(&model);
    let n = model.nv();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (len, dt) = (1000, 0.01);
    let mut trajs = Vec::new();
    for k in 0..trajectories {
        let q0: Vec<f64> = (0..n).map(|_| rng.gen_range(-0.8..0.8)).collect();
        let waves: Vec<[(f64, f64, f64); 3]> = (0..n)
            .map(|_| {
                [0; 3].map(|_| {
                    (
                        rng.gen_range(0.05..0.3),
                        2.0 * std::f64::consts::PI * rng.gen_range(0.1..0.6),
                        rng.gen_range(0.0..6.3),
                    )
                })
            })
            .collect();
        let mut t = Trajectory {
            label: format!("wam{k}"),
            n_dof: n,
            t: None,
            q: Vec::new(),
            qd: Vec::new(),
            qdd: Vec::new(),
            tau: Vec::new(),
            truth: None,
        };
        for i in 0..len {
            let time = i as f64 * dt;
            for j in 0..n {
                let (mut q, mut qd, mut qdd) = (q0[j], 0.0, 0.0);
                for &(a, w, p) in &waves[j] {
                    let (s, c) = (w * time + p).sin_cos();
                    q += a * s;
                    qd += a * w * c;
                    qdd -= a * w * w * s;
                }
                t.q.push(q);
                t.qd.push(qd);
                t.qdd.push(qdd);
            }
            let r = i * n..(i + 1) * n;
            let tau = delan_sim::rnea(
                &model,
                &mut data,
                &t.q[r.clone()],
                &t.qd[r.clone()],
                &t.qdd[r],
            );
            t.tau.extend_from_slice(tau.as_slice());
        }
        trajs.push(t);
    }
    let refs: Vec<&Trajectory> = trajs.iter().collect();
    let (train, test) = refs.split_at(trajectories - test);
    split("wam7", train, test, 4)
}

fn online_costs(s: &Split, windows: &[usize]) -> Result<()> {
    let d = 3 * s.n;
    let rows = s.train.1.len() / s.n;
    for &w in windows {
        let mut gp = OnlineGpr::new(d, s.n, w, GprConfig::default())?;
        for i in rows - w..rows {
            gp.push(
                &s.train.0[i * d..(i + 1) * d],
                &s.train.1[i * s.n..(i + 1) * s.n],
            )?;
        }
        let t = cpu_s();
        gp.refit()?;
        let first = cpu_s() - t;
        let t = cpu_s();
        let model = gp.refit()?;
        let refit = cpu_s() - t;
        let (mse, us) = evaluate(model, &s.test.0, &s.test.1);
        report(&Row {
            dataset: s.name,
            learner: format!("online gpr (window {w})"),
            train_samples: w,
            test_samples: s.test.1.len() / s.n,
            fit_s: refit,
            predict_us_per_sample: us,
            test_torque_mse: mse,
            note: format!(
                "first refit with hyperparameters {first:.2} s; refit = fit_s; the last {w} training samples"
            ),
        });
    }
    Ok(())
}

fn main() -> Result<()> {
    let what = std::env::args().nth(1).unwrap_or_else(|| "all".into());
    let all = what == "all";
    if all || what.starts_with("char") || what == "online" || what == "ref" {
        let s = character_split()?;
        if all || what == "char" || what == "ref" {
            run_mean(&s);
        }
        if all || what == "char" || what == "char-gpr" {
            run_gpr(&s, &GprConfig::default(), "gpr exact (hyper subset 800)")?;
        }
        if all || what == "char" || what == "char-svr" {
            run_svr(&s, &SvrConfig::default())?;
        }
        if all || what == "char" || what == "char-lwpr" {
            run_lwpr(
                &s,
                &LwprConfig {
                    passes: 10,
                    ..Default::default()
                },
                &[0.5, 1.0, 2.0, 4.0],
            )?;
        }
        if all || what == "online" {
            online_costs(&s, &[500, 1000])?;
        }
    }
    if all || what.starts_with("wam") || what == "online" || what == "ref" {
        let s = wam_split(60, 6)?;
        if all || what == "wam" || what == "ref" {
            run_mean(&s);
        }
        if all || what == "wam" || what == "wam-gpr" {
            run_gpr(
                &s,
                &GprConfig {
                    sparse: Some(SparseConfig {
                        inducing: 500,
                        selection: InducingSelection::KMeans,
                        kmeans_iters: 10,
                    }),
                    ..Default::default()
                },
                "gpr fitc (500 k-means inducing)",
            )?;
        }
        if all || what == "wam" || what == "wam-svr" {
            run_svr(
                &s,
                &SvrConfig {
                    c_grid: vec![10.0, 100.0],
                    epsilon_grid: vec![0.01],
                    gamma_grid: vec![0.02, 0.05],
                    max_train: 2000,
                    ..Default::default()
                },
            )?;
        }
        if all || what == "wam" || what == "wam-lwpr" {
            run_lwpr(
                &s,
                &LwprConfig {
                    passes: 1,
                    ..Default::default()
                },
                &[0.5, 2.0],
            )?;
        }
        if what == "wam-lwpr-quick" {
            lwpr_stream(&s, 10_000, 0.5)?;
        }
        if all || what == "online" {
            online_costs(&s, &[500, 1000])?;
        }
    }
    Ok(())
}
