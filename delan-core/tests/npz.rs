//! The npz reader on archives numpy itself wrote (tests/data/npz, made by make_fixtures.py):
//! every layout numpy stores floats in, and every hostile archive of the real-data issue.
use delan_core::dataset::estimate::{EstimateOptions, QddFrom};
use delan_core::dataset::npz::{read_npz, write_npz, MAX_NPZ_VALUES};
use delan_core::dataset::{Samples, TrajectoryDataset, DEFAULT_TEST_LABELS};
use delan_core::train::{train, TrainConfig};
use delan_core::{Activation, Error, Features, Model, ModelConfig, NetworkConfig, PriorConfig};
use std::path::PathBuf;

#[path = "common/zeros_npz.rs"]
mod zeros;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/npz")).join(name)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("delan-npz-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The closed forms of make_fixtures.py: trajectory k, sample i, joint j.
fn expected(k: usize, i: usize, j: usize) -> (f64, f64, f64, f64) {
    let a = 0.1 * i as f64 + j as f64 + k as f64;
    (a.sin(), a.cos(), -a.sin(), 2.0 * a.sin() + a.cos())
}

#[test]
fn savez_and_savez_compressed_give_the_same_values_in_every_layout() {
    let stored = TrajectoryDataset::load_npz(fixture("numpy_savez.npz")).unwrap();
    let deflated = TrajectoryDataset::load_npz(fixture("numpy_savez_compressed.npz")).unwrap();
    assert_eq!(stored, deflated);
    assert_eq!(stored.labels(), ["0", "1"]);
    for (k, tr) in stored.trajectories.iter().enumerate() {
        assert_eq!((tr.len(), tr.n_dof), (24, 2));
        for i in 0..24 {
            assert_eq!(tr.t.as_ref().unwrap()[i], i as f64 / 100.0);
            for j in 0..2 {
                let (q, qd, qdd, tau) = expected(k, i, j);
                let at = i * 2 + j;
                // numpy's sin and Rust's may differ in the last bit; a misplaced element by 1.
                assert!((tr.q[at] - q).abs() < 1e-15, "q {k} {i} {j}");
                assert!(
                    (tr.qd[at] - qd).abs() < 1e-15,
                    "Fortran-ordered qd {k} {i} {j}"
                );
                assert_eq!(tr.qdd[at], f64::from(tr.qdd[at] as f32), "float32 qdd");
                assert!((tr.qdd[at] - qdd).abs() < 1e-7, "qdd {k} {i} {j}");
                assert!(
                    (tr.tau[at] - tau).abs() < 1e-15,
                    "big-endian tau {k} {i} {j}"
                );
            }
        }
    }
}

fn tiny_model() -> ModelConfig {
    ModelConfig::Delan {
        network: NetworkConfig {
            n_dof: 2,
            width: 16,
            depth: 2,
            activation: Activation::SOFTPLUS,
        },
        features: Features::Raw,
        prior: PriorConfig::energy(Default::default()),
    }
}

fn losses(data: &TrajectoryDataset, test: &[&str]) -> Vec<f64> {
    let (tr, _) = data.split_by_labels(test).unwrap();
    let s = Samples::from_trajectories(&tr).unwrap();
    let m = Model::new(
        &tiny_model(),
        &delan_core::Registry::core(),
        candle_core::DType::F32,
        7,
    )
    .unwrap();
    let cfg = TrainConfig {
        epochs: 3,
        batch_size: 256,
        lr: 3e-3,
        ..TrainConfig::default()
    };
    train(&m, &s, None, &cfg, &mut |_| {}).unwrap().loss_history
}

#[test]
fn compressed_data_trains_bit_identically_to_stored_data() {
    // numpy's own pair.
    let a = TrajectoryDataset::load_npz(fixture("numpy_savez.npz")).unwrap();
    let b = TrajectoryDataset::load_npz(fixture("numpy_savez_compressed.npz")).unwrap();
    assert_eq!(losses(&a, &["1"]), losses(&b, &["1"]));
    // The character dataset, deflated by our writer and read back.
    let dir = tmp("deflate");
    let chars = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");
    let original = TrajectoryDataset::load_npz(chars).unwrap();
    let path = dir.join("chars_compressed.npz");
    original.save_npz(&path, true).unwrap();
    assert!(std::fs::metadata(&path).unwrap().len() < std::fs::metadata(chars).unwrap().len());
    let again = TrajectoryDataset::load_npz(&path).unwrap();
    assert_eq!(again, original);
    let l = losses(&original, &DEFAULT_TEST_LABELS);
    assert_eq!(l, losses(&again, &DEFAULT_TEST_LABELS));
    assert!(l.iter().all(|v| v.is_finite()));
}

#[test]
fn a_dataset_without_qdd_gets_it_estimated() {
    // A 5-sample window: the fixture moves 0.1 rad per sample.
    let with = |qdd_from| EstimateOptions {
        qdd_from,
        window: Some(5),
        ..Default::default()
    };
    let (d, reports) =
        TrajectoryDataset::load_npz_with(fixture("numpy_no_qdd.npz"), &with(QddFrom::Q)).unwrap();
    let (d_qd, reports_qd) =
        TrajectoryDataset::load_npz_with(fixture("numpy_no_qdd.npz"), &with(QddFrom::Qd)).unwrap();
    let tr = &d.trajectories[0];
    assert_eq!((reports.len(), d.trajectories.len()), (1, 1));
    let r = &reports[0];
    assert_eq!(r.rate_hz, Some(100.0));
    assert_eq!(serde_json::to_value(r.qdd_source).unwrap(), "savgol_of_q");
    assert_eq!(
        serde_json::to_value(reports_qd[0].qdd_source).unwrap(),
        "savgol_of_qd"
    );
    // q is big-endian float32 in Fortran order.
    for i in 0..24 {
        for j in 0..2 {
            let want = (0.1 * i as f64 + j as f64).sin();
            assert!((tr.q[i * 2 + j] - want).abs() < 1e-7, "q {i} {j}");
        }
    }
    // The fixture's qd = cos(0.1 i + j) is dq/di, a tenth of dq/dt at 100 Hz: the kind of
    // unit bug the consistency check exists for.
    let c = r.qd_consistency.unwrap();
    assert!(c < 0.0, "{c}");
    assert!(
        r.warnings.iter().any(|w| w.contains("agrees poorly")),
        "{:?}",
        r.warnings
    );
    // q = sin(10 t + j): qdd = -100 sin(...); the logged qd = cos(10 t + j) differentiates
    // to -10 sin(...). Within 1 % of the amplitude inside, 3 % in the two edge samples of
    // each end, where the cubic is evaluated off-centre.
    for i in 0..24 {
        for j in 0..2 {
            let s = (0.1 * i as f64 + j as f64).sin();
            let (from_q, from_qd) = (tr.qdd[i * 2 + j], d_qd.trajectories[0].qdd[i * 2 + j]);
            let tol = if (2..22).contains(&i) { 0.01 } else { 0.03 };
            assert!(
                (from_q + 100.0 * s).abs() < 100.0 * tol,
                "{i} {j}: {from_q}"
            );
            assert!(
                (from_qd + 10.0 * s).abs() < 10.0 * tol,
                "{i} {j}: {from_qd}"
            );
        }
    }
}

fn npz_err(name: &str) -> String {
    let e = TrajectoryDataset::load_npz(fixture(name)).unwrap_err();
    assert!(matches!(e, Error::Npz { .. }), "{name}: {e:?}");
    let s = e.to_string();
    assert!(s.contains(name), "the error names the file: {s}");
    s
}

#[test]
fn hostile_archives_get_errors_naming_member_and_problem() {
    for (dtype, name) in [
        ("bool", "'|b1' (bool)"),
        ("int64", "'<i8' (int64)"),
        ("float16", "'<f2' (float16)"),
        ("complex128", "'<c16' (complex128)"),
        ("unicode", "'<U2' (unicode string)"),
        ("structured", "structured dtype"),
    ] {
        let e = npz_err(&format!("dtype_{dtype}.npz"));
        assert!(e.contains("member '0/tau.npy'") && e.contains(name), "{e}");
    }
    let e = npz_err("duplicate.npz");
    assert!(e.contains("'0/q.npy' appears more than once"), "{e}");
    let e = npz_err("huge_shape.npz");
    assert!(
        e.contains("'0/q.npy'") && e.contains("[36028797018963968, 2]") && e.contains("needs"),
        "{e}"
    );
    let e = npz_err("overflow_shape.npz");
    assert!(e.contains("'0/q.npy'") && e.contains("overflows"), "{e}");
    let e = npz_err("lying_size.npz");
    assert!(
        e.contains("'0/q.npy'") && e.contains("more than deflate"),
        "{e}"
    );
    let e = npz_err("truncated.npz");
    assert!(
        e.contains("'0/q.npy'") && e.contains("ends after 40"),
        "{e}"
    );
}

#[test]
fn byte_level_damage_is_an_error_never_a_panic() {
    // Every single-byte corruption and every truncation of a numpy archive: an error or
    // (where the byte was slack, e.g. a timestamp) the original data; never a panic.
    let good = std::fs::read(fixture("numpy_savez_compressed.npz")).unwrap();
    let original = TrajectoryDataset::load_npz(fixture("numpy_savez_compressed.npz")).unwrap();
    let dir = tmp("damage");
    let path = dir.join("damaged.npz");
    let mut outcomes = (0, 0);
    let step = 7; // every 7th byte keeps this under a second
    for at in (0..good.len()).step_by(step) {
        for damaged in [
            {
                let mut b = good.clone();
                b[at] ^= 0xA5;
                b
            },
            good[..at].to_vec(),
        ] {
            std::fs::write(&path, &damaged).unwrap();
            match TrajectoryDataset::load_npz(&path) {
                Ok(d) => {
                    assert_eq!(d, original, "damage at byte {at} changed the data silently");
                    outcomes.0 += 1;
                }
                Err(_) => outcomes.1 += 1,
            }
        }
    }
    assert!(outcomes.1 > outcomes.0, "{outcomes:?}");
}

#[test]
fn huge_values_are_refused_naming_trajectory_field_and_sample() {
    let dir = tmp("huge");
    let path = dir.join("huge.npz");
    let ok = vec![0.5; 10];
    let mut tau = ok.clone();
    tau[7] = 1e300;
    let members: Vec<(String, Vec<usize>, &[f64])> = vec![
        ("a/q".into(), vec![5, 2], &ok),
        ("a/qd".into(), vec![5, 2], &ok),
        ("a/qdd".into(), vec![5, 2], &ok),
        ("a/tau".into(), vec![5, 2], &tau),
    ];
    write_npz(&path, &members, false).unwrap();
    let e = TrajectoryDataset::load_npz(&path).unwrap_err().to_string();
    assert!(
        e.contains("'a'") && e.contains("'tau'") && e.contains("sample 3") && e.contains("1e300"),
        "{e}"
    );
    // The writer's archive is what the reader reads back.
    let m = read_npz(&path).unwrap();
    assert_eq!(m[3].0, "a/tau");
    assert_eq!(m[3].1.data, tau);
}

/// A member that reads as a field once trimmed or lower-cased (`qdd .npy`, `QD.npy`) is an
/// error naming it, not dropped with qdd estimated instead; members of other names (the
/// character data's p and pdot) are still ignored.
#[test]
fn a_misspelt_field_member_is_refused_naming_it() {
    let dir = tmp("misspelt");
    let ok = vec![0.5; 10];
    for (name, field) in [
        ("a/qdd ", "qdd"),
        ("a/QD", "qd"),
        ("a/h", "H"),
        ("a/qdd_", "qdd"),
        ("a/q-dd", "qdd"),
        ("a/Tau.", "tau"),
    ] {
        let path = dir.join("misspelt.npz");
        let members: Vec<(String, Vec<usize>, &[f64])> = vec![
            ("a/q".into(), vec![5, 2], &ok),
            ("a/tau".into(), vec![5, 2], &ok),
            (name.into(), vec![5, 2], &ok),
        ];
        write_npz(&path, &members, false).unwrap();
        let e = TrajectoryDataset::load_npz(&path).unwrap_err().to_string();
        assert!(
            e.contains(&format!("member '{name}.npy' reads as '{field}'")),
            "{name}: {e}"
        );
    }
    let path = dir.join("extra.npz");
    let members: Vec<(String, Vec<usize>, &[f64])> = vec![
        ("a/q".into(), vec![5, 2], &ok),
        ("a/qd".into(), vec![5, 2], &ok),
        ("a/qdd".into(), vec![5, 2], &ok),
        ("a/tau".into(), vec![5, 2], &ok),
        ("a/p".into(), vec![5, 2], &ok),
    ];
    write_npz(&path, &members, false).unwrap();
    assert_eq!(
        TrajectoryDataset::load_npz(&path)
            .unwrap()
            .trajectories
            .len(),
        1
    );
}

/// Members within [`MAX_NPZ_VALUES`] each but past it together: the one that crosses it is
/// refused, naming it and what the earlier members hold (before, all were read: ten such
/// members would be 10 GiB). The first two are read, about 512 MiB for a moment.
#[test]
fn an_archive_past_the_value_bound_in_total_is_refused_at_the_member_that_crosses_it() {
    let half = MAX_NPZ_VALUES as u64 / 2 + 1;
    let dir = tmp("total");
    let p = dir.join("two.npz");
    zeros::zeros_npz(
        &p,
        &[("a/q.npy", 1000), ("a/qd.npy", half), ("a/qdd.npy", half)],
    );
    let e = read_npz(&p).unwrap_err().to_string();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(
        e.contains("two.npz")
            && e.contains("member 'a/qdd.npy'")
            && e.contains(&format!("{} in earlier members", half + 1000))
            && e.contains(&format!("{MAX_NPZ_VALUES} values")),
        "{e}"
    );
}
