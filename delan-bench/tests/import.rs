//! `delan import` and the real-data paths of `delan train`/`eval` end to end: CSV logs made
//! by delan-sim imported and trained on beside the true accelerations, and every hostile
//! dataset of the real-data issue refused with an error naming it, no checkpoint written.
mod common;
use common::{delan, json};

#[allow(dead_code)]
#[path = "../../tests/common/simlog.rs"]
mod simlog;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Output;

fn tmp(name: &str) -> PathBuf {
    common::scratch("import", name)
}

fn fails_with(out: &Output, needle: &str) -> String {
    assert!(!out.status.success(), "should fail");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(err.contains(needle), "stderr lacks '{needle}': {err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// Writes `runs` two-link logs at 250 Hz as CSV (header t, q, qd, tau; no qdd) and returns
/// the file paths and the true qdd of each.
fn write_logs(dir: &Path, runs: usize, with_t: bool) -> (Vec<PathBuf>, Vec<Vec<f64>>) {
    let mut files = Vec::new();
    let mut truth = Vec::new();
    for k in 0..runs {
        let log = simlog::simulate(&simlog::LogSpec {
            robot: "two-link",
            rate_hz: 250.0,
            seconds: 3.0,
            seed: 500 + k as u64,
            q_std: 1e-4,
            qd_std: 1e-2,
        });
        let mut csv = String::from(if with_t {
            "t q0 q1 qd0 qd1 tau0 tau1\n"
        } else {
            "q0,q1,qd0,qd1,tau0,tau1\n"
        });
        for i in 0..log.t.len() {
            let row: Vec<String> = [&log.q, &log.qd, &log.tau]
                .iter()
                .flat_map(|v| v[i * 2..i * 2 + 2].iter().map(|x| x.to_string()))
                .collect();
            if with_t {
                writeln!(csv, "{}   {}", log.t[i], row.join("  ")).unwrap();
            } else {
                writeln!(csv, "{}", row.join(",")).unwrap();
            }
        }
        let path = dir.join(format!("run,{k}.csv"));
        std::fs::write(&path, csv).unwrap();
        files.push(path);
        truth.push(log.qdd_true);
    }
    (files, truth)
}

#[test]
fn import_reports_rate_sources_and_consistency_and_writes_a_loadable_dataset() {
    let dir = tmp("import");
    let (files, truth) = write_logs(&dir, 2, false);
    let out = dir.join("data.npz");
    let mut args = vec![
        "import",
        "--columns",
        "q=0:2,qd=2:4,tau=4:6",
        "--header",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ];
    let names: Vec<&str> = files.iter().map(|f| f.to_str().unwrap()).collect();
    args.extend(&names);
    let r = json(&delan(&args));
    let trajs = r["trajectories"].as_array().unwrap();
    assert_eq!(trajs.len(), 2);
    for (k, t) in trajs.iter().enumerate() {
        assert_eq!(t["label"], format!("run,{k}"));
        assert_eq!(t["samples"], 750);
        assert_eq!(t["rate_source"], "inferred_from_qd");
        let hz = t["rate_hz"].as_f64().unwrap();
        assert!((hz - 250.0).abs() < 1.0, "{hz}");
        assert!(t["qd_consistency"].as_f64().unwrap() > 0.99);
        assert_eq!(t["qdd_source"], "savgol_of_q");
        assert_eq!(t["qd_source"], "logged");
    }
    // The written dataset holds the estimate, close to the plant's qdd.
    let d = delan_core::TrajectoryDataset::load_npz(&out).unwrap();
    for (k, tr) in d.trajectories.iter().enumerate() {
        let e = simlog::relative_rms(&tr.qdd, &truth[k]);
        assert!(e < 0.05, "run {k}: {e}");
    }
    // --out exists: refused without --force, and the file is untouched.
    let before = std::fs::read(&out).unwrap();
    fails_with(&delan(&args), "--force");
    assert_eq!(std::fs::read(&out).unwrap(), before);
    // A label with a comma is selected through --test-file.
    let ck = dir.join("ck");
    let list = dir.join("test.txt");
    std::fs::write(&list, "# held out\nrun,1\n").unwrap();
    let r = json(&delan(&[
        "train",
        "--data",
        out.to_str().unwrap(),
        "--test-file",
        list.to_str().unwrap(),
        "--width",
        "8",
        "--epochs",
        "2",
        "--out",
        ck.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(r["split"]["test"], serde_json::json!(["run,1"]));
    let e = json(&delan(&[
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--data",
        out.to_str().unwrap(),
        "--test-file",
        list.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(e["trajectories"], serde_json::json!(["run,1"]));
}

/// Writes a 2-joint log of `rows` rows at `hz` (t, q, qd, tau; no qdd) to `path`: smooth
/// motions of a few Hz with their exact velocities.
fn write_fast_log(path: &Path, rows: usize, hz: f64) {
    let mut csv = String::from("t,q0,q1,qd0,qd1,tau0,tau1\n");
    for i in 0..rows {
        let t = i as f64 / hz;
        let (a, b) = ((3.0 * t).sin(), 0.5 * (5.0 * t).cos());
        let (da, db) = (3.0 * (3.0 * t).cos(), -2.5 * (5.0 * t).sin());
        writeln!(csv, "{t},{a},{b},{da},{db},{},{}", 2.0 * a, -b).unwrap();
    }
    std::fs::write(path, csv).unwrap();
}

/// 25,001 rows at 200 kHz, whose default window is 20,001 samples: the import took 135 s
/// in release (one SVD and one window-long sum per edge sample, both edges, for qd's check
/// and for qdd), and finishes in seconds now, in this unoptimised build too.
#[test]
fn a_high_rate_log_imports_in_seconds() {
    let dir = tmp("fast");
    let csv = dir.join("fast.csv");
    write_fast_log(&csv, 25_001, 200e3);
    let out = dir.join("fast.npz");
    let t = std::time::Instant::now();
    let r = json(&delan(&[
        "import",
        "--columns",
        "t=0,q=1:3,qd=3:5,tau=5:7",
        "--header",
        "--out",
        out.to_str().unwrap(),
        "--json",
        csv.to_str().unwrap(),
    ]));
    let took = t.elapsed().as_secs_f64();
    let tr = &r["trajectories"][0];
    assert_eq!(tr["samples"], 25_001);
    assert_eq!(tr["savgol_window"], 20_001);
    assert!(
        (tr["rate_hz"].as_f64().unwrap() - 200e3).abs() < 1.0,
        "{tr}"
    );
    assert!(tr["qd_consistency"].as_f64().unwrap() > 0.999, "{tr}");
    assert!(took < 20.0, "import took {took:.1} s");
    // The estimate is the motion's acceleration, edges included (a cubic over 0.1 s of
    // sin 3t is off by up to about 0.02 of 9 rad/s^2 at the very edges).
    let d = delan_core::TrajectoryDataset::load_npz(&out).unwrap();
    let qdd = &d.trajectories[0].qdd;
    for i in (0..25_001).step_by(500) {
        let t = i as f64 / 200e3;
        let want = -9.0 * (3.0 * t).sin();
        assert!(
            (qdd[2 * i] - want).abs() < 0.05,
            "row {i}: {} vs {want}",
            qdd[2 * i]
        );
    }
}

#[test]
fn bad_logs_and_flags_are_named() {
    let dir = tmp("bad");
    let (files, _) = write_logs(&dir, 1, true);
    let f = files[0].to_str().unwrap();
    let out = dir.join("o.npz");
    let o = out.to_str().unwrap();
    // Time in column 0, whitespace-aligned: the rate comes from t.
    let r = json(&delan(&[
        "import",
        "--columns",
        "t=0,q=1:3,qd=3:5,tau=5:7",
        "--header",
        "--out",
        o,
        "--json",
        f,
    ]));
    assert_eq!(r["trajectories"][0]["rate_source"], "time_column");
    assert!((r["trajectories"][0]["rate_hz"].as_f64().unwrap() - 250.0).abs() < 1e-6);
    std::fs::remove_file(&out).unwrap();
    // Neither t nor qd: the rate must be given.
    fails_with(
        &delan(&[
            "import",
            "--columns",
            "q=1:3,tau=5:7",
            "--header",
            "--out",
            o,
            f,
        ]),
        "--rate HZ",
    );
    assert!(!out.exists());
    fails_with(
        &delan(&["import", "--columns", "q=1:3,tau=5:7", "--out", o, f]),
        "pass --header",
    );
    fails_with(
        &delan(&[
            "import",
            "--columns",
            "q=1:3,tau=5:9",
            "--header",
            "--out",
            o,
            f,
        ]),
        "'tau' has 4 columns",
    );
    fails_with(
        &delan(&[
            "import",
            "--columns",
            "q=1:3,tau=5:7,t=0",
            "--header",
            "--rate=-3",
            "--out",
            o,
            f,
        ]),
        "rate '-3'",
    );
    fails_with(
        &delan(&[
            "import",
            "--columns",
            "q=1:3,tau=5:7,t=0",
            "--header",
            "--sg-window",
            "4",
            "--out",
            o,
            f,
        ]),
        "window 4",
    );
    let nothing = dir.join("nothing.csv");
    fails_with(
        &delan(&[
            "import",
            "--columns",
            "q=0:2,tau=2:4",
            "--out",
            o,
            nothing.to_str().unwrap(),
        ]),
        "nothing.csv",
    );
    // Two files with one stem.
    std::fs::create_dir_all(dir.join("b")).unwrap();
    let twin = dir.join("b").join(files[0].file_name().unwrap());
    std::fs::copy(&files[0], &twin).unwrap();
    fails_with(
        &delan(&[
            "import",
            "--columns",
            "t=0,q=1:3,tau=5:7",
            "--header",
            "--out",
            o,
            f,
            twin.to_str().unwrap(),
        ]),
        "also the stem of",
    );
    assert!(!out.exists());
}

#[test]
fn imported_logs_train_with_time_tails_and_test_beside_the_true_qdd() {
    let dir = tmp("train");
    let (files, _) = write_logs(&dir, 3, true);
    let imported = dir.join("imported.npz");
    let mut args = vec![
        "import",
        "--columns",
        "t=0,q=1:3,qd=3:5,tau=5:7",
        "--header",
        "--out",
        imported.to_str().unwrap(),
    ];
    let names: Vec<&str> = files.iter().map(|f| f.to_str().unwrap()).collect();
    args.extend(&names);
    json_ok(&delan(&args));
    // The same logs with the plant's qdd, through the same npz path.
    let csv_truth = dir.join("truth.npz");
    let truth_args = {
        let mut a = args.clone();
        a[2] = "t=0,q=1:3,qd=3:5,tau=5:7";
        a[5] = csv_truth.to_str().unwrap();
        a
    };
    json_ok(&delan(&truth_args));
    let mut d = delan_core::TrajectoryDataset::load_npz(&csv_truth).unwrap();
    for (k, tr) in d.trajectories.iter_mut().enumerate() {
        tr.qdd = simlog::simulate(&simlog::LogSpec {
            robot: "two-link",
            rate_hz: 250.0,
            seconds: 3.0,
            seed: 500 + k as u64,
            q_std: 1e-4,
            qd_std: 1e-2,
        })
        .qdd_true;
    }
    std::fs::remove_file(&csv_truth).unwrap();
    d.save_npz(&csv_truth, false).unwrap();
    let train = |data: &Path, ck: &str| {
        json(&delan(&[
            "train",
            "--data",
            data.to_str().unwrap(),
            "--test-tail",
            "0.25",
            "--val-tail",
            "0.1",
            "--width",
            "16",
            "--epochs",
            "60",
            "--batch",
            "128",
            "--lr",
            "3e-3",
            "--eval-every",
            "10",
            "--patience",
            "100",
            "--out",
            dir.join(ck).to_str().unwrap(),
            "--json",
        ]))
    };
    let a = train(&imported, "ck_imported");
    let b = train(&csv_truth, "ck_truth");
    assert_eq!(
        a["split"]["test"],
        serde_json::json!(["run,0[562:750]", "run,1[562:750]", "run,2[562:750]"])
    );
    assert_eq!(a["split"]["validation"][0], "run,0[487:562]");
    assert_eq!(a["split"]["train"][0], "run,0[0:487]");
    let (ta, tb) = (
        a["test"]["torque_mse"].as_f64().unwrap(),
        b["test"]["torque_mse"].as_f64().unwrap(),
    );
    println!("test torque MSE: imported qdd {ta:.4e}, true qdd {tb:.4e}");
    assert!(ta.is_finite() && tb.is_finite());
    // Estimated accelerations cost little against the true ones.
    assert!(ta < 2.0 * tb && tb < 2.0 * ta, "imported {ta} vs true {tb}");
}

fn json_ok(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn hostile_datasets_are_refused_by_train_with_no_checkpoint() {
    let fixtures = concat!(env!("CARGO_MANIFEST_DIR"), "/../delan-core/tests/data/npz");
    let dir = tmp("hostile");
    let ck = dir.join("ck");
    for (file, needle) in [
        ("huge_shape.npz", "[36028797018963968, 2]"),
        ("overflow_shape.npz", "overflows"),
        ("lying_size.npz", "more than deflate"),
        ("truncated.npz", "truncated"),
        ("duplicate.npz", "'0/q.npy' appears more than once"),
        ("dtype_int64.npz", "(int64)"),
        ("dtype_bool.npz", "(bool)"),
        ("dtype_float16.npz", "(float16)"),
        ("dtype_complex128.npz", "(complex128)"),
        ("dtype_unicode.npz", "unicode"),
        ("dtype_structured.npz", "structured"),
    ] {
        let path = format!("{fixtures}/{file}");
        let err = fails_with(
            &delan(&[
                "train",
                "--data",
                &path,
                "--test-tail",
                "0.2",
                "--epochs",
                "1",
                "--out",
                ck.to_str().unwrap(),
            ]),
            needle,
        );
        assert!(err.contains(file), "{err}");
        assert!(!ck.exists(), "{file} left a checkpoint");
    }
    // A test torque of 1e300: refused at load, naming trajectory, field and sample.
    let (files, _) = write_logs(&dir, 2, true);
    let mut text = std::fs::read_to_string(&files[1]).unwrap();
    let line = text.lines().nth(5).unwrap().to_string();
    let mut cells: Vec<&str> = line.split_whitespace().collect();
    cells[5] = "1e300";
    text = text.replacen(&line, &cells.join(" "), 1);
    std::fs::write(&files[1], text).unwrap();
    let out = dir.join("huge.npz");
    fails_with(
        &delan(&[
            "import",
            "--columns",
            "t=0,q=1:3,qd=3:5,tau=5:7",
            "--header",
            "--out",
            out.to_str().unwrap(),
            files[0].to_str().unwrap(),
            files[1].to_str().unwrap(),
        ]),
        "trajectory 'run,1', field 'tau': value 1e300 at sample 4",
    );
    assert!(!out.exists());
}
