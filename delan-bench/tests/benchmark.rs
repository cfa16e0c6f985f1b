//! `delan benchmark` end to end on the test profile: the scorecard's rows, columns, ranks and
//! intervals, sharding that equals the unsharded run, and what bad input gets.
mod common;
use common::{delan, DATA};

use serde_json::Value;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    common::scratch("benchmark", name)
}

fn run(extra: &[&str], out: &Path) -> std::process::Output {
    let mut args = vec![
        "benchmark",
        "--profile",
        "bench-test",
        "--data",
        DATA,
        "--jobs",
        "2",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(extra);
    delan(&args)
}

fn ok(extra: &[&str], out: &Path) -> Value {
    let o = run(extra, out);
    assert!(
        o.status.success(),
        "{extra:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(out.join("scorecard.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn err(extra: &[&str], out: &Path) -> String {
    let o = run(extra, out);
    assert!(!o.status.success(), "{extra:?} succeeded");
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// The items' results without their timings (which differ between runs).
fn results(v: &Value) -> Vec<Value> {
    let mut items = v["items"].as_array().unwrap().clone();
    for i in &mut items {
        for r in i["runs"].as_array_mut().unwrap() {
            let r = r.as_object_mut().unwrap();
            r.remove("train_seconds");
            r.remove("predict_us");
        }
    }
    items.sort_by_key(|i| format!("{}/{}", i["row"], i["task"]));
    items
}

#[test]
fn a_prior_under_test_gets_a_scorecard_beside_the_reference_rows() {
    let dir = tmp("card");
    let out = dir.join("card");
    let v = ok(
        &[
            "--prior",
            "hamiltonian",
            "--prior-config",
            r#"{"inverse_mass": {"eps": 0.01}}"#,
        ],
        &out,
    );
    let rows: Vec<&str> = v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        rows,
        ["hamiltonian", "ffnn", "thesis", "energy", "friction", "gpr"]
    );
    assert_eq!(v["rows"][0]["reference"], false);
    // Every task's test sets are columns: the character sizes, and each cosine task at
    // each of its scales.
    let cols: Vec<String> = v["columns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            format!(
                "{} {}",
                c[0]["task"].as_str().unwrap(),
                c[0]["set"].as_str().unwrap()
            )
        })
        .collect();
    assert_eq!(
        cols,
        [
            "characters-1 test",
            "characters-2 test",
            "panda 1x",
            "panda 2x",
            "wam 1x",
            "wam 3x",
            "online-characters test"
        ]
    );
    for c in v["columns"].as_array().unwrap() {
        let cells = c[1].as_array().unwrap();
        // GPR is skipped on the panda task (the profile says so): no cell.
        let gpr = cells.iter().any(|x| x["row"] == "gpr");
        assert_eq!(gpr, c[0]["task"] != "panda", "{}", c[0]);
        for x in cells {
            let values = x["values"].as_array().unwrap();
            assert_eq!(values.len(), 2, "two seeds");
            let rank = x["rank"].as_u64().unwrap();
            assert!(rank >= 1 && rank as usize <= cells.len(), "{x}");
            if x["failed"] == 0 {
                let i = &x["error"];
                let (e, lo, hi) = (
                    i["estimate"].as_f64().unwrap(),
                    i["low"].as_f64().unwrap(),
                    i["high"].as_f64().unwrap(),
                );
                // The estimate is the geometric mean of the seeds' values.
                let g = values.iter().map(|v| v.as_f64().unwrap().ln()).sum::<f64>() / 2.0;
                assert!((e - g.exp()).abs() <= 1e-12 * e, "{x}");
                assert!(lo <= e && e <= hi, "{x}");
            }
        }
        // At least one row ranks first.
        assert!(cells.iter().any(|x| x["rank"] == 1), "{}", c[0]);
    }
    // Tuning: every network row on every task tried the whole grid at the tuning seed and
    // runs at the best validation rate; GPR fits its own hyperparameters.
    for item in v["items"].as_array().unwrap() {
        let tuning = item["tuning"].as_array().unwrap();
        if item["row"] == "gpr" {
            assert!(tuning.is_empty() && item["lr"].is_null());
            continue;
        }
        let lrs: Vec<f64> = tuning.iter().map(|p| p["lr"].as_f64().unwrap()).collect();
        assert_eq!(lrs, [1e-3, 1e-2], "{}", item["row"]);
        let best = tuning
            .iter()
            .min_by(|a, b| {
                let s = |p: &Value| p["validation_error"][0].as_f64().unwrap();
                s(a).total_cmp(&s(b))
            })
            .unwrap();
        assert_eq!(item["lr"], best["lr"], "{}", item["row"]);
        for r in item["runs"].as_array().unwrap() {
            assert_eq!(r["lr"], item["lr"]);
            // Characters are drawn per seed, never the validation (b) or test (e) one.
            for t in r["train"].as_array().unwrap() {
                assert!(t != "b" && t != "e", "{t}");
            }
            assert!(r["error"].is_null(), "{r}");
        }
    }
    // Physical checks where they apply: the friction prior is dissipative by construction,
    // the panda rollouts score an energy drift for DeLaN rows only.
    let md = std::fs::read_to_string(out.join("SCORECARD.md")).unwrap();
    for needle in [
        "# Benchmark scorecard: bench-test",
        "SHA-256",
        "commit:",
        "machine:",
        "**under test**",
        "## Against the FF-NN",
        "## Physical consistency and components",
        "## Cost",
        "## Tuning",
        "## Online tracking on held-out trajectories",
        "| panda | friction |",
    ] {
        assert!(md.contains(needle), "no '{needle}' in\n{md}");
    }
    assert!(out.join("scorecard.png").is_file());
    let friction = v["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["row"] == "friction" && i["task"] == "wam")
        .unwrap();
    for r in friction["runs"].as_array().unwrap() {
        assert_eq!(r["scores"]["1x"]["dissipative"], 1.0, "{r}");
    }
    let ffnn_panda = v["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["row"] == "ffnn" && i["task"] == "panda")
        .unwrap();
    assert!(ffnn_panda["runs"][0]["scores"]["1x"]["energy_drift"].is_null());
    assert!(ffnn_panda["runs"][0]["scores"]["1x"]["components"].is_null());

    // Shards: two slices, then a merge, give the same results as the whole run.
    let (s1, s2, merged) = (dir.join("s1"), dir.join("s2"), dir.join("merged"));
    let prior = [
        "--prior",
        "hamiltonian",
        "--prior-config",
        r#"{"inverse_mass": {"eps": 0.01}}"#,
    ];
    for (spec, d) in [("1/2", &s1), ("2/2", &s2)] {
        let mut a = prior.to_vec();
        a.extend(["--shard", spec]);
        let o = run(&a, d);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(d.join("shard.json").is_file());
    }
    let mut a = prior.to_vec();
    a.extend(["--merge", s1.to_str().unwrap(), s2.to_str().unwrap()]);
    let m = ok(&a, &merged);
    assert_eq!(
        results(&m),
        results(&v),
        "the merge differs from the whole run"
    );
    // A merge with other rows than the shards' is refused, naming the stored run.
    let e = err(
        &["--merge", s1.to_str().unwrap(), s2.to_str().unwrap()],
        &dir.join("wrong-merge"),
    );
    assert!(
        e.contains("another set-up") || e.contains("in none of the shards"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_benchmark_input_is_refused_before_any_run() {
    let dir = tmp("bad");
    let out = dir.join("out");
    let e = err(&["--prior", "nope"], &out);
    assert!(e.contains("nope") && e.contains("energy"), "{e}");
    let e = err(&["--prior", "friction"], &out);
    assert!(e.contains("twice") && e.contains("reference row"), "{e}");
    let e = err(
        &[
            "--prior",
            "energy",
            "--prior",
            "thesis",
            "--prior-config",
            "{}",
        ],
        &out,
    );
    assert!(e.contains("one per --prior"), "{e}");
    let e = err(&["--prior", "hamiltonian", "--prior-config", "[1]"], &out);
    assert!(e.contains("JSON object"), "{e}");
    let e = err(
        &["--prior", "hamiltonian", "--prior-config", r#"{"nope": 1}"#],
        &out,
    );
    assert!(e.contains("nope"), "{e}");
    // A profile whose validation trajectory is also a test one never runs.
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/profiles/bench-test.toml"
    ))
    .unwrap();
    let bad = dir.join("leak.toml");
    std::fs::write(
        &bad,
        text.replacen("validation = [\"c1\"]", "validation = [\"c2\"]", 1),
    )
    .unwrap();
    let o = delan(&[
        "benchmark",
        "--profile",
        bad.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("'c2' is in both validation and test"), "{e}");
    let o = delan(&[
        "benchmark",
        "--profile",
        "bench-nope",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("bench-quick, bench-full, bench-test"), "{e}");
    assert!(!out.join("SCORECARD.md").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `--export-data` writes the tasks' data as the scorecard scores it: the split in the order
/// `--val-count` reads, the torques of the Panda's own inverse dynamics along the cosines
/// (independent of the exporter: delan-sim's RNEA on the exported states), the other scales
/// apart, and a `delan train` line that trains on exactly the task's split.
#[test]
fn exported_task_data_is_the_scored_split_with_the_plant_torques() {
    use delan_core::TrajectoryDataset;
    let dir = tmp("export");
    let out = dir.join("data");
    let o = run(&["--export-data"], &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!out.join("SCORECARD.md").exists(), "an export runs nothing");
    let panda = TrajectoryDataset::load_npz(out.join("panda.npz")).unwrap();
    assert_eq!(panda.labels(), ["c1", "c0", "c2"]);
    let scales = TrajectoryDataset::load_npz(out.join("panda-scales.npz")).unwrap();
    assert_eq!(scales.labels(), ["c2@2"]);
    // The nominal Panda, exact states: tau = RNEA(q, qd, qdd) and g = RNEA(q, 0, 0).
    let catalog = delan_control::Catalog::builtin();
    let model = catalog.robot("panda").unwrap().model().unwrap();
    let mut data = delan_sim::Data::new(&model);
    let n = panda.n_dof;
    assert_eq!(n, 7);
    let mut worst = 0.0f64;
    for tr in panda.trajectories.iter().chain(&scales.trajectories) {
        let truth = tr.truth.as_ref().expect("the ground truth is exported");
        for k in (0..tr.len()).step_by(5) {
            let row = |v: &[f64]| v[k * n..(k + 1) * n].to_vec();
            let tau = delan_sim::rnea(&model, &mut data, &row(&tr.q), &row(&tr.qd), &row(&tr.qdd))
                .clone();
            let g = delan_sim::gravity(&model, &mut data, &row(&tr.q)).clone();
            for j in 0..n {
                worst = worst
                    .max((tau[j] - tr.tau[k * n + j]).abs())
                    .max((g[j] - truth.g[k * n + j]).abs());
            }
        }
    }
    assert!(
        worst < 1e-9,
        "exported torque off the Panda's RNEA by {worst:e}"
    );
    // The 2x copy is bench-test's c2 (frequencies as the profile gives them) at velocity
    // scale 2 x 0.1, sampled every 0.05 s: the analytic cosine of that spec.
    use delan_control::robots::{CosineCentre, CosineFamily};
    let family = CosineFamily {
        centre: CosineCentre::Limits { divisor: 6.0 },
        frequencies: vec![("c2".into(), vec![5.0, 3.0, 7.0, 4.0, 2.0, 5.0, 6.0])],
    };
    let spec = family
        .spec("c2", 0.2, &model.lower_limits(), &model.upper_limits())
        .unwrap();
    let fast = &scales.trajectories[0];
    for k in 0..fast.len() {
        let (q, qd, _) = spec.analytic(0.05 * k as f64);
        for j in 0..n {
            assert!((fast.q[k * n + j] - q[j]).abs() < 1e-12, "q at {k}, {j}");
            assert!((fast.qd[k * n + j] - qd[j]).abs() < 1e-9, "qd at {k}, {j}");
        }
    }
    // The noisy WAM task is exported too (its noise makes tau differ from RNEA on q).
    assert!(out.join("wam.npz").exists() && out.join("wam.json").exists());

    let desc: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("panda.json")).unwrap()).unwrap();
    assert_eq!(desc["train"], serde_json::json!(["c0"]));
    assert_eq!(desc["test"]["2"], serde_json::json!(["c2@2"]));
    let command = desc["train_command"].as_str().unwrap();
    assert!(command.contains("--test c2 --val-count 1"), "{command}");
    // That line trains on c0, validates on c1 and tests on c2.
    let ckpt = dir.join("ckpt");
    let flags: Vec<String> = command
        .split_whitespace()
        .skip(2)
        .map(|w| {
            if w == "CHECKPOINT" {
                ckpt.to_str().unwrap().to_string()
            } else {
                w.to_string()
            }
        })
        .collect();
    let mut args: Vec<&str> = vec!["train"];
    args.extend(flags.iter().map(String::as_str));
    args.extend(["--epochs", "2", "--width", "8", "--depth", "1", "--json"]);
    let o = delan(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        r["split"],
        serde_json::json!({"train": ["c0"], "validation": ["c1"], "test": ["c2"]}),
        "{r}"
    );

    let e = err(&["--export-data", "--prior", "energy"], &out);
    assert!(e.contains("--prior"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
