//! Issue 32 on `delan reproduce`'s outputs: results written atomically (SIGKILL, ENOSPC and
//! EIO injected at each write, fsync and rename of offline-validation's results leave the
//! old or the new files, never a truncated one), the output directory locked, `--plot-only`
//! judging by the profile the results were run with, and figures of diverged series drawn
//! in bounded time.
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");
const BIN: &str = env!("CARGO_BIN_EXE_delan");

fn delan() -> Command {
    let mut c = Command::new(BIN);
    c.current_dir(env!("CARGO_MANIFEST_DIR"))
        .arg("--threads")
        .arg("1");
    c
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("delan-repro-out-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn copy_dir(from: &Path, to: &Path) {
    let _ = std::fs::remove_dir_all(to);
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

/// `reproduce --profile test --only offline-validation`, run once for this file's tests, with
/// its runs stored (`--store`) so a rerun only loads them and rewrites the results: the
/// directory holding `out/` and `store/`.
fn validation_run() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = scratch("base");
        let out = repro(&d.join("out"), &d.join("store"), &[]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        d
    })
}

fn repro_args(out: &Path, store: &Path) -> Vec<String> {
    [
        "--threads",
        "1",
        "reproduce",
        "--profile",
        "test",
        "--only",
        "offline-validation",
        "--data",
        DATA,
        "--out",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([
        out.to_string_lossy().into_owned(),
        "--store".into(),
        store.to_string_lossy().into_owned(),
    ])
    .collect()
}

fn repro(out: &Path, store: &Path, extra: &[&str]) -> Output {
    Command::new(BIN)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(repro_args(out, store))
        .args(extra)
        .output()
        .unwrap()
}

fn plot_only(out: &Path, extra: &[&str]) -> Output {
    delan()
        .args(["reproduce", "--plot-only", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Defect 7: `--plot-only` re-judges with the profile the results were run with (as their
/// run files record it), not the quick profile's criteria, and refuses another profile.
#[test]
fn plot_only_judges_by_the_profile_the_results_were_run_with() {
    let d = scratch("plot-profile");
    let out = d.join("out");
    copy_dir(&validation_run().join("out"), &out);
    let claims = std::fs::read(out.join("offline-validation.claims.json")).unwrap();
    let o = plot_only(&out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(
        report.contains("table of profile `test`"),
        "REPORT.md names another profile's criteria"
    );
    assert_eq!(
        std::fs::read(out.join("offline-validation.claims.json")).unwrap(),
        claims
    );
    // Naming the profile it ran with is fine; another one is refused, naming both.
    let o = plot_only(&out, &["--profile", "test"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = plot_only(&out, &["--profile", "quick"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("were run with profile `test`") && e.contains("--profile quick"),
        "{e}"
    );
    // A run file whose profile is nowhere to be found: refused, not judged by quick's.
    let run = out.join("offline-validation.run.json");
    let mut info: Value = serde_json::from_slice(&std::fs::read(&run).unwrap()).unwrap();
    info["profile_sha256"] = "00".repeat(32).into();
    info["profile_origin"] = "/nonexistent/mine.toml".into();
    std::fs::write(&run, serde_json::to_vec(&info).unwrap()).unwrap();
    let o = plot_only(&out, &[]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--profile FILE.toml"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&d);
}

/// Runs `cmd` for at most `limit`, killing it if it takes longer: (output, in time).
fn run_with_limit(mut cmd: Command, limit: Duration) -> (Output, bool) {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > limit {
            child.kill().unwrap();
            return (child.wait_with_output().unwrap(), false);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    (child.wait_with_output().unwrap(), true)
}

/// Sets every number under `v` to ±1e308, alternating: a diverged model's output.
fn diverge(v: &mut Value, sign: &mut f64) {
    match v {
        Value::Number(_) => {
            *v = serde_json::json!(*sign * 1e308);
            *sign = -*sign;
        }
        Value::Array(a) => a.iter_mut().for_each(|x| diverge(x, sign)),
        Value::Object(o) => o.values_mut().for_each(|x| diverge(x, sign)),
        _ => {}
    }
}

/// Defect 6: `--plot-only` on a result whose model diverged (series at ±1e308) draws its
/// figure in seconds instead of hanging in the axis' tick search.
#[test]
fn plot_only_on_series_at_1e308_finishes() {
    let d = scratch("huge");
    let out = d.join("out");
    copy_dir(&validation_run().join("out"), &out);
    let json = out.join("offline-validation.json");
    let mut v: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    for c in v["characters"].as_array_mut().unwrap() {
        diverge(&mut c["delan"], &mut 1.0);
    }
    std::fs::write(&json, serde_json::to_vec(&v).unwrap()).unwrap();
    let mut cmd = delan();
    cmd.args(["reproduce", "--plot-only", "--out"]).arg(&out);
    let (o, in_time) = run_with_limit(cmd, Duration::from_secs(60));
    assert!(in_time, "--plot-only still drawing after 60 s");
    assert!(o.status.success(), "{}", stderr(&o));
    let png = std::fs::read(out.join("offline-validation.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG") && png.ends_with(b"IEND\xaeB`\x82"));
    let _ = std::fs::remove_dir_all(&d);
}

/// Defect 8: a second `reproduce` into an `--out` another run is writing fails at once,
/// naming the holder, and writes nothing.
#[test]
fn a_second_run_into_the_same_out_is_refused() {
    let d = scratch("lock");
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    // The lock a running `reproduce` holds on its --out (through a link too).
    let held = delan_core::io::preflight::OutputDir::open(&out).unwrap();
    let link = d.join("link");
    std::os::unix::fs::symlink(&out, &link).unwrap();
    for target in [&out, &link] {
        let t0 = Instant::now();
        let o = repro(target, &d.join("store"), &[]);
        assert!(!o.status.success());
        let e = stderr(&o);
        assert!(
            e.contains("is being written by") && e.contains(&format!("pid {}", std::process::id())),
            "{e}"
        );
        assert!(t0.elapsed() < Duration::from_secs(30));
    }
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0);
    drop(held);
    let _ = std::fs::remove_dir_all(&d);
}

/// A result file that a regular file cannot replace (a FIFO, a directory) is refused before
/// the experiments run, naming it, and nothing is written (it was refused only at the end).
#[test]
fn an_unreplaceable_result_file_is_refused_before_the_run() {
    let d = scratch("preflight");
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    for (name, make) in [
        ("REPORT.md", "fifo"),
        ("offline-validation.json", "fifo"),
        ("offline-validation.png", "dir"),
    ] {
        let p = out.join(name);
        if make == "fifo" {
            let ok = Command::new("mkfifo").arg(&p).status().unwrap().success();
            assert!(ok, "mkfifo {}", p.display());
        } else {
            std::fs::create_dir(&p).unwrap();
        }
        let t0 = Instant::now();
        let o = repro(&out, &d.join("store"), &[]);
        assert!(!o.status.success());
        let e = stderr(&o);
        assert!(
            e.contains(name) && e.contains("not a regular file"),
            "{name}: {e}"
        );
        // Refused before any training (the experiment alone takes seconds).
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "{name}: {:?}",
            t0.elapsed()
        );
        assert!(
            !d.join("store").join("runs").exists(),
            "{name}: a run was stored"
        );
        if make == "fifo" {
            std::fs::remove_file(&p).unwrap();
        } else {
            std::fs::remove_dir(&p).unwrap();
        }
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// Whether `path` holds a complete file of its kind: JSON that parses, a PNG ending in its
/// IEND chunk, a REPORT.md ending as a complete one does.
fn complete(path: &Path, report_tail: &str) -> bool {
    let Ok(bytes) = std::fs::read(path) else {
        return false;
    };
    match path.extension().and_then(|e| e.to_str()) {
        Some("json") => serde_json::from_slice::<Value>(&bytes).is_ok(),
        Some("png") => bytes.starts_with(b"\x89PNG") && bytes.ends_with(b"IEND\xaeB`\x82"),
        Some("md") => String::from_utf8_lossy(&bytes).ends_with(report_tail),
        _ => true,
    }
}

fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Defect 8 and the fault-injection run the issue asks for: a rerun of offline-validation
/// (its runs taken from the store, so it only rewrites the results) is SIGKILLed at each of
/// its writes, fsyncs and renames in turn, or its writes fail with ENOSPC and its fsyncs
/// with EIO; afterwards every result file is the old one or the complete new one, never
/// truncated or missing. Where strace is missing the test says so and passes.
#[test]
fn killed_or_failing_result_writes_leave_the_old_or_the_new_files() {
    if Command::new("strace")
        .arg("-V")
        .output()
        .map_or(true, |o| !o.status.success())
    {
        eprintln!("strace not available: fault injection skipped");
        return;
    }
    let d = scratch("faults");
    let base = validation_run();
    let (old, store) = (d.join("old"), d.join("store"));
    copy_dir(&base.join("out"), &old);
    copy_dir(&base.join("store"), &store);
    // The old results, told apart from the new ones by their bytes: the same values,
    // written compactly.
    let json = "offline-validation.json";
    let v: Value = serde_json::from_slice(&std::fs::read(old.join(json)).unwrap()).unwrap();
    std::fs::write(old.join(json), serde_json::to_vec(&v).unwrap()).unwrap();
    let old_json = std::fs::read(old.join(json)).unwrap();
    let new_json = std::fs::read(base.join("out").join(json)).unwrap();
    assert_ne!(old_json, new_json);
    let report = std::fs::read_to_string(base.join("out/REPORT.md")).unwrap();
    let tail: String = report.lines().last().unwrap().to_string() + "\n";
    let files = listing(&old);
    let target = d.join("out");
    let mut outcomes = std::collections::BTreeMap::<String, usize>::new();
    for (syscalls, fault) in [
        ("write", "signal=SIGKILL"),
        ("write", "error=ENOSPC"),
        ("fsync", "signal=SIGKILL"),
        ("fsync", "error=EIO"),
        ("rename,renameat,renameat2", "signal=SIGKILL"),
    ] {
        for when in 1..=200 {
            copy_dir(&old, &target);
            let out = Command::new("strace")
                .args(["-f", "-qq", "-o", "/dev/null", "-e"])
                .arg(format!("trace={syscalls}"))
                .arg("-e")
                .arg(format!("inject={syscalls}:{fault}:when={when}"))
                .arg(BIN)
                .current_dir(env!("CARGO_MANIFEST_DIR"))
                .args(repro_args(&target, &store))
                .output()
                .unwrap();
            let at = format!("{syscalls} {fault} at call {when}");
            // Every result file is still there and complete (leftover temporaries of the
            // killed writer are hidden names, swept by the next run).
            let visible: Vec<String> = listing(&target)
                .into_iter()
                .filter(|n| !n.starts_with('.'))
                .collect();
            assert_eq!(visible, files, "{at}: {}", stderr(&out));
            for f in &files {
                assert!(complete(&target.join(f), &tail), "{at}: {f} is truncated");
            }
            let now = std::fs::read(target.join(json)).unwrap();
            let state = if now == old_json {
                "old"
            } else if now == new_json {
                "new"
            } else {
                panic!("{at}: {json} is neither the old nor the new result")
            };
            *outcomes
                .entry(format!("{syscalls} {fault} -> {state}"))
                .or_default() += 1;
            // Past the last such call the run completes untouched.
            if out.status.success() {
                assert_eq!(state, "new", "{at}");
                break;
            }
            assert!(when < 200, "{at}: still failing");
        }
    }
    eprintln!("fault injection outcomes: {outcomes:#?}");
    // A clean run afterwards sweeps what the killed writers left.
    let out = repro(&target, &store, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(listing(&target), files);
    let _ = std::fs::remove_dir_all(&d);
}
