//! `delan reproduce` end to end on the tiny `test` profile: every experiment writes JSON with
//! finite numbers, its figures and the report.
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn delan() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_delan"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"))
        .arg("--threads")
        .arg("1");
    c
}

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/character_data.npz")
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("delan-reproduce-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Fields that are legitimately absent (`None`) in some experiments: plant parts, prior and
/// baseline settings left at "none", a run that never stopped early, a reference row's
/// learning rate, forward-rollout's error at a horizon by which every window diverged
/// (counted in the horizon's `diverged`).
const OPTIONAL: [&str; 11] = [
    "activation",
    "friction",
    "noise",
    "stribeck_velocity",
    "sparse",
    "width",
    "depth",
    "stopped_after",
    "lr",
    "q_mse",
    "qd_mse",
];

/// Every number in the JSON is finite (serde_json writes NaN and infinities as null, so a
/// null where a number belongs is caught too).
fn assert_finite(v: &Value, path: &str) {
    match v {
        Value::Number(n) => assert!(n.as_f64().is_some_and(f64::is_finite), "{path} = {n}"),
        Value::Null => panic!("{path} is null (a NaN or infinity was written)"),
        Value::Array(a) => a
            .iter()
            .enumerate()
            .for_each(|(i, x)| assert_finite(x, &format!("{path}[{i}]"))),
        Value::Object(o) => o
            .iter()
            .filter(|(k, x)| !(x.is_null() && OPTIONAL.contains(&k.as_str())))
            .for_each(|(k, x)| assert_finite(x, &format!("{path}.{k}"))),
        _ => {}
    }
}

fn read(dir: &Path, file: &str) -> Value {
    let text = std::fs::read_to_string(dir.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
    serde_json::from_str(&text).unwrap()
}

fn is_png(path: &Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.len() > 1000 && b.starts_with(b"\x89PNG"))
}

#[test]
fn offline_validation_writes_json_figure_and_report() {
    let out = out_dir("validation");
    let status = delan()
        .args([
            "reproduce",
            "--profile",
            "test",
            "--only",
            "offline-validation",
            "--out",
        ])
        .arg(&out)
        .arg("--data")
        .arg(data())
        .status()
        .unwrap();
    assert!(status.success());
    let v = read(&out, "offline-validation.json");
    assert_eq!(v["test"], serde_json::json!(["a", "d", "e"]));
    assert_eq!(v["train"].as_array().unwrap().len(), 6);
    let chars = v["characters"].as_array().unwrap();
    assert_eq!(chars.len(), 3);
    for c in chars {
        let t = c["t"].as_array().unwrap().len();
        for part in ["torque", "inertial", "coriolis", "gravity"] {
            for who in ["truth", "delan"] {
                let joints = c[who][part].as_array().unwrap();
                assert_eq!(joints.len(), 2);
                assert!(joints.iter().all(|j| j.as_array().unwrap().len() == t));
            }
        }
    }
    // The dataset's own truth: tau = H qdd + c + g sample by sample.
    let c = &chars[0]["truth"];
    for i in 0..c["torque"][0].as_array().unwrap().len() {
        let x = |p: &str| c[p][0][i].as_f64().unwrap();
        assert!((x("torque") - x("inertial") - x("coriolis") - x("gravity")).abs() < 1e-9);
    }
    assert_finite(&v, "offline-validation");
    assert!(is_png(&out.join("offline-validation.png")));
    let claims = read(&out, "offline-validation.claims.json");
    assert!(!claims.as_array().unwrap().is_empty());
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(report.contains("offline-validation") && report.contains("held"));
    // Redrawing from the JSON alone works and leaves the data untouched.
    let before = std::fs::read(out.join("offline-validation.json")).unwrap();
    let status = delan()
        .args(["reproduce", "--plot-only", "--out"])
        .arg(&out)
        .arg("--data")
        .arg(data())
        .status()
        .unwrap();
    assert!(status.success());
    assert_eq!(
        before,
        std::fs::read(out.join("offline-validation.json")).unwrap()
    );
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn every_experiment_runs_on_the_test_profile() {
    let out = out_dir("all");
    let status = delan()
        .args(["reproduce", "--profile", "test", "--jobs", "2", "--out"])
        .arg(&out)
        .arg("--data")
        .arg(data())
        .status()
        .unwrap();
    assert!(status.success());
    for name in [
        "offline-validation",
        "offline-sample-size",
        "online-characters",
        "cosine-extrapolation",
        "wam-cosine",
        "wam-components",
        "friction-residual",
        "seeding",
        "friction-prior",
        "noise",
        "task-space",
        "baselines",
        "long-term",
        "payload",
        "forward-rollout",
    ] {
        let v = read(&out, &format!("{name}.json"));
        assert_finite(&v, name);
        assert!(is_png(&out.join(format!("{name}.png"))), "{name}.png");
        let claims = read(&out, &format!("{name}.claims.json"));
        for c in claims.as_array().unwrap() {
            assert!(c["held"].is_boolean() && !c["measured"].as_str().unwrap().is_empty());
        }
    }
    for extra in [
        "online-characters-mean.png",
        "online-characters-paths.png",
        "friction-residual-samples.png",
    ] {
        assert!(is_png(&out.join(extra)), "{extra}");
    }
    let s = read(&out, "seeding.json");
    assert_eq!(
        s["runs"].as_array().unwrap().len(),
        40,
        "20 seeds x 2 activations"
    );
    let oc = read(&out, "online-characters.json");
    // Learned models (thesis DeLaN, DeLaN with the energy prior, FF-NN) per size and seed,
    // PD and RNE once.
    assert_eq!(oc["runs"].as_array().unwrap().len(), 2 + 3 * 2);
    assert_eq!(
        oc["models"],
        serde_json::json!(["pd", "rne", "delan", "delan-energy", "ffnn"])
    );
    // The new experiments' shapes on the test profile (1 seed).
    let runs = |file: &str, key: &str| read(&out, file)[key].as_array().unwrap().clone();
    // friction-prior: PD, RNE, the FF-NN and the energy/friction/residual DeLaNs.
    let fp = read(&out, "friction-prior.json");
    assert_eq!(fp["plants"][0]["runs"].as_array().unwrap().len(), 6);
    assert_eq!(fp["priors"][1]["name"], "friction");
    // noise: 4 levels x (PD, RNE, FF-NN, DeLaN); the floor is 0 exactly at level 0.
    let noise = runs("noise.json", "runs");
    assert_eq!(noise.len(), 16);
    for r in &noise {
        // The noise experiment's own test cosines, not the tuning ones (cos_2, cos_3).
        let floor = r["floor"]["cos_4"].as_f64().unwrap();
        assert_eq!(floor == 0.0, r["level"] == 0, "{r}");
    }
    // task-space: the two halves of the two-link arm as robot files of their own.
    assert_eq!(runs("task-space.json", "runs").len(), 4);
    assert!(out
        .join("task-space-robots/two-link-mirrored.json")
        .is_file());
    // baselines: DeLaN, the FF-NN, GPR, SVR, LWPR offline; PD and RNE too online.
    assert_eq!(runs("baselines.json", "offline").len(), 5);
    assert_eq!(runs("baselines.json", "online_characters").len(), 7);
    // long-term: 2 learners x with/without early stopping; a score per pass at most.
    let lt = runs("long-term.json", "runs");
    assert_eq!(lt.len(), 4);
    assert!(lt
        .iter()
        .all(|r| r["scores"].as_array().unwrap().len() <= 2));
    // payload: PD, RNE and the RNE-with-payload oracle, 2 buffer sizes x 2 learners; every
    // run has before + after passes.
    let pl = runs("payload.json", "runs");
    assert_eq!(pl.len(), 7);
    assert!(pl.iter().any(|r| r["model"] == "rne-payload"));
    // friction-residual: the seed's three plants.
    let fr = runs("friction-residual.json", "results");
    let plants: Vec<&str> = fr.iter().map(|r| r["plant"].as_str().unwrap()).collect();
    assert_eq!(
        plants,
        ["friction", "viscous-dominated", "frictionless control"]
    );
    assert!(pl
        .iter()
        .all(|r| r["passes"].as_array().unwrap().len() == 2));
    // forward-rollout: per data set the true model once and the five learned rows (one
    // seed). The true model replays every window (19 on the characters a, d, e: windows of
    // 20 steps every 20 samples) without diverging, its position error grows with the
    // horizon, and every learned row (20 gradient steps) ends above it.
    let fr = runs("forward-rollout.json", "runs");
    assert_eq!(fr.len(), 2 * (1 + 5));
    let errors = |r: &Value| -> Vec<(u64, f64, u64)> {
        r["horizons"]
            .as_array()
            .unwrap()
            .iter()
            .map(|h| {
                (
                    h["steps"].as_u64().unwrap(),
                    // None: every window diverged by then, an infinite error.
                    h["q_mse"].as_f64().unwrap_or(f64::INFINITY),
                    h["diverged"].as_u64().unwrap(),
                )
            })
            .collect()
    };
    for data in ["characters", "wam7"] {
        let of: Vec<&Value> = fr.iter().filter(|r| r["data"] == data).collect();
        let truth: &Value = of.iter().find(|r| r["row"] == "aba-true").unwrap();
        let t = errors(truth);
        assert_eq!(t.iter().map(|h| h.0).collect::<Vec<_>>(), [1, 10, 20]);
        assert!(
            t.iter().all(|h| h.1.is_finite() && h.2 == 0),
            "{data}: {t:?}"
        );
        assert!(t.windows(2).all(|w| w[0].1 < w[1].1), "{data}: {t:?}");
        if data == "characters" {
            assert_eq!(truth["windows"], 19);
        }
        for r in of.iter().filter(|r| r["row"] != "aba-true") {
            let e = errors(r);
            assert!(e[2].1 > t[2].1, "{data} {}: {e:?} vs {t:?}", r["row"]);
        }
    }
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(report.contains("claims held"));
    // forward-rollout's table of errors under its figure.
    assert!(
        report.contains("| aba-true |") && report.contains("e_q(20)"),
        "{report}"
    );
    // The report names the profile file and the SHA-256 of its text, lists the set-up
    // choices and reproduces the change log.
    let text = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/profiles/test.toml")).unwrap();
    let hex = sha256_hex(&text);
    assert!(
        report.contains(&format!("delan-bench/profiles/test.toml, SHA-256 `{hex}`")),
        "{report}"
    );
    assert!(report.contains("## Set-up") && report.contains("joints [0, 1, 2, 3]"));
    assert!(report.contains("## Changes to the reproduction after seeing a result"));
    std::fs::remove_dir_all(&out).unwrap();
}

/// SHA-256 in hex, by the `sha256sum` tool (independent of the crate the binary uses).
fn sha256_hex(bytes: &[u8]) -> String {
    use std::io::Write as _;
    let mut child = Command::new("sha256sum")
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("sha256sum runs");
    child.stdin.take().unwrap().write_all(bytes).unwrap();
    let out = child.wait_with_output().unwrap();
    String::from_utf8(out.stdout).unwrap()[..64].to_string()
}

#[test]
fn a_profile_file_of_your_own_is_checked_field_by_field() {
    let dir = out_dir("profile");
    std::fs::create_dir_all(&dir).unwrap();
    let shipped =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/profiles/test.toml"))
            .unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let fail = |p: &Path| {
        let o = delan()
            .args(["reproduce", "--only", "seeding", "--profile"])
            .arg(p)
            .arg("--out")
            .arg(dir.join("out"))
            .output()
            .unwrap();
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let unknown = write("unknown.toml", &format!("{shipped}\nsteps_per_pass = 3\n"));
    let e = fail(&unknown);
    assert!(
        e.contains("unknown field `steps_per_pass`") && e.contains("unknown.toml"),
        "{e}"
    );
    let zero = write(
        "zero.toml",
        &shipped.replace("online_steps = 5", "online_steps = 0"),
    );
    assert!(fail(&zero).contains("online_steps must be at least 1"));
    // Hostile counts are refused before any work (they allocated until killed).
    let huge = write(
        "huge.toml",
        &shipped.replace("seeds = 1\n", "seeds = 18446744073709551615\n"),
    );
    let e = fail(&huge);
    assert!(
        e.contains("seeds = 18446744073709551615: at most 1000"),
        "{e}"
    );
    let long = write(
        "long.toml",
        &shipped.replace("online_steps = 5", "online_steps = 1000000000000000"),
    );
    let e = fail(&long);
    assert!(
        e.contains("online_steps = 1000000000000000: at most 1000000000"),
        "{e}"
    );
    let levels = write(
        "levels.toml",
        &shipped.replace(
            "q_std = [0.0, 0.001, 0.003, 0.01]",
            "q_std = [0.0, 0.001, 0.003]",
        ),
    );
    assert!(fail(&levels).contains("noise.q_std, qd_std and qdd_std must list the same number"));
    let override_ = write(
        "override.toml",
        &shipped.replace(
            "svr = { online_window = 300 }",
            "svr = { online_window = 1 }",
        ),
    );
    assert!(fail(&override_).contains("baselines.overrides.svr"));
    let missing = write("missing.toml", &shipped.replace("seeds = 1\n", ""));
    assert!(fail(&missing).contains("missing field `seeds`"));
    // A valid file of one's own runs, and the report names it.
    let mine = write("mine.toml", &shipped);
    let o = delan()
        .args(["reproduce", "--only", "seeding", "--jobs", "1", "--profile"])
        .arg(&mine)
        .arg("--out")
        .arg(dir.join("out"))
        .arg("--data")
        .arg(data())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report = std::fs::read_to_string(dir.join("out/REPORT.md")).unwrap();
    assert!(report.contains("mine.toml"), "{report}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_arguments_are_clear_errors() {
    let run = |args: &[&str]| {
        let o = delan().arg("reproduce").args(args).output().unwrap();
        assert!(!o.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    assert!(run(&["--profile", "huge"]).contains("unknown profile 'huge' (quick, full, test"));
    let e = run(&[
        "--only",
        "offline-validation,nope",
        "--out",
        "/tmp/delan-never",
    ]);
    assert!(
        e.contains("unknown experiment 'nope'") && e.contains("seeding"),
        "{e}"
    );
    assert!(run(&["--seeds", "0"]).contains("--seeds must be 1 to 1000, got 0"));
    assert!(run(&["--seeds", "100000"]).contains("--seeds must be 1 to 1000, got 100000"));
    let e = run(&["--data", "/nonexistent.npz", "--out", "/tmp/delan-never"]);
    assert!(e.contains("/nonexistent.npz"), "{e}");
}

/// The experiments' JSON with the timing fields removed (they differ between any two runs).
fn without_timing(v: &Value) -> Value {
    match v {
        Value::Object(o) => Value::Object(
            o.iter()
                // Timings are named *_seconds, or *_ms (mpc's planning time per step).
                .filter(|(k, _)| {
                    !(k.ends_with("_seconds")
                        || k.ends_with("_ms")
                        || k.as_str() == "samples_per_second")
                })
                .map(|(k, x)| (k.clone(), without_timing(x)))
                .collect(),
        ),
        Value::Array(a) => Value::Array(a.iter().map(without_timing).collect()),
        x => x.clone(),
    }
}

#[test]
fn three_shards_merged_equal_the_unsharded_run_bit_for_bit() {
    let run = |extra: &[&str], out: &Path| {
        let o = delan()
            .args(["reproduce", "--profile", "test", "--jobs", "2"])
            .args(extra)
            .arg("--out")
            .arg(out)
            .arg("--data")
            .arg(data())
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stderr).to_string(),
        )
    };
    let whole = out_dir("whole");
    let (ok, e) = run(&[], &whole);
    assert!(ok, "{e}");
    let shards: Vec<PathBuf> = (1..=3).map(|i| out_dir(&format!("shard{i}"))).collect();
    for (i, s) in shards.iter().enumerate() {
        let (ok, e) = run(&["--shard", &format!("{}/3", i + 1)], s);
        assert!(ok, "{e}");
        // A shard writes no report: its claims would judge a third of the runs.
        assert!(!s.join("REPORT.md").exists());
    }
    // Every run computed by exactly one shard, and each shard did a share of the work.
    let mut stored = std::collections::BTreeSet::new();
    for s in &shards {
        let m = read(s, "shard.json");
        let computed: u64 = m["experiments"]
            .as_object()
            .unwrap()
            .values()
            .map(|v| v[0].as_u64().unwrap())
            .sum();
        assert!(computed > 5, "{m}");
        let mut here = 0;
        for e in std::fs::read_dir(s.join("runs")).unwrap() {
            let e = e.unwrap();
            for f in std::fs::read_dir(e.path()).unwrap() {
                let key = (e.file_name(), f.unwrap().file_name());
                assert!(stored.insert(key.clone()), "{key:?} stored twice");
                here += 1;
            }
        }
        assert_eq!(here, computed);
    }
    let args: Vec<String> = ["--merge"]
        .into_iter()
        .map(String::from)
        .chain(shards.iter().map(|s| s.display().to_string()))
        .collect();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let merged = out_dir("merged");
    let (ok, e) = run(&args, &merged);
    assert!(ok, "{e}");
    let names: Vec<String> = std::fs::read_dir(&whole)
        .unwrap()
        .filter_map(|e| {
            let n = e.unwrap().file_name().to_string_lossy().to_string();
            n.strip_suffix(".claims.json").map(String::from)
        })
        .collect();
    assert!(names.len() >= 7, "{names:?}");
    for name in &names {
        for file in [format!("{name}.json"), format!("{name}.claims.json")] {
            // Compared as text: serde_json writes each float's shortest round-trip form, so
            // equal text is equal bits.
            let (a, b) = (read(&whole, &file), read(&merged, &file));
            assert_eq!(
                without_timing(&a).to_string(),
                without_timing(&b).to_string(),
                "{file} differs between the unsharded and the merged run"
            );
        }
        assert!(is_png(&merged.join(format!("{name}.png"))), "{name}.png");
        assert_eq!(read(&merged, &format!("{name}.run.json"))["shards"], 3);
    }
    let report = std::fs::read_to_string(merged.join("REPORT.md")).unwrap();
    assert!(report.contains("a --merge of 3 shards' runs"), "{report}");
    let held = |r: &str| {
        r.lines()
            .find(|l| l.contains("claims held"))
            .map(String::from)
    };
    assert_eq!(
        held(&report),
        held(&std::fs::read_to_string(whole.join("REPORT.md")).unwrap())
    );
    // Two of the three shards: the merge names the missing one and writes nothing.
    let partial = out_dir("partial");
    let (ok, e) = run(&args[..3], &partial);
    assert!(!ok && e.contains("shard 3/3 is missing"), "{e}");
    // Shards of another profile (here, another seed count) are refused.
    let (ok, e) = run(&[&args[..], &["--seeds", "2"]].concat(), &partial);
    assert!(!ok && e.contains("not this merge's"), "{e}");
    assert!(!partial.join("REPORT.md").exists());
    // A bad shard is a clear error.
    let (ok, e) = run(&["--shard", "4/3"], &partial);
    assert!(!ok && e.contains("'4/3' is not a shard i/n"), "{e}");
    for d in shards.iter().chain([&whole, &merged]) {
        std::fs::remove_dir_all(d).unwrap();
    }
    let _ = std::fs::remove_dir_all(&partial);
}

/// `--tune` on the test profile: every (row, rate) of the grid is scored on the validation
/// cosines, the chosen rate of each row is its lowest median, and the table printed for the
/// profile parses as TOML; an unknown robot is refused by name.
#[test]
fn tune_scores_every_rate_on_the_validation_cosines_and_prints_the_profile_table() {
    let out = out_dir("tune");
    let o = delan()
        .args([
            "reproduce",
            "--profile",
            "test",
            "--jobs",
            "1",
            "--tune",
            "two-link",
        ])
        .arg("--out")
        .arg(&out)
        .arg("--data")
        .arg(data())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t = read(&out, "tune-two-link.json");
    assert_eq!(t["validation"], serde_json::json!(["cos_2", "cos_3"]));
    assert_eq!(t["train"], serde_json::json!(["cos_0", "cos_1"]));
    let scores = t["scores"].as_object().unwrap();
    assert!(
        scores.contains_key("delan") && scores.contains_key("ffnn"),
        "{t}"
    );
    for (row, list) in scores {
        let list = list.as_array().unwrap();
        // A two-rate grid puts every choice at an edge, so each row's grid is extended by
        // a half-decade at least once (and at most twice).
        let extended = t["extended"][row].as_array().map_or(0, Vec::len);
        assert!((1..=2).contains(&extended), "{row}: {t}");
        assert_eq!(
            list.len(),
            2 + extended,
            "{row}: one score per rate of test.toml's grid and of each extension"
        );
        let best = list
            .iter()
            .min_by(|a, b| {
                let m = |v: &Value| v["median"].as_f64().unwrap_or(f64::INFINITY);
                m(a).total_cmp(&m(b))
            })
            .unwrap();
        assert_eq!(t["chosen"][row], best["lr"], "{row}");
    }
    let table = String::from_utf8(o.stdout).unwrap();
    let parsed: toml::Value = toml::from_str(&table).unwrap_or_else(|e| panic!("{e}: {table}"));
    assert_eq!(
        parsed["tuned"]["two-link"]["delan"].as_float(),
        t["chosen"]["delan"].as_f64()
    );
    let bad = delan()
        .args(["reproduce", "--profile", "test", "--tune", "moon", "--out"])
        .arg(out_dir("tune-moon"))
        .arg("--data")
        .arg(data())
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("robot 'moon'"), "{err}");
}

/// `--store DIR`: an unsharded run stores every run's result, its shard.json and the
/// task-space robot files there, writes its report and JSON to --out with no store in it,
/// and a second run into the same store takes every run from it (computes none) with the
/// same claims.
#[test]
fn a_store_outside_the_output_keeps_every_run_and_a_rerun_resumes_from_it() {
    let (out, store) = (out_dir("stored-out"), out_dir("stored-store"));
    let run = |out: &Path| {
        let o = delan()
            .args([
                "reproduce",
                "--profile",
                "test",
                "--jobs",
                "1",
                "--only",
                "offline-validation,task-space",
                "--out",
            ])
            .arg(out)
            .arg("--store")
            .arg(&store)
            .arg("--data")
            .arg(data())
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    run(&out);
    assert!(out.join("REPORT.md").is_file() && out.join("task-space.json").is_file());
    for moved in ["runs", "shard.json", "task-space-robots"] {
        assert!(!out.join(moved).exists(), "{moved} in --out");
        assert!(store.join(moved).exists(), "{moved} not in --store");
    }
    let m = read(&store, "shard.json");
    let computed = |m: &Value| -> u64 {
        m["experiments"]
            .as_object()
            .unwrap()
            .values()
            .map(|v| v[0].as_u64().unwrap())
            .sum()
    };
    assert_eq!(
        (m["index"].as_u64(), m["count"].as_u64()),
        (Some(1), Some(1))
    );
    assert!(computed(&m) > 0, "{m}");
    let again = out_dir("stored-again");
    run(&again);
    let m = read(&store, "shard.json");
    assert_eq!(computed(&m), 0, "the rerun computed runs: {m}");
    assert_eq!(
        read(&out, "task-space.claims.json"),
        read(&again, "task-space.claims.json")
    );
    for d in [out, store, again] {
        let _ = std::fs::remove_dir_all(d);
    }
}
