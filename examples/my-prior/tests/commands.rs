//! The crate's own `delan` binary (`my-delan`) runs every command with the crate's prior,
//! model kind and robot, as a researcher outside delan's workspace would run them.
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn delan() -> Command {
    Command::new(env!("CARGO_BIN_EXE_my-delan"))
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn data() -> PathBuf {
    root().join("data/character_data.npz")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("my-prior-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Runs `args`, asserting success; stdout.
fn ok(args: &[&str]) -> String {
    let out = delan().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn json(args: &[&str]) -> Value {
    let text = ok(args);
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{args:?}: {e}\n{text}"))
}

/// `eval` of checkpoint `ck` on the test characters reports the test torque error that
/// `train` reported, to rounding (as delan's own CLI test asks).
fn eval_matches(ck: &Path, train: &Value) {
    let d = data();
    let eval = json(&[
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--data",
        d.to_str().unwrap(),
        "--test",
        "e,q,v",
        "--json",
    ]);
    let mse = |v: &Value| v.pointer("/test/torque_mse").unwrap().as_f64().unwrap();
    let (trained, evaluated) = (mse(train), mse(&eval));
    assert!(trained.is_finite());
    assert!(
        (trained - evaluated).abs() <= 1e-12 * trained,
        "train said {trained}, eval says {evaluated}"
    );
}

#[test]
fn help_and_priors_list_the_crates_entries() {
    let priors = ok(&["priors"]);
    assert!(
        priors.contains("armature") && priors.contains("ridge"),
        "{priors}"
    );
    let help = ok(&["online", "--help"]);
    assert!(help.contains("three-link"), "{help}");
    let help = ok(&["train", "--help"]);
    assert!(
        help.contains("armature") && help.contains("ridge"),
        "{help}"
    );
}

#[test]
fn the_armature_prior_trains_saves_evaluates_and_reports_its_parameters() {
    let ck = tmp("armature");
    let d = data();
    let train = json(&[
        "train",
        "--data",
        d.to_str().unwrap(),
        "--prior",
        "armature",
        "--epochs",
        "30",
        "--width",
        "16",
        "--out",
        ck.to_str().unwrap(),
        "--json",
    ]);
    let a = train.pointer("/prior_parameters/armature").unwrap();
    let a: Vec<f64> = serde_json::from_value(a.clone()).unwrap();
    assert_eq!(a.len(), 2);
    assert!(a.iter().all(|x| x.is_finite() && *x > 0.0), "{a:?}");
    eval_matches(&ck, &train);
    std::fs::remove_dir_all(&ck).unwrap();
}

#[test]
fn the_ridge_kind_trains_and_evaluates() {
    let ck = tmp("ridge");
    let d = data();
    let train = json(&[
        "train",
        "--data",
        d.to_str().unwrap(),
        "--model",
        "ridge",
        "--model-config",
        r#"{"lambda": 1e-4}"#,
        "--out",
        ck.to_str().unwrap(),
        "--json",
    ]);
    eval_matches(&ck, &train);
    // A wrong setting is refused by the kind's own rules, naming the field.
    let out = delan()
        .args(["train", "--data", d.to_str().unwrap(), "--model", "ridge"])
        .args(["--model-config", r#"{"lambda": -1}"#, "--out"])
        .arg(tmp("ridge-bad"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("ridge.lambda"));
    std::fs::remove_dir_all(&ck).unwrap();
}

#[test]
fn the_three_link_robot_runs_online_with_the_armature_prior_and_in_dynamics() {
    let report = json(&[
        "online",
        "--robot",
        "three-link",
        "--trajectories",
        "cosine",
        "--prior",
        "armature",
        "--iterations",
        "1",
        "--epochs",
        "3",
        "--width",
        "16",
        "--cosine-duration",
        "1",
        "--json",
    ]);
    let e = report
        .pointer("/test/tracking_error")
        .unwrap()
        .as_f64()
        .unwrap();
    assert!(e.is_finite(), "{report}");
    // Gravity alone at rest, arm stretched along +y: tau_i = g sum_{k >= i} m_k y_k, the
    // lever arms of the later links' centres of mass from joint i (uniform rods).
    let cases = tmp("cases.json");
    std::fs::write(
        &cases,
        r#"{"cases": [{"q": [0, 0, 0], "v": [0, 0, 0], "a": [0, 0, 0], "tau_in": [0, 0, 0]}]}"#,
    )
    .unwrap();
    let out = json(&[
        "dynamics",
        "--robot",
        "three-link",
        "--input",
        cases.to_str().unwrap(),
        "--json",
    ]);
    let tau: Vec<f64> = serde_json::from_value(out["cases"][0]["tau_rnea"].clone()).unwrap();
    let g = 9.81;
    let want = [
        g * (1.0 * 0.5 + 0.8 * 1.4 + 0.5 * 2.1),
        g * (0.8 * 0.4 + 0.5 * 1.1),
        g * (0.5 * 0.3),
    ];
    for (t, w) in tau.iter().zip(want) {
        assert!((t - w).abs() < 1e-9 * w, "{tau:?} vs {want:?}");
    }
    std::fs::remove_file(&cases).unwrap();
}

#[test]
fn reproduce_takes_the_crates_prior_kind_and_robot_from_a_profile() {
    // delan's test profile with this crate's entries added, and without SVR: the crate is
    // built without delan's `svr` feature (Cargo.toml), so its catalog has no `svr` kind.
    let test_profile =
        std::fs::read_to_string(root().join("delan-bench/profiles/test.toml")).unwrap();
    let text = test_profile
        .replace(
            "extra_priors = [\"energy\"]",
            "extra_priors = [\"energy\", \"armature\"]",
        )
        .replace(
            "kinds = [\"gpr\", \"svr\", \"lwpr\"]",
            "kinds = [\"gpr\", \"lwpr\", \"ridge\"]",
        )
        .replace("svr = { online_window = 300 }\n", "")
        .replace(
            "[task_space]\nrobots = [\"two-link\"]",
            "[task_space]\nrobots = [\"two-link\", \"three-link\"]",
        );
    assert!(text.contains("armature") && text.contains("ridge") && text.contains("three-link"));
    assert!(!text.contains("svr"), "{text}");
    let dir = tmp("reproduce");
    std::fs::create_dir_all(&dir).unwrap();
    let profile = dir.join("my-test.toml");
    std::fs::write(&profile, text).unwrap();
    let out = dir.join("results");
    ok(&[
        "reproduce",
        "--profile",
        profile.to_str().unwrap(),
        "--only",
        "offline-sample-size,task-space,baselines",
        "--jobs",
        "2",
        "--data",
        data().to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(report.contains("delan-armature"), "{report}");
    // Built without the `figures` feature: the report says the figures were not drawn, and
    // none were.
    assert!(report.contains("figures not drawn"), "{report}");
    assert!(!out.join("baselines.png").exists());
    let sizes = std::fs::read_to_string(out.join("offline-sample-size.json")).unwrap();
    assert!(sizes.contains("delan-armature"));
    let baselines = std::fs::read_to_string(out.join("baselines.json")).unwrap();
    assert!(baselines.contains("\"ridge\""));
    let task = std::fs::read_to_string(out.join("task-space.json")).unwrap();
    assert!(task.contains("three-link"));
    // A prior the catalog lacks is refused before any run, naming it and the known ones.
    let bad = dir.join("bad.toml");
    let text = std::fs::read_to_string(&profile).unwrap();
    std::fs::write(&bad, text.replace("\"armature\"]", "\"armatur\"]")).unwrap();
    let o = delan()
        .args(["reproduce", "--profile", bad.to_str().unwrap(), "--out"])
        .arg(dir.join("bad-out"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("armatur") && e.contains("armature, blackbox-hamiltonian, blackbox-lagrangian"),
        "{e}"
    );
    // delan's own test profile lists SVR, which this build leaves out: refused before any
    // run, naming the feature that brings it.
    let with_svr = dir.join("with-svr.toml");
    std::fs::write(&with_svr, &test_profile).unwrap();
    let o = delan()
        .args([
            "reproduce",
            "--profile",
            with_svr.to_str().unwrap(),
            "--out",
        ])
        .arg(dir.join("svr-out"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("enable the `svr` feature"), "{e}");
    assert!(!dir.join("svr-out/REPORT.md").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_benchmark_scores_the_crates_prior_beside_its_kind_on_its_robot() {
    // delan's bench-test profile with the crate's kind as a reference row and a cosine task
    // on the crate's robot.
    let text = std::fs::read_to_string(root().join("delan-bench/profiles/bench-test.toml"))
        .unwrap()
        .replace(
            "references = [\"ffnn\", \"thesis\", \"energy\", \"friction\", \"gpr\"]",
            "references = [\"ffnn\", \"energy\", \"ridge\"]",
        )
        + "\n[cosines.three]\nrobot = \"three-link\"\nplant = \"nominal\"\ndata_seed = 0\n\
           divisor = 6.0\nbeta = 0.1\nduration = 1.0\ndt = 0.05\ntrain = [\"a\"]\n\
           validation = [\"b\"]\ntest = [\"c\"]\nscales = [1.0, 2.0]\nsteps = 10\n\
           width = 8\ndepth = 1\n\n[cosines.three.frequencies]\na = [3.0, 5.0, 2.0]\n\
           b = [5.0, 2.0, 3.0]\nc = [2.0, 3.0, 5.0]\n";
    assert!(text.contains("ridge") && text.contains("three-link"));
    let dir = tmp("benchmark");
    std::fs::create_dir_all(&dir).unwrap();
    let profile = dir.join("my-bench.toml");
    std::fs::write(&profile, text).unwrap();
    let out = dir.join("card");
    ok(&[
        "benchmark",
        "--prior",
        "armature",
        "--profile",
        profile.to_str().unwrap(),
        "--data",
        data().to_str().unwrap(),
        "--jobs",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    let md = std::fs::read_to_string(out.join("SCORECARD.md")).unwrap();
    assert!(md.contains("| armature | DeLaN, prior `armature`"), "{md}");
    assert!(
        md.contains("**under test**") && md.contains("| ridge |"),
        "{md}"
    );
    assert!(md.contains("| three 2x |"), "{md}");
    let card: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("scorecard.json")).unwrap())
            .unwrap();
    let items = card["items"].as_array().unwrap();
    let three = items
        .iter()
        .find(|i| i["row"] == "armature" && i["task"] == "three")
        .unwrap();
    for r in three["runs"].as_array().unwrap() {
        assert!(r["error"].is_null(), "{r}");
        assert!(
            r["scores"]["1x"]["error"].as_f64().unwrap().is_finite(),
            "{r}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// What the crate's build leaves out (Cargo.toml: no `svr`, no `mcap`) is an error that
/// names the feature, never a silent substitute.
#[test]
fn the_features_this_build_leaves_out_are_named_when_asked_for() {
    let fails_naming = |args: &[&str], feature: &str| {
        let out = delan().args(args).output().unwrap();
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(
            e.contains(&format!("enable the `{feature}` feature")),
            "{args:?}: {e}"
        );
    };
    let d = data();
    let ck = tmp("svr");
    let (d, ck_s) = (d.to_str().unwrap(), ck.to_str().unwrap());
    fails_naming(
        &["train", "--data", d, "--model", "svr", "--out", ck_s],
        "svr",
    );
    assert!(!ck.exists());
    // An .mcap dataset: the loader refuses it without reading it.
    let rec = tmp("rec.mcap");
    std::fs::write(&rec, b"not read").unwrap();
    fails_naming(
        &["train", "--data", rec.to_str().unwrap(), "--out", ck_s],
        "mcap",
    );
    std::fs::remove_file(&rec).unwrap();
    // A recording of an online run: refused by the configuration's checks, before the run.
    let rec = tmp("online.mcap");
    fails_naming(
        &[
            "online",
            "--robot",
            "three-link",
            "--trajectories",
            "cosine",
            "--iterations",
            "1",
            "--epochs",
            "1",
            "--cosine-duration",
            "1",
            "--record",
            rec.to_str().unwrap(),
        ],
        "mcap",
    );
    assert!(!rec.exists());
}
