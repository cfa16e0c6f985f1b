//! Fault injection on the atomic-artifact protocol: this test binary re-runs itself as a
//! writer (the `writer_child` test, active only with `DELAN_FAULT_CHILD` set) under
//! `strace -f -e inject=...`, SIGKILLed or given errors at each write, fsync and rename, and
//! checks that the target afterwards is exactly the old artifact or exactly the new one.
//! A full disk is a real 64 KiB tmpfs in a private mount namespace (`unshare -m`).
//! Where strace or unshare/mount are missing, the checks print a notice and pass.
use delan_core::io::artifact::{recover, AtomicFile, StagedDir};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const OLD: [(&str, &str); 2] = [
    ("config.json", "old config"),
    ("model.safetensors", "old w"),
];
const NEW: [(&str, &str); 3] = [
    ("config.json", "new config"),
    ("model.safetensors", "new weights"),
    ("result.json", "new result"),
];

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("delan-faults-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The files of `dir` and their text (empty when `dir` is missing).
fn contents(dir: &Path) -> BTreeMap<String, String> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return BTreeMap::new();
    };
    entries
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read_to_string(e.path()).unwrap(),
            )
        })
        .collect()
}

fn as_map(files: &[(&str, &str)]) -> BTreeMap<String, String> {
    files
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

/// The writer: a staged checkpoint-like directory, or a file written in three pieces. It
/// exits at once with 0 when the save returned Ok and 3 when it returned an error, so no
/// later output of the harness can be mistaken for the save's outcome.
#[test]
fn writer_child() {
    let Ok(mode) = std::env::var("DELAN_FAULT_CHILD") else {
        return;
    };
    let target = PathBuf::from(std::env::var("DELAN_FAULT_TARGET").unwrap());
    let saved = match mode.as_str() {
        "dir" => (|| {
            let s = StagedDir::new(&target)?;
            for (name, text) in NEW {
                s.write_file(name, text.as_bytes())?;
            }
            s.commit()
        })()
        .is_ok(),
        "file" => (|| {
            let mut f = AtomicFile::create(&target)?;
            for piece in ["new ", "file ", "contents"] {
                let io = |e| delan_core::Error::Io {
                    path: target.clone(),
                    source: e,
                };
                f.write_all(piece.as_bytes()).map_err(io)?;
                f.flush().map_err(io)?;
            }
            f.commit()
        })()
        .is_ok(),
        "enospc" => {
            enospc_child(&target);
            true
        }
        other => panic!("unknown child mode {other}"),
    };
    std::process::exit(if saved { 0 } else { 3 });
}

/// Inside a private mount namespace with a 64 KiB tmpfs at `mnt`: a good artifact, a disk
/// filled to the last few KiB, then a save of a bigger artifact.
fn enospc_child(mnt: &Path) {
    let target = mnt.join("ck");
    let s = StagedDir::new(&target).unwrap();
    for (name, text) in OLD {
        s.write_file(name, text.as_bytes()).unwrap();
    }
    s.commit().unwrap();
    // Fill the filesystem, leaving less room than the new weights need.
    let mut filler = std::fs::File::create(mnt.join("filler")).unwrap();
    let block = vec![7u8; 4096];
    while filler.write_all(&block).is_ok() {}
    drop(filler);
    std::fs::OpenOptions::new()
        .write(true)
        .open(mnt.join("filler"))
        .unwrap()
        .set_len(std::fs::metadata(mnt.join("filler")).unwrap().len() - 8192)
        .unwrap();
    let s = StagedDir::new(&target).unwrap();
    s.write_file("config.json", b"new config").unwrap();
    let err = s
        .write_file("model.safetensors", &vec![1u8; 64 << 10])
        .expect_err("64 KiB cannot fit in 8 KiB");
    drop(s);
    let left: Vec<String> = std::fs::read_dir(mnt)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(contents(&target), as_map(&OLD));
    let mut left = left;
    left.sort();
    assert_eq!(left, ["ck", "filler"], "staging directory left behind");
    println!("ENOSPC-OK {err}");
}

fn have(tool: &str) -> bool {
    Command::new(tool)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

fn child(mode: &str, target: &Path, wrapper: &[&str]) -> Output {
    let exe = std::env::current_exe().unwrap();
    let mut cmd = Command::new(wrapper[0]);
    cmd.args(&wrapper[1..])
        .arg(exe)
        .args(["--exact", "writer_child", "--test-threads=1", "--quiet"])
        .env("DELAN_FAULT_CHILD", mode)
        .env("DELAN_FAULT_TARGET", target);
    cmd.output().unwrap()
}

/// How a writer run ended.
#[derive(Debug, PartialEq)]
enum End {
    /// The save returned Ok.
    Saved,
    /// The save returned an error.
    Failed,
    /// Killed, or the harness failed before the save ran.
    Other,
}

fn end(o: &Output) -> End {
    match o.status.code() {
        Some(0) => End::Saved,
        Some(3) => End::Failed,
        _ => End::Other,
    }
}

/// Runs the directory writer under `inject` (None: no fault) over a fresh old artifact and
/// returns how it ended and what the target holds.
fn run_dir(base: &Path, inject: &[&str]) -> (End, BTreeMap<String, String>) {
    let _ = std::fs::remove_dir_all(base);
    std::fs::create_dir_all(base).unwrap();
    let target = base.join("ck");
    std::fs::create_dir(&target).unwrap();
    for (name, text) in OLD {
        std::fs::write(target.join(name), text).unwrap();
    }
    let mut wrapper = vec!["strace", "-f", "-qq", "-o", "/dev/null"];
    for spec in inject {
        wrapper.extend(["-e", spec]);
    }
    let out = if inject.is_empty() {
        child("dir", &target, &["env"])
    } else {
        child("dir", &target, &wrapper)
    };
    (end(&out), contents(&target))
}

fn strace_or_skip() -> bool {
    if have("strace") {
        return true;
    }
    println!("NOTICE: strace not installed; fault-injection checks skipped");
    false
}

/// Every kill point of a save over a good artifact leaves exactly the old or the new one,
/// and the next save cleans up what the killed one left.
#[test]
fn sigkill_at_every_write_fsync_and_rename_leaves_old_or_new() {
    if !strace_or_skip() {
        return;
    }
    let base = scratch("kill");
    let (old, new) = (as_map(&OLD), as_map(&NEW));
    let (how, got) = run_dir(&base, &[]);
    assert!(
        how == End::Saved && got == new,
        "without faults: {how:?} {got:?}"
    );
    let mut outcomes = BTreeMap::new();
    // The last case refuses the exchanging rename (as a filesystem without it would), so the
    // fallback's rename-aside + rename runs, and kills each of those renames.
    let no_exchange = "inject=renameat2:error=EINVAL";
    for (syscall, extra) in [
        ("write", None),
        ("fsync", None),
        ("rename,renameat,renameat2", None),
        ("unlink,unlinkat,rmdir", None),
        ("rename,renameat", Some(no_exchange)),
    ] {
        let mut completed = false;
        for when in 1..=64 {
            let spec = format!("inject={syscall}:signal=SIGKILL:when={when}");
            let specs: Vec<&str> = extra.into_iter().chain([spec.as_str()]).collect();
            let (how, mut got) = run_dir(&base, &specs);
            if got.is_empty() && extra.is_some() {
                // Killed between the fallback's two renames: no target (a reader gets an
                // error, never a mix) until the next writer, or recover, puts the old back.
                *outcomes.entry((syscall, "missing")).or_insert(0) += 1;
                recover(&base.join("ck")).unwrap();
                got = contents(&base.join("ck"));
                assert_eq!(got, old, "{spec}: recover did not restore the old artifact");
            }
            assert!(
                got == old || got == new,
                "{spec}: the target is a mix: {got:?}"
            );
            *outcomes
                .entry((syscall, if got == old { "old" } else { "new" }))
                .or_insert(0) += 1;
            if how == End::Saved {
                assert_eq!(got, new, "{spec}: saved, yet the target is old");
                completed = true;
                break;
            }
            // A later save over the debris works and leaves no sibling behind.
            let target = base.join("ck");
            let s = StagedDir::new(&target).unwrap();
            s.write_file("config.json", b"next").unwrap();
            s.commit().unwrap();
            let names: Vec<String> = std::fs::read_dir(&base)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            assert_eq!(names, ["ck"], "{spec}: debris not cleaned: {names:?}");
        }
        assert!(completed, "{syscall}: still killed after 64 calls");
    }
    // The kill points must straddle the commit: some runs keep the old artifact, others
    // (a kill after the exchange) already have the new one.
    assert!(outcomes.keys().any(|k| k.1 == "old"), "{outcomes:?}");
    assert!(outcomes.keys().any(|k| k.1 == "new"), "{outcomes:?}");
    println!("kill outcomes (syscall, target after kill) -> runs: {outcomes:?}");
}

/// I/O errors at each write and fsync make the save fail and keep the old artifact.
#[test]
fn io_errors_keep_the_old_artifact() {
    if !strace_or_skip() {
        return;
    }
    let base = scratch("eio");
    let old = as_map(&OLD);
    for (syscall, error) in [("write", "ENOSPC"), ("fsync", "EIO"), ("renameat2", "EIO")] {
        let mut failures = 0;
        for when in 1..=64 {
            let spec = format!("inject={syscall}:error={error}:when={when}");
            let (how, got) = run_dir(&base, &[&spec]);
            match how {
                End::Saved => {
                    assert_eq!(got, as_map(&NEW), "{spec}");
                    break;
                }
                End::Failed => failures += 1,
                // The harness itself failed before the save.
                End::Other => {}
            }
            assert_eq!(got, old, "{spec}: a failed save changed the target");
        }
        assert!(
            failures > 0,
            "{syscall}: the writer never saw the injected error"
        );
    }
}

/// The same for a single file written in pieces (a recording).
#[test]
fn atomic_file_under_sigkill_is_old_or_new() {
    if !strace_or_skip() {
        return;
    }
    let base = scratch("file");
    let target = base.join("rec.mcap");
    for when in 1..=64 {
        std::fs::write(&target, "old").unwrap();
        let spec = format!("inject=write:signal=SIGKILL:when={when}");
        let out = child(
            "file",
            &target,
            &["strace", "-f", "-qq", "-o", "/dev/null", "-e", &spec],
        );
        let got = std::fs::read_to_string(&target).unwrap();
        assert!(
            got == "old" || got == "new file contents",
            "{spec}: {got:?}"
        );
        if end(&out) == End::Saved {
            assert_eq!(got, "new file contents");
            return;
        }
    }
    panic!("still killed after 64 writes");
}

/// A real full disk: a 64 KiB tmpfs.
#[test]
fn full_disk_keeps_the_old_artifact() {
    let probe = Command::new("unshare")
        .args(["-m", "true"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !probe {
        println!("NOTICE: cannot create a mount namespace (unshare -m); full-disk check skipped");
        return;
    }
    let mnt = scratch("tmpfs");
    let exe = std::env::current_exe().unwrap();
    let script = format!(
        "mount -t tmpfs -o size=64k tmpfs '{m}' && exec '{e}' --exact writer_child \
         --test-threads=1 --nocapture --quiet",
        m = mnt.display(),
        e = exe.display()
    );
    let out = Command::new("unshare")
        .args(["-m", "--propagation", "private", "sh", "-c", &script])
        .env("DELAN_FAULT_CHILD", "enospc")
        .env("DELAN_FAULT_TARGET", &mnt)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("ENOSPC-OK"),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("No space left on device"), "{stdout}");
}
