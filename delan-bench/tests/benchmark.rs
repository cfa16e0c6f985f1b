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
