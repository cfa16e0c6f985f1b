//! The baseline learners (GPR, SVR, LWPR) against closed forms, naive solves, finite
//! differences, their own serialisation and bad input.
use delan_core::learners::gpr::{log_marginal_likelihood, optimize_hyperparameters, GprKind};
use delan_core::learners::{
    mse, Gpr, GprConfig, Hyper, InducingSelection, Lwpr, LwprConfig, OnlineGpr, OnlineSvr,
    Regressor, SparseConfig, Standardizer, Svr, SvrConfig, SvrParams,
};
use delan_core::Error;
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn uniform(rows: usize, d: usize, lo: f64, hi: f64, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..rows * d).map(|_| rng.gen_range(lo..hi)).collect()
}

fn f2(x: &[f64]) -> f64 {
    x[0].sin() * (0.7 * x[1]).cos() + 0.3 * x[1]
}

fn map_rows(x: &[f64], d: usize, f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    x.chunks_exact(d).map(f).collect()
}

/// The message of a configuration error: a combination (`Config`) or one setting out of
/// range (`Invalid`, which names the field and the value); anything else fails the test.
fn config_message(e: Error) -> String {
    match e {
        Error::Config(m) => m,
        e @ Error::Invalid { .. } => e.to_string(),
        other => panic!("expected a configuration error, got {other:?}"),
    }
}

// ---------------------------------------------------------------- GPR

#[test]
fn gp_recovers_a_noise_free_function() {
    let x = uniform(120, 2, -2.0, 2.0, 1);
    let y = map_rows(&x, 2, f2);
    let gp = Gpr::fit(&x, 2, &y, 1, &GprConfig::default()).unwrap();
    assert_eq!(gp.kind, GprKind::Exact);
    let xt = uniform(200, 2, -1.8, 1.8, 2);
    let yt = map_rows(&xt, 2, f2);
    let pred = gp.predict_batch(&xt).unwrap();
    let err = mse(&pred, &yt);
    assert!(err < 1e-5, "test MSE {err}");
    // The fitted noise is tiny for noise-free data.
    let h = &gp.joints[0].hyper;
    assert!(h.noise_std < 0.01, "noise std {}", h.noise_std);
    // Variance: ~0 at a training input, back to the prior sf^2 far from the data.
    let mut ws = gp.workspace();
    let (mut m, mut v) = ([0.0], [0.0]);
    gp.predict_with_variance(&x[..2], &mut m, &mut v, &mut ws)
        .unwrap();
    assert!(
        v[0] < 1e-4 * gp.y_std.scale[0].powi(2),
        "variance at a sample {}",
        v[0]
    );
    assert!((m[0] - y[0]).abs() < 1e-3);
    gp.predict_with_variance(&[40.0, -40.0], &mut m, &mut v, &mut ws)
        .unwrap();
    let prior = (h.signal_std * gp.y_std.scale[0]).powi(2);
    assert!(
        (v[0] - prior).abs() < 1e-9 * prior,
        "far variance {} vs prior {prior}",
        v[0]
    );
    assert!(
        (m[0] - gp.y_std.mean[0]).abs() < 1e-9,
        "far mean is the prior mean"
    );
}

#[test]
fn log_likelihood_gradient_matches_finite_differences() {
    let d = 3;
    let x = uniform(25, d, -1.0, 1.0, 3);
    let y = map_rows(&x, d, |r| r[0] - 2.0 * r[1] * r[2] + (3.0 * r[2]).sin());
    let hyper = Hyper {
        lengthscales: vec![0.7, 1.3, 0.4],
        signal_std: 1.1,
        noise_std: 0.2,
    };
    let (_, grad) = log_marginal_likelihood(&x, d, &y, &hyper, 1e-6).unwrap();
    let theta = hyper.to_log();
    for k in 0..theta.len() {
        let h = 1e-5;
        let mut tp = theta.clone();
        tp[k] += h;
        let mut tm = theta.clone();
        tm[k] -= h;
        let lp = log_marginal_likelihood(&x, d, &y, &Hyper::from_log(&tp).unwrap(), 1e-6)
            .unwrap()
            .0;
        let lm = log_marginal_likelihood(&x, d, &y, &Hyper::from_log(&tm).unwrap(), 1e-6)
            .unwrap()
            .0;
        let fd = (lp - lm) / (2.0 * h);
        assert!(
            (grad[k] - fd).abs() < 1e-6 * (1.0 + fd.abs()),
            "theta[{k}]: analytic {} vs finite difference {fd}",
            grad[k]
        );
    }
}

#[test]
fn log_likelihood_matches_the_dense_formula() {
    let d = 2;
    let x = uniform(15, d, -1.0, 1.0, 4);
    let y = map_rows(&x, d, f2);
    let h = Hyper {
        lengthscales: vec![0.5, 0.9],
        signal_std: 0.8,
        noise_std: 0.3,
    };
    let (ll, _) = log_marginal_likelihood(&x, d, &y, &h, 0.0).unwrap();
    let n = 15;
    let k = DMatrix::from_fn(n, n, |i, j| {
        h.kernel(&x[i * d..(i + 1) * d], &x[j * d..(j + 1) * d]) + if i == j { 0.09 } else { 0.0 }
    });
    let yv = DVector::from_vec(y);
    let a = k.clone().lu().solve(&yv).unwrap();
    let naive = -0.5 * yv.dot(&a)
        - 0.5 * k.determinant().ln()
        - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
    assert!((ll - naive).abs() < 1e-10, "{ll} vs {naive}");
}

#[test]
fn optimisation_finds_a_stationary_point_of_higher_likelihood() {
    let d = 2;
    let x = uniform(60, d, -2.0, 2.0, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let y: Vec<f64> = map_rows(&x, d, f2)
        .into_iter()
        .map(|v| v + 0.05 * rng.gen_range(-1.0..1.0))
        .collect();
    let cfg = GprConfig {
        max_iters: 200,
        ..Default::default()
    };
    let init = Hyper::isotropic(d, 1.0, 1.0, 0.1);
    let (h, ll) = optimize_hyperparameters(&x, d, &y, &init, &cfg).unwrap();
    let (ll0, _) = log_marginal_likelihood(&x, d, &y, &init, cfg.jitter).unwrap();
    let (ll1, g) = log_marginal_likelihood(&x, d, &y, &h, cfg.jitter).unwrap();
    assert!((ll - ll1).abs() < 1e-9);
    assert!(ll1 > ll0 + 1.0, "likelihood {ll0} -> {ll1}");
    let gnorm = g.iter().map(|g| g * g).sum::<f64>().sqrt();
    assert!(gnorm < 1e-3, "gradient norm at the optimum {gnorm}");
    // Uniform noise of half-width 0.05 has std 0.029.
    assert!(
        (h.noise_std - 0.029).abs() < 0.015,
        "noise std {}",
        h.noise_std
    );
}

#[test]
fn cholesky_prediction_matches_a_naive_solve() {
    let d = 2;
    let x = uniform(40, d, -2.0, 2.0, 7);
    let y: Vec<f64> = map_rows(&x, d, f2)
        .into_iter()
        .flat_map(|v| [v, 2.0 - v * v])
        .collect();
    let hypers = vec![
        Hyper {
            lengthscales: vec![0.8, 1.5],
            signal_std: 1.2,
            noise_std: 0.1,
        },
        Hyper::isotropic(d, 0.6, 0.9, 0.05),
    ];
    let x_std = Standardizer::fit(&x, d);
    let y_std = Standardizer::fit(&y, 2);
    let gp = Gpr::fit_exact_with(
        &x,
        d,
        &y,
        2,
        x_std.clone(),
        y_std.clone(),
        hypers.clone(),
        0.0,
    )
    .unwrap();
    let xs = x_std.apply_all(&x);
    let xt = uniform(10, d, -2.5, 2.5, 8);
    let mut ws = gp.workspace();
    for (j, h) in hypers.iter().enumerate() {
        let n = 40;
        let k = DMatrix::from_fn(n, n, |a, b| {
            h.kernel(&xs[a * d..(a + 1) * d], &xs[b * d..(b + 1) * d])
                + if a == b { h.noise_std.powi(2) } else { 0.0 }
        });
        let yj = DVector::from_vec(y_std.column(&y, j));
        let lu = k.lu();
        let alpha = lu.solve(&yj).unwrap();
        for xr in xt.chunks_exact(d) {
            let mut z = [0.0; 2];
            x_std.apply(xr, &mut z);
            let ks = DVector::from_fn(n, |a, _| h.kernel(&z, &xs[a * d..(a + 1) * d]));
            let mean = y_std.mean[j] + y_std.scale[j] * ks.dot(&alpha);
            let var =
                (h.signal_std.powi(2) - ks.dot(&lu.solve(&ks).unwrap())) * y_std.scale[j].powi(2);
            let (mut m, mut v) = ([0.0; 2], [0.0; 2]);
            gp.predict_with_variance(xr, &mut m, &mut v, &mut ws)
                .unwrap();
            let mut out = [0.0; 2];
            gp.predict(xr, &mut out).unwrap();
            assert!(
                (m[j] - mean).abs() < 1e-10 * (1.0 + mean.abs()),
                "{} vs {mean}",
                m[j]
            );
            assert!((out[j] - mean).abs() < 1e-10 * (1.0 + mean.abs()));
            assert!((v[j] - var).abs() < 1e-9, "variance {} vs {var}", v[j]);
        }
    }
}

#[test]
fn fitc_with_every_sample_inducing_is_the_exact_gp() {
    let d = 2;
    let x = uniform(50, d, -2.0, 2.0, 9);
    let y = map_rows(&x, d, f2);
    let base = GprConfig {
        optimize: false,
        init_lengthscale: 0.9,
        init_noise_std: 0.05,
        jitter: 1e-10,
        ..Default::default()
    };
    let exact = Gpr::fit(&x, d, &y, 1, &base).unwrap();
    let sparse = Gpr::fit(
        &x,
        d,
        &y,
        1,
        &GprConfig {
            sparse: Some(SparseConfig {
                inducing: 50,
                selection: InducingSelection::Random,
                kmeans_iters: 0,
            }),
            ..base
        },
    )
    .unwrap();
    assert_eq!(sparse.kind, GprKind::Fitc);
    let xt = uniform(30, d, -2.5, 2.5, 10);
    let (mut we, mut wsp) = (exact.workspace(), sparse.workspace());
    for xr in xt.chunks_exact(d) {
        let (mut me, mut ve, mut ms, mut vs) = ([0.0], [0.0], [0.0], [0.0]);
        exact
            .predict_with_variance(xr, &mut me, &mut ve, &mut we)
            .unwrap();
        sparse
            .predict_with_variance(xr, &mut ms, &mut vs, &mut wsp)
            .unwrap();
        assert!((me[0] - ms[0]).abs() < 1e-6, "mean {} vs {}", me[0], ms[0]);
        assert!(
            (ve[0] - vs[0]).abs() < 1e-6,
            "variance {} vs {}",
            ve[0],
            vs[0]
        );
    }
}

#[test]
fn fitc_with_few_inducing_points_fits_many_samples() {
    let d = 2;
    let x = uniform(3000, d, -2.0, 2.0, 11);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let y: Vec<f64> = map_rows(&x, d, f2)
        .into_iter()
        .map(|v| v + 0.02 * rng.gen_range(-1.0..1.0))
        .collect();
    let cfg = GprConfig {
        hyper_subset: 300,
        max_exact: 1000,
        sparse: Some(SparseConfig {
            inducing: 60,
            selection: InducingSelection::KMeans,
            kmeans_iters: 10,
        }),
        ..Default::default()
    };
    let gp = Gpr::fit(&x, d, &y, 1, &cfg).unwrap();
    assert_eq!(gp.basis_len(), 60);
    let xt = uniform(300, d, -1.8, 1.8, 13);
    let err = mse(&gp.predict_batch(&xt).unwrap(), &map_rows(&xt, d, f2));
    assert!(
        err < 1e-4,
        "FITC test MSE against the noise-free function {err}"
    );
    // The exact GP refuses this many samples and says what to do.
    let msg = config_message(
        Gpr::fit(
            &x,
            d,
            &y,
            1,
            &GprConfig {
                sparse: None,
                ..cfg
            },
        )
        .unwrap_err(),
    );
    assert!(msg.contains("max_exact") && msg.contains("sparse"), "{msg}");
}

#[test]
fn gp_round_trips_through_json_bit_for_bit() {
    let d = 2;
    let x = uniform(80, d, -2.0, 2.0, 14);
    let y: Vec<f64> = map_rows(&x, d, f2)
        .into_iter()
        .flat_map(|v| [v, v * v])
        .collect();
    for sparse in [
        None,
        Some(SparseConfig {
            inducing: 20,
            ..Default::default()
        }),
    ] {
        let cfg = GprConfig {
            hyper_subset: 40,
            max_iters: 10,
            sparse,
            ..Default::default()
        };
        let gp = Gpr::fit(&x, d, &y, 2, &cfg).unwrap();
        let json = serde_json::to_string(&gp).unwrap();
        let back: Gpr = serde_json::from_str(&json).unwrap();
        assert_eq!(gp, back);
        let xt = uniform(20, d, -3.0, 3.0, 15);
        let (mut wa, mut wb) = (gp.workspace(), back.workspace());
        for xr in xt.chunks_exact(d) {
            let (mut ma, mut va, mut mb, mut vb) = ([0.0; 2], [0.0; 2], [0.0; 2], [0.0; 2]);
            gp.predict_with_variance(xr, &mut ma, &mut va, &mut wa)
                .unwrap();
            back.predict_with_variance(xr, &mut mb, &mut vb, &mut wb)
                .unwrap();
            assert_eq!(ma, mb);
            assert_eq!(va, vb);
        }
        // A corrupted file is refused, not a panic at prediction time.
        let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
        v["joints"][1]["alpha"].as_array_mut().unwrap().pop();
        let err = serde_json::from_value::<Gpr>(v).unwrap_err().to_string();
        assert!(err.contains("alpha"), "{err}");
    }
}

#[test]
fn gp_refuses_bad_configuration_and_input() {
    let x = uniform(10, 2, -1.0, 1.0, 16);
    let y = map_rows(&x, 2, f2);
    let cases: Vec<(GprConfig, &str)> = vec![
        (
            GprConfig {
                init_lengthscale: 0.0,
                ..Default::default()
            },
            "gpr.init_lengthscale",
        ),
        (
            GprConfig {
                init_noise_std: -1.0,
                ..Default::default()
            },
            "gpr.init_noise_std",
        ),
        (
            GprConfig {
                init_signal_std: f64::NAN,
                ..Default::default()
            },
            "gpr.init_signal_std",
        ),
        (
            GprConfig {
                jitter: 2.0,
                ..Default::default()
            },
            "gpr.jitter",
        ),
        (
            GprConfig {
                hyper_subset: 1,
                ..Default::default()
            },
            "gpr.hyper_subset",
        ),
        (
            GprConfig {
                max_iters: 0,
                ..Default::default()
            },
            "gpr.max_iters",
        ),
        (
            GprConfig {
                sparse: Some(SparseConfig {
                    inducing: 0,
                    ..Default::default()
                }),
                ..Default::default()
            },
            "gpr.sparse.inducing",
        ),
    ];
    for (cfg, field) in cases {
        let msg = config_message(Gpr::fit(&x, 2, &y, 1, &cfg).unwrap_err());
        assert!(msg.contains(field), "{field}: {msg}");
    }
    let cfg = GprConfig::default();
    assert!(matches!(
        Gpr::fit(&x[..19], 2, &y, 1, &cfg),
        Err(Error::Length { name: "x", .. })
    ));
    assert!(matches!(
        Gpr::fit(&x, 2, &y[..9], 1, &cfg),
        Err(Error::Length { name: "y", .. })
    ));
    let mut bad = y.clone();
    bad[4] = f64::INFINITY;
    assert!(matches!(
        Gpr::fit(&x, 2, &bad, 1, &cfg),
        Err(Error::NonFinite {
            name: "y",
            index: 4
        })
    ));
    let gp = Gpr::fit(
        &x,
        2,
        &y,
        1,
        &GprConfig {
            optimize: false,
            ..cfg
        },
    )
    .unwrap();
    let mut out = [0.0];
    assert!(matches!(
        gp.predict(&[0.0], &mut out),
        Err(Error::Length { name: "x", .. })
    ));
    assert!(matches!(
        gp.predict(&[0.0, f64::NAN], &mut out),
        Err(Error::NonFinite {
            name: "x",
            index: 1
        })
    ));
    assert!(matches!(
        gp.predict(&[0.0; 2], &mut [0.0; 2]),
        Err(Error::Length { name: "out", .. })
    ));
}

#[test]
fn online_gp_keeps_a_bounded_window_and_refits_on_it() {
    let d = 2;
    let x = uniform(90, d, -2.0, 2.0, 17);
    let y = map_rows(&x, d, f2);
    let cfg = GprConfig {
        hyper_subset: 30,
        max_iters: 10,
        ..Default::default()
    };
    let mut online = OnlineGpr::new(d, 1, 30, cfg).unwrap();
    for (xr, yr) in x[..60].chunks_exact(d).zip(y[..30].chunks_exact(1)) {
        online.push(xr, yr).unwrap();
    }
    let first = online.refit().unwrap().clone();
    for (xr, yr) in x[60..].chunks_exact(d).zip(y[30..].chunks_exact(1)) {
        online.push(xr, yr).unwrap();
    }
    assert_eq!(online.window().len(), 30);
    let second = online.refit().unwrap().clone();
    assert_eq!(second.basis_len(), 30);
    // The second refit is the exact GP on the last 30 samples with the first's settings.
    let hypers = first.joints.iter().map(|j| j.hyper.clone()).collect();
    let direct = Gpr::fit_exact_with(
        &x[120..],
        d,
        &y[60..],
        1,
        first.x_std.clone(),
        first.y_std.clone(),
        hypers,
        1e-6,
    )
    .unwrap();
    for xr in uniform(10, d, -2.0, 2.0, 18).chunks_exact(d) {
        let (mut a, mut b) = ([0.0], [0.0]);
        second.predict(xr, &mut a).unwrap();
        direct.predict(xr, &mut b).unwrap();
        assert!((a[0] - b[0]).abs() < 1e-9, "{} vs {}", a[0], b[0]);
    }
    assert!(OnlineGpr::new(d, 1, 1, GprConfig::default()).is_err());
}

// ---------------------------------------------------------------- SVR

#[test]
fn svr_keeps_its_samples_in_the_epsilon_tube() {
    let rows = 80;
    let x: Vec<f64> = (0..rows)
        .map(|i| -3.0 + 6.0 * i as f64 / (rows - 1) as f64)
        .collect();
    let y: Vec<f64> = x.iter().map(|v| v.sin()).collect();
    let eps = 0.1;
    let p = SvrParams {
        c: 1000.0,
        epsilon: eps,
        gamma: 1.0,
    };
    let cfg = SvrConfig {
        tolerance: 1e-6,
        ..Default::default()
    };
    let svr = Svr::fit(&x, 1, &y, 1, &[p], &cfg).unwrap();
    let scale = svr.y_std.scale[0];
    let joint = &svr.joints[0];
    let pred = svr.predict_batch(&x).unwrap();
    let tol = 1e-4 * scale;
    let sv: Vec<f64> = joint
        .support
        .iter()
        .map(|s| svr.x_std.mean[0] + s * svr.x_std.scale[0])
        .collect();
    let mut inside = 0;
    for (i, (xi, (pi, yi))) in x.iter().zip(pred.iter().zip(&y)).enumerate() {
        let r = (pi - yi).abs();
        // C is large and sin is smooth: every sample ends within the tube.
        assert!(
            r <= eps * scale + tol,
            "sample {i}: |residual| {r} > {}",
            eps * scale
        );
        let is_sv = sv.iter().any(|s| (s - xi).abs() < 1e-12);
        if r < eps * scale - tol {
            inside += 1;
            // Strictly inside the tube: no weight (KKT).
            assert!(!is_sv, "sample {i} inside the tube is a support vector");
        } else if is_sv {
            // A support vector sits on the tube's boundary.
            assert!((r - eps * scale).abs() <= tol, "support vector {i} at {r}");
        }
    }
    assert!(inside > rows / 2, "only {inside} samples strictly inside");
    let coefs = &joint.coef;
    assert!(coefs.iter().all(|c| c.abs() <= 1000.0 + 1e-9));
    // A ten times narrower tube holds the samples too, with more support vectors.
    let narrow = Svr::fit(&x, 1, &y, 1, &[SvrParams { epsilon: 0.01, ..p }], &cfg).unwrap();
    let worst = narrow
        .predict_batch(&x)
        .unwrap()
        .iter()
        .zip(&y)
        .map(|(p, y)| (p - y).abs())
        .fold(0.0, f64::max);
    assert!(
        worst <= 0.01 * scale + tol,
        "narrow tube: worst residual {worst}"
    );
    assert!(
        narrow.joints[0].coef.len() > joint.coef.len(),
        "{} vs {}",
        narrow.joints[0].coef.len(),
        joint.coef.len()
    );
}

#[test]
fn svr_search_picks_the_best_validation_candidate() {
    let d = 2;
    let x = uniform(150, d, -2.0, 2.0, 19);
    let y = map_rows(&x, d, f2);
    let xv = uniform(60, d, -2.0, 2.0, 20);
    let yv = map_rows(&xv, d, f2);
    let cfg = SvrConfig {
        c_grid: vec![1.0, 30.0],
        epsilon_grid: vec![0.02, 0.2],
        gamma_grid: vec![0.1, 1.0],
        refit_on_validation: false,
        ..Default::default()
    };
    let best = Svr::fit_search(&x, &y, &xv, &yv, d, 1, &cfg).unwrap();
    let chosen = best.joints[0].params;
    let mut scores = Vec::new();
    for &gamma in &cfg.gamma_grid {
        for &c in &cfg.c_grid {
            for &epsilon in &cfg.epsilon_grid {
                let p = SvrParams { c, epsilon, gamma };
                let m = Svr::fit(&x, d, &y, 1, &[p], &cfg).unwrap();
                scores.push((mse(&m.predict_batch(&xv).unwrap(), &yv), p));
            }
        }
    }
    let min = scores.iter().map(|s| s.0).fold(f64::INFINITY, f64::min);
    let own = mse(&best.predict_batch(&xv).unwrap(), &yv);
    assert!(
        (own - min).abs() < 1e-12 * (1.0 + min),
        "chosen {chosen:?}: {own} vs best {min}"
    );
    let scale2 = best.y_std.scale[0].powi(2);
    assert!((best.joints[0].validation_mse.unwrap() * scale2 - own).abs() < 1e-12);
    // Refitting on both splits keeps the chosen hyperparameters.
    let refit = Svr::fit_search(
        &x,
        &y,
        &xv,
        &yv,
        d,
        1,
        &SvrConfig {
            refit_on_validation: true,
            ..cfg
        },
    )
    .unwrap();
    assert_eq!(refit.joints[0].params, chosen);
}

#[test]
fn svr_round_trips_and_refuses_bad_input() {
    let d = 2;
    let x = uniform(60, d, -2.0, 2.0, 21);
    let y: Vec<f64> = map_rows(&x, d, f2)
        .into_iter()
        .flat_map(|v| [v, -v])
        .collect();
    let p = SvrParams {
        c: 10.0,
        epsilon: 0.05,
        gamma: 0.5,
    };
    let svr = Svr::fit(&x, d, &y, 2, &[p], &SvrConfig::default()).unwrap();
    let back: Svr = serde_json::from_str(&serde_json::to_string(&svr).unwrap()).unwrap();
    assert_eq!(svr, back);
    let xt = uniform(20, d, -3.0, 3.0, 22);
    assert_eq!(
        svr.predict_batch(&xt).unwrap(),
        back.predict_batch(&xt).unwrap()
    );

    let cases: Vec<(SvrConfig, &str)> = vec![
        (
            SvrConfig {
                c_grid: vec![],
                ..Default::default()
            },
            "svr.c_grid",
        ),
        (
            SvrConfig {
                c_grid: vec![1.0, -1.0],
                ..Default::default()
            },
            "svr.c_grid[1]",
        ),
        (
            SvrConfig {
                epsilon_grid: vec![-0.1],
                ..Default::default()
            },
            "svr.epsilon_grid[0]",
        ),
        (
            SvrConfig {
                gamma_grid: vec![0.0],
                ..Default::default()
            },
            "svr.gamma_grid[0]",
        ),
        (
            SvrConfig {
                tolerance: 0.0,
                ..Default::default()
            },
            "svr.tolerance",
        ),
        (
            SvrConfig {
                max_train: 1,
                ..Default::default()
            },
            "svr.max_train",
        ),
    ];
    for (cfg, field) in cases {
        let msg = config_message(Svr::fit(&x, d, &y, 2, &[p], &cfg).unwrap_err());
        assert!(msg.contains(field), "{field}: {msg}");
    }
    let msg = config_message(
        Svr::fit(
            &x,
            d,
            &y,
            2,
            &[SvrParams { gamma: -1.0, ..p }],
            &SvrConfig::default(),
        )
        .unwrap_err(),
    );
    assert!(msg.contains("gamma"), "{msg}");
    let msg =
        config_message(Svr::fit(&x, d, &y, 2, &[p, p, p], &SvrConfig::default()).unwrap_err());
    assert!(msg.contains("3 hyperparameter sets for 2 joints"), "{msg}");
    assert!(matches!(
        Svr::fit_search(&x, &y, &x[..5], &y[..4], d, 2, &SvrConfig::default()),
        Err(Error::Length { name: "x_val", .. })
    ));
}

#[test]
fn online_svr_refits_on_its_window() {
    let d = 2;
    let x = uniform(100, d, -2.0, 2.0, 23);
    let y = map_rows(&x, d, f2);
    let p = SvrParams {
        c: 10.0,
        epsilon: 0.05,
        gamma: 0.5,
    };
    let mut online = OnlineSvr::new(d, 1, 40, &[p], 1e-3).unwrap();
    for (xr, yr) in x.chunks_exact(d).zip(y.chunks_exact(1)) {
        online.push(xr, yr).unwrap();
    }
    assert_eq!(online.window().len(), 40);
    let m = online.refit().unwrap();
    let err = mse(&m.predict_batch(&x[120..]).unwrap(), &y[60..]);
    assert!(err < 0.01, "fit on its own window: {err}");
    assert!(OnlineSvr::new(d, 1, 40, &[SvrParams { c: 0.0, ..p }], 1e-3).is_err());
}

// ---------------------------------------------------------------- LWPR

#[test]
fn lwpr_reproduces_a_linear_function_in_one_dimension_exactly() {
    // One wide field (D tiny); with d = 1 a single PLS projection is ordinary weighted
    // least squares, so a line is fitted to rounding error.
    let cfg = LwprConfig {
        init_d: 1e-8,
        update_d: false,
        passes: 1,
        ..Default::default()
    };
    let x = uniform(200, 1, -3.0, 3.0, 24);
    let y: Vec<f64> = x.iter().map(|v| 1.7 * v - 0.4).collect();
    let model = Lwpr::fit(&x, 1, &y, 1, &cfg).unwrap();
    assert_eq!(model.field_counts(), vec![1]);
    for v in [-2.5, 0.0, 1.0, 2.9] {
        let mut out = [0.0];
        model.predict(&[v], &mut out).unwrap();
        assert!((out[0] - (1.7 * v - 0.4)).abs() < 1e-12, "{v}: {}", out[0]);
    }
}

#[test]
fn lwpr_converges_on_a_linear_function_in_three_dimensions() {
    // With d > 1 incremental PLS mixes statistics gathered along directions u that are
    // still turning, so a line is approached at the statistical rate, not in one step.
    let d = 3;
    let cfg = LwprConfig {
        init_d: 1e-8,
        update_d: false,
        init_projections: 3,
        passes: 1,
        ..Default::default()
    };
    let a = [0.8, -1.2, 0.5];
    let lin = |r: &[f64]| a[0] * r[0] + a[1] * r[1] + a[2] * r[2] + 0.3;
    let xt = uniform(100, d, -1.0, 1.0, 26);
    let yt = map_rows(&xt, d, lin);
    let err = |samples: usize| {
        let x = uniform(samples, d, -1.0, 1.0, 25);
        let model = Lwpr::fit(&x, d, &map_rows(&x, d, lin), 1, &cfg).unwrap();
        assert_eq!(model.field_counts(), vec![1]);
        mse(&model.predict_batch(&xt).unwrap(), &yt)
    };
    let (e2k, e100k) = (err(2_000), err(100_000));
    // The function's variance is 0.78.
    assert!(e100k < 1e-5, "test MSE after 100k samples {e100k}");
    assert!(e100k < e2k / 50.0, "{e2k} -> {e100k}");
}

fn smooth_2d(cfg: &LwprConfig, samples: usize) -> (f64, Lwpr) {
    let x = uniform(samples, 2, -2.0, 2.0, 27);
    let y = map_rows(&x, 2, f2);
    let model = Lwpr::fit(&x, 2, &y, 1, cfg).unwrap();
    let xt = uniform(400, 2, -1.8, 1.8, 28);
    (
        mse(&model.predict_batch(&xt).unwrap(), &map_rows(&xt, 2, f2)),
        model,
    )
}

#[test]
fn lwpr_converges_on_a_smooth_2d_function() {
    let cfg = LwprConfig {
        init_d: 16.0,
        passes: 1,
        ..Default::default()
    };
    let (e_small, m_small) = smooth_2d(&cfg, 1_000);
    let (e_big, m_big) = smooth_2d(&cfg, 20_000);
    // The function's variance is ~0.45: LWPR ends within 0.05 % of it, improves with data
    // and stops adding fields once the input space is covered.
    assert!(e_big < 2e-4, "test MSE after 20k samples {e_big}");
    assert!(e_big < e_small, "{e_small} -> {e_big}");
    let (k_small, k_big) = (m_small.field_counts()[0], m_big.field_counts()[0]);
    assert!(k_big < k_small * 2, "fields {k_small} -> {k_big}");
}

#[test]
fn lwpr_distance_metric_adaptation_narrows_too_wide_fields() {
    let wide = LwprConfig {
        init_d: 4.0,
        passes: 1,
        ..Default::default()
    };
    let (e_adapt, m_adapt) = smooth_2d(&wide, 50_000);
    let (e_fixed, m_fixed) = smooth_2d(
        &LwprConfig {
            update_d: false,
            ..wide.clone()
        },
        50_000,
    );
    assert!(
        e_adapt < e_fixed / 3.0,
        "adapted {e_adapt} vs fixed {e_fixed}"
    );
    let mean_trace = |m: &Lwpr| {
        let f = &m.joints[0].fields;
        f.iter().map(|f| f.dist[0] + f.dist[3]).sum::<f64>() / f.len() as f64
    };
    assert_eq!(mean_trace(&m_fixed), 8.0);
    assert!(
        mean_trace(&m_adapt) > 8.0,
        "trace of D {}",
        mean_trace(&m_adapt)
    );
}

#[test]
fn lwpr_round_trips_and_keeps_learning_identically() {
    let d = 2;
    let x = uniform(600, d, -2.0, 2.0, 29);
    let y: Vec<f64> = map_rows(&x, d, f2)
        .into_iter()
        .flat_map(|v| [v, 3.0 * v])
        .collect();
    let cfg = LwprConfig {
        init_d: 4.0,
        passes: 1,
        ..Default::default()
    };
    let mut a = Lwpr::fit(&x[..800], d, &y[..800], 2, &cfg).unwrap();
    let mut b: Lwpr = serde_json::from_str(&serde_json::to_string(&a).unwrap()).unwrap();
    assert_eq!(a, b);
    let xt = uniform(50, d, -2.0, 2.0, 30);
    assert_eq!(a.predict_batch(&xt).unwrap(), b.predict_batch(&xt).unwrap());
    for (xr, yr) in x[800..].chunks_exact(d).zip(y[800..].chunks_exact(2)) {
        a.update(xr, yr).unwrap();
        b.update(xr, yr).unwrap();
    }
    assert_eq!(a, b);
    assert_eq!(a.predict_batch(&xt).unwrap(), b.predict_batch(&xt).unwrap());
    // Corrupted field state is refused on load.
    let mut v: serde_json::Value = serde_json::to_value(&a).unwrap();
    v["joints"][0]["fields"][0]["beta"]
        .as_array_mut()
        .unwrap()
        .push(1.0.into());
    let err = serde_json::from_value::<Lwpr>(v).unwrap_err().to_string();
    assert!(err.contains("fields[0].beta"), "{err}");
}

#[test]
fn lwpr_refuses_bad_configuration_and_input() {
    let x = uniform(10, 2, -1.0, 1.0, 31);
    let y = map_rows(&x, 2, f2);
    let cases: Vec<(LwprConfig, &str)> = vec![
        (
            LwprConfig {
                init_d: 0.0,
                ..Default::default()
            },
            "lwpr.init_d",
        ),
        (
            LwprConfig {
                w_gen: 1.0,
                ..Default::default()
            },
            "lwpr.w_gen",
        ),
        (
            LwprConfig {
                init_lambda: 1.5,
                ..Default::default()
            },
            "lwpr.init_lambda",
        ),
        (
            LwprConfig {
                final_lambda: 0.0,
                ..Default::default()
            },
            "lwpr.final_lambda",
        ),
        (
            LwprConfig {
                tau_lambda: -0.1,
                ..Default::default()
            },
            "lwpr.tau_lambda",
        ),
        (
            LwprConfig {
                add_threshold: 0.0,
                ..Default::default()
            },
            "lwpr.add_threshold",
        ),
        (
            LwprConfig {
                init_projections: 0,
                ..Default::default()
            },
            "lwpr.init_projections",
        ),
        (
            LwprConfig {
                init_alpha: f64::NAN,
                ..Default::default()
            },
            "lwpr.init_alpha",
        ),
        (
            LwprConfig {
                penalty: -1.0,
                ..Default::default()
            },
            "lwpr.penalty",
        ),
        (
            LwprConfig {
                max_fields: 0,
                ..Default::default()
            },
            "lwpr.max_fields",
        ),
        (
            LwprConfig {
                passes: 0,
                ..Default::default()
            },
            "lwpr.passes",
        ),
    ];
    for (cfg, field) in cases {
        let msg = config_message(Lwpr::fit(&x, 2, &y, 1, &cfg).unwrap_err());
        assert!(msg.contains(field), "{field}: {msg}");
    }
    let mut m = Lwpr::fit(&x, 2, &y, 1, &LwprConfig::default()).unwrap();
    assert!(matches!(
        m.update(&[0.0], &[0.0]),
        Err(Error::Length { name: "x", .. })
    ));
    assert!(matches!(
        m.update(&[0.0, 0.0], &[f64::NAN]),
        Err(Error::NonFinite {
            name: "y",
            index: 0
        })
    ));
    let msg = config_message(
        Lwpr::new(
            2,
            1,
            LwprConfig::default(),
            Standardizer::identity(3),
            Standardizer::identity(1),
        )
        .unwrap_err(),
    );
    assert!(msg.contains("lwpr.x_std"), "{msg}");
}
