//! Real-robot data, checked on logs delan-sim makes: the qdd estimate against the plant's
//! true acceleration at three sensor-noise levels (the table the README quotes; run with
//! `cargo test --test real_data -- --nocapture` to print it), the rate found from q and qd,
//! the qd consistency check catching a unit bug, and time-contiguous splits.
mod common;
use common::simlog::{relative_rms, simulate, LogSpec, SimLog};
use delan_core::dataset::estimate::{
    complete, EstimateOptions, QddFrom, RateSpec, RawTrajectory, Source,
};
use delan_core::dataset::{time_split, Trajectory};

/// (name, q std in rad, qd std in rad/s, bound on the relative RMS error of qdd from qd,
/// the same from q alone). The levels span a good encoder with a tachometer to a coarse
/// encoder with differentiated velocities.
const LEVELS: [(&str, f64, f64, f64, f64); 3] = [
    ("low", 1e-5, 1e-3, 0.02, 0.02),
    ("medium", 1e-4, 1e-2, 0.06, 0.04),
    ("high", 1e-3, 5e-2, 0.25, 0.15),
];
const RATES: [f64; 3] = [100.0, 250.0, 1000.0];

fn raw(log: &SimLog, label: &str, with_qd: bool, with_t: bool) -> RawTrajectory {
    RawTrajectory {
        label: label.into(),
        n_dof: log.n_dof,
        t: with_t.then(|| log.t.clone()),
        q: log.q.clone(),
        qd: with_qd.then(|| log.qd.clone()),
        qdd: None,
        tau: log.tau.clone(),
        truth: None,
    }
}

/// Central difference of qd, the naive estimate: (qd_{i+1} - qd_{i-1}) / 2 dt, one-sided
/// at the ends.
fn central_difference(x: &[f64], n: usize, dt: f64) -> Vec<f64> {
    let len = x.len() / n;
    let mut out = vec![0.0; x.len()];
    for i in 0..len {
        let (a, b) = (i.saturating_sub(1), (i + 1).min(len - 1));
        for j in 0..n {
            out[i * n + j] = (x[b * n + j] - x[a * n + j]) / ((b - a) as f64 * dt);
        }
    }
    out
}

#[test]
fn qdd_estimate_is_within_the_stated_bound_at_three_noise_levels() {
    println!(
        "| robot | rate Hz | noise (q rad, qd rad/s) | SG window | qdd from qd | qdd from q | central diff of qd | bound (qd, q) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for robot in ["two-link", "wam7"] {
        for rate in RATES {
            for (i, (name, q_std, qd_std, bound_qd, bound_q)) in LEVELS.iter().enumerate() {
                let log = simulate(&LogSpec {
                    robot,
                    rate_hz: rate,
                    seconds: 6.0,
                    seed: 7 + i as u64,
                    q_std: *q_std,
                    qd_std: *qd_std,
                });
                let from_qd = EstimateOptions {
                    qdd_from: QddFrom::Qd,
                    ..Default::default()
                };
                let (a, ra) = complete(raw(&log, "a", true, true), &from_qd).unwrap();
                // The default: from q, whether or not qd is logged.
                let opts = EstimateOptions::default();
                let (b, rb) = complete(raw(&log, "b", true, true), &opts).unwrap();
                let (c, _) = complete(raw(&log, "c", false, true), &opts).unwrap();
                assert_eq!(b.qdd, c.qdd);
                assert_eq!(
                    (ra.qdd_source, rb.qdd_source),
                    (Source::SavgolOfQd, Source::SavgolOfQ)
                );
                let e_qd = relative_rms(&a.qdd, &log.qdd_true);
                let e_q = relative_rms(&b.qdd, &log.qdd_true);
                let naive = relative_rms(
                    &central_difference(&log.qd, log.n_dof, 1.0 / rate),
                    &log.qdd_true,
                );
                println!(
                    "| {robot} | {rate} | {name} ({q_std:e}, {qd_std:e}) | {} | {:.2} % | {:.2} % | {:.1} % | {:.0} %, {:.0} % |",
                    ra.savgol_window.unwrap(),
                    100.0 * e_qd,
                    100.0 * e_q,
                    100.0 * naive,
                    100.0 * bound_qd,
                    100.0 * bound_q
                );
                assert!(
                    e_qd < *bound_qd,
                    "{robot} {rate} Hz {name}: qdd from qd {e_qd}"
                );
                assert!(e_q < *bound_q, "{robot} {rate} Hz {name}: qdd from q {e_q}");
                // The estimate beats differentiating the noise.
                assert!(
                    e_qd < naive,
                    "{robot} {rate} Hz {name}: {e_qd} vs naive {naive}"
                );
            }
        }
    }
}

#[test]
fn the_rate_is_inferred_from_q_and_qd_and_a_unit_bug_is_flagged() {
    for (i, rate) in [100.0, 250.0, 1000.0].into_iter().enumerate() {
        let (_, q_std, qd_std, _, _) = LEVELS[2];
        let log = simulate(&LogSpec {
            robot: "wam7",
            rate_hz: rate,
            seconds: 4.0,
            seed: 40 + i as u64,
            q_std,
            qd_std,
        });
        let (_, r) = complete(raw(&log, "x", true, false), &EstimateOptions::default()).unwrap();
        assert_eq!(r.rate_source, Some(Source::InferredFromQd));
        let hz = r.rate_hz.unwrap();
        assert!(
            (hz - rate).abs() < 0.005 * rate,
            "inferred {hz} Hz for {rate}"
        );
        let c = r.qd_consistency.unwrap();
        assert!(c > 0.99, "{c}");
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);

        // qd logged in degrees per second: the rate is given, the consistency check warns.
        let mut deg = raw(&log, "deg", true, false);
        for v in deg.qd.as_mut().unwrap() {
            *v = v.to_degrees();
        }
        let opts = EstimateOptions {
            rate: RateSpec::Hz(rate),
            ..Default::default()
        };
        let (_, r) = complete(deg, &opts).unwrap();
        assert!(r.qd_consistency.unwrap() < 0.9);
        assert!(
            r.warnings.iter().any(|w| w.contains("units, sign and lag")),
            "{:?}",
            r.warnings
        );
    }
    // Neither time stamps nor qd: an error asking for --rate.
    let log = simulate(&LogSpec {
        robot: "two-link",
        rate_hz: 250.0,
        seconds: 1.0,
        seed: 1,
        q_std: 0.0,
        qd_std: 0.0,
    });
    let e = complete(raw(&log, "x", false, false), &EstimateOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("'x'") && e.contains("--rate"), "{e}");
    // qd with the wrong sign: the rate cannot be inferred, and the error says why.
    let mut neg = raw(&log, "neg", true, false);
    neg.qd.as_mut().unwrap().iter_mut().for_each(|v| *v = -*v);
    let e = complete(neg, &EstimateOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("sign") && e.contains("--rate"), "{e}");
}

#[test]
fn time_splits_are_contiguous_tails_of_every_trajectory() {
    let log = simulate(&LogSpec {
        robot: "two-link",
        rate_hz: 100.0,
        seconds: 2.0,
        seed: 3,
        q_std: 0.0,
        qd_std: 0.0,
    });
    let (a, _) = complete(raw(&log, "a", true, true), &EstimateOptions::default()).unwrap();
    let b = Trajectory {
        label: "b".into(),
        ..a.slice(0..150)
    };
    let s = time_split(&[&a, &b], 0.1, 0.2).unwrap();
    let labels = |v: &[Trajectory]| v.iter().map(|t| t.label.clone()).collect::<Vec<_>>();
    assert_eq!(labels(&s.train), ["a[0:140]", "b[0:105]"]);
    assert_eq!(labels(&s.validation), ["a[140:160]", "b[105:120]"]);
    assert_eq!(labels(&s.test), ["a[160:200]", "b[120:150]"]);
    // The pieces are the original samples, in order, and cover it exactly.
    let mut joined = s.train[0].q.clone();
    joined.extend(&s.validation[0].q);
    joined.extend(&s.test[0].q);
    assert_eq!(joined, a.q);
    assert_eq!(s.test[0].t.as_ref().unwrap()[0], a.t.as_ref().unwrap()[160]);
    assert!(time_split(&[&a], 0.5, 0.5).is_err());
    assert!(time_split(&[&a], 0.0, f64::NAN).is_err());
    let tiny = a.slice(0..3);
    let e = time_split(&[&tiny], 0.0, 0.1).unwrap_err().to_string();
    assert!(e.contains("a[0:3]") && e.contains("too few"), "{e}");
}
