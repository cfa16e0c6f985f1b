//! Fault injection on `delan train` saving over a good checkpoint: under
//! `strace -f -e inject=...` the run is SIGKILLed at every write, fsync, rename, unlink and
//! mkdir it makes, or its writes fail with ENOSPC (a full disk) or its fsyncs with EIO, one
//! injection point per run. After each, `delan eval` on the directory must give the old
//! checkpoint's exact numbers, the new one's exact numbers, or an error: never a mix, never a
//! model nobody trained. Where strace is missing the test prints a notice and passes.
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");
const BIN: &str = env!("CARGO_BIN_EXE_delan");

fn scratch() -> PathBuf {
    let d = std::env::temp_dir().join(format!("delan-ck-faults-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn train_args(out: &Path, seed: &str) -> Vec<String> {
    [
        "train", "--data", DATA, "--width", "8", "--epochs", "3", "--batch", "256", "--seed", seed,
        "--force", "--json", "--out",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([out.to_string_lossy().into_owned()])
    .collect()
}

fn run(cmd: &mut Command) -> Output {
    cmd.output().expect("runs")
}

/// The test metrics `delan eval` reports for a checkpoint, or None when it refuses it.
fn eval(ck: &Path) -> Option<Value> {
    let out = run(Command::new(BIN).args([
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--data",
        DATA,
        "--test",
        "e,q,v",
        "--json",
    ]));
    out.status
        .success()
        .then(|| serde_json::from_slice::<Value>(&out.stdout).unwrap()["test"].clone())
}

fn copy_dir(from: &Path, to: &Path) {
    let _ = std::fs::remove_dir_all(to);
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

#[test]
fn a_killed_or_failing_save_leaves_the_old_checkpoint_or_the_new_one() {
    if run(Command::new("strace").arg("-V")).status.code() != Some(0) {
        eprintln!("strace not available: fault injection skipped");
        return;
    }
    let dir = scratch();
    let (good, fresh) = (dir.join("good"), dir.join("fresh"));
    assert!(run(Command::new(BIN).args(train_args(&good, "1")))
        .status
        .success());
    assert!(run(Command::new(BIN).args(train_args(&fresh, "2")))
        .status
        .success());
    let old = eval(&good).expect("the good checkpoint evaluates");
    let new = eval(&fresh).expect("the fresh checkpoint evaluates");
    assert_ne!(old, new, "the two runs must be told apart");

    let target = dir.join("target");
    let mut outcomes = std::collections::BTreeMap::<String, usize>::new();
    for (syscalls, fault) in [
        ("write", "signal=SIGKILL"),
        ("fsync", "signal=SIGKILL"),
        ("rename,renameat,renameat2", "signal=SIGKILL"),
        ("unlink,unlinkat", "signal=SIGKILL"),
        ("mkdir,mkdirat", "signal=SIGKILL"),
        ("write", "error=ENOSPC"),
        ("fsync", "error=EIO"),
    ] {
        for when in 1..=64 {
            copy_dir(&good, &target);
            let out = run(Command::new("strace")
                .args(["-f", "-qq", "-o", "/dev/null", "-e"])
                .arg(format!("trace={syscalls}"))
                .arg("-e")
                .arg(format!("inject={syscalls}:{fault}:when={when}"))
                .arg(BIN)
                .args(train_args(&target, "2")));
            let state = match eval(&target) {
                None => "error",
                Some(m) if m == old => "old",
                Some(m) if m == new => "new",
                Some(m) => panic!(
                    "{syscalls} {fault} at call {when}: eval gave numbers of neither run: {m}"
                ),
            };
            *outcomes
                .entry(format!("{syscalls} {fault} -> {state}"))
                .or_default() += 1;
            if fault.starts_with("error") {
                // A failing disk never costs the old checkpoint (a failure after the save,
                // printing the report, leaves the new one).
                assert_ne!(state, "error", "{syscalls} {fault} at call {when}");
            }
            // Past the last such call the run completes untouched.
            if out.status.success() {
                assert_eq!(state, "new", "{syscalls} {fault} at call {when}");
                break;
            }
        }
    }
    eprintln!("fault injection outcomes: {outcomes:#?}");
    let _ = std::fs::remove_dir_all(&dir);
}
