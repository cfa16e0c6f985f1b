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

/// Fields that are legitimately absent (`None`) in some experiments.
const OPTIONAL: [&str; 2] = ["friction", "noise"];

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
        "friction-residual",
        "seeding",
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
    // Learned models per size and seed, PD and RNE once.
    assert_eq!(oc["runs"].as_array().unwrap().len(), 2 + 2 * 2);
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(report.contains("claims held"));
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
    assert!(run(&["--seeds", "0"]).contains("--seeds must be at least 1"));
    let e = run(&["--data", "/nonexistent.npz", "--out", "/tmp/delan-never"]);
    assert!(e.contains("/nonexistent.npz"), "{e}");
}
