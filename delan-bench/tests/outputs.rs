//! Issue 32's output protocol through the CLI: `--force` replaces only regular files and
//! delan's own directories (never a device, FIFO or socket), never an input of the same
//! run, symlinked outputs are settled before any work, dead writers' temporaries are
//! swept; and the messages that named the wrong thing (defect 19).
mod common;
use common::{delan, DATA};

use std::os::unix::fs::symlink;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Instant;

fn tmp(name: &str) -> PathBuf {
    // No "output" in the name: the messages test looks for that word.
    common::scratch("i32", name)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Fails (not 0, not a signal, no panic) and says every `want`; returns stderr.
fn refused(out: &Output, want: &[&str]) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.code().is_some_and(|c| c != 0),
        "exit {:?}: {err}",
        out.status
    );
    assert!(!err.contains("panicked"), "{err}");
    for w in want {
        assert!(err.contains(w), "'{w}' not in: {err}");
    }
    err
}

fn mkfifo(path: &Path) {
    let st = std::process::Command::new("mkfifo")
        .arg(path)
        .status()
        .unwrap();
    assert!(st.success());
}

fn is_fifo(path: &Path) -> bool {
    use std::os::unix::fs::FileTypeExt;
    std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_fifo())
}

/// A small CSV log of two joints (q, qd, tau at 100 Hz) for `import`.
fn csv_log(dir: &Path) -> PathBuf {
    let mut text = String::from("q0,q1,qd0,qd1,tau0,tau1\n");
    for i in 0..200 {
        let t = i as f64 / 100.0;
        let (q0, q1) = (t.sin(), (2.0 * t).cos());
        let (v0, v1) = (t.cos(), -2.0 * (2.0 * t).sin());
        text.push_str(&format!("{q0},{q1},{v0},{v1},{},{}\n", q0 + v0, q1 - v1));
    }
    let p = dir.join("log.csv");
    std::fs::write(&p, text).unwrap();
    p
}

fn import(out: &Path, csv: &Path, force: bool) -> Output {
    let mut a = vec![
        "import",
        "--columns",
        "q=0:2,qd=2:4,tau=4:6",
        "--header",
        "--rate",
        "100",
        "--out",
        s(out),
    ];
    if force {
        a.push("--force");
    }
    a.push(s(csv));
    delan(&a)
}

fn online_record(extra: &[&str]) -> Output {
    let mut a = vec![
        "online",
        "--model",
        "pd",
        "--trajectories",
        "cosine",
        "--duration",
        "0.5",
        "--force",
    ];
    a.extend(extra);
    delan(&a)
}

/// Defect 2: `--force` never replaces a FIFO or a device with a regular file (recording,
/// import); the refusal says what the path is.
#[test]
fn force_refuses_to_replace_a_fifo_or_a_device() {
    let d = tmp("fifo");
    let fifo = d.join("x.mcap");
    mkfifo(&fifo);
    refused(
        &online_record(&["--record", s(&fifo)]),
        &["FIFO", "not a regular file"],
    );
    assert!(is_fifo(&fifo));
    let npz = d.join("x.npz");
    mkfifo(&npz);
    let csv = csv_log(&d);
    refused(&import(&npz, &csv, true), &["FIFO", "not a regular file"]);
    assert!(is_fifo(&npz));
    // A character device: /dev/null (checked only; refused before anything opens it).
    refused(
        &online_record(&["--record", "/dev/null"]),
        &["/dev/null", "character device"],
    );
    refused(
        &import(Path::new("/dev/null"), &csv, true),
        &["/dev/null", "character device"],
    );
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::metadata("/dev/null")
        .unwrap()
        .file_type()
        .is_char_device());
}

/// Defect 3: `--record` never overwrites the run's own `--urdf` or `--robot-profile`.
#[test]
fn record_refuses_to_overwrite_the_runs_urdf_or_robot_profile() {
    let d = tmp("inputs");
    let urdf = d.join("arm.urdf");
    std::fs::write(&urdf, delan_sim::robots::TWO_LINK_G3_URDF).unwrap();
    // With gains the run itself would succeed, and the recording replace the file.
    let profile = d.join("arm.json");
    let gains = r#"{"gains": {"kp": [200, 100], "kd": [20, 10]}}"#;
    std::fs::write(&profile, gains).unwrap();
    let base = [
        "online",
        "--model",
        "pd",
        "--data",
        DATA,
        "--train",
        "a",
        "--test",
        "e",
        "--duration",
        "0.5",
        "--force",
        "--urdf",
        s(&urdf),
        "--robot-profile",
        s(&profile),
    ];
    for target in [&urdf, &profile] {
        let mut a = base.to_vec();
        a.extend(["--record", s(target)]);
        refused(&delan(&a), &["is an input of this run", s(target)]);
    }
    // Through another name too (a link to the URDF is refused as a link, a hard link as the
    // input it is).
    let hard = d.join("hard.urdf");
    std::fs::hard_link(&urdf, &hard).unwrap();
    let mut a = base.to_vec();
    a.extend(["--record", s(&hard)]);
    refused(&delan(&a), &["is an input of this run"]);
    assert_eq!(
        std::fs::read_to_string(&urdf).unwrap(),
        delan_sim::robots::TWO_LINK_G3_URDF
    );
    assert_eq!(std::fs::read_to_string(&profile).unwrap(), gains);
    // A settings file given as @FILE is an input as well (it became an MCAP file before).
    let settings = d.join("mc.json");
    let mc = r#"{"fit": {"passes": 1}}"#;
    std::fs::write(&settings, mc).unwrap();
    let at = format!("@{}", s(&settings));
    let mut a = base.to_vec();
    a[2] = "lwpr";
    a.extend(["--model-config", &at, "--record", s(&settings)]);
    refused(&delan(&a), &["is an input of this run", s(&settings)]);
    let mut a = base.to_vec();
    a[2] = "delan";
    let pc = d.join("pc.json");
    std::fs::write(&pc, "{}").unwrap();
    let at = format!("@{}", s(&pc));
    a.extend(["--prior-config", &at, "--record", s(&pc)]);
    refused(&delan(&a), &["is an input of this run", s(&pc)]);
    assert_eq!(std::fs::read_to_string(&settings).unwrap(), mc);
    assert_eq!(std::fs::read_to_string(&pc).unwrap(), "{}");
    // The same run recording elsewhere succeeds: the refusals above were the inputs'.
    let mut a = base.to_vec();
    let rec = d.join("run.mcap");
    // What a recording killed by SIGINT leaves (pid far above pid_max: dead); defect 20.
    let stale = d.join(format!(".run.tmp-{}-5.mcap", 0x7fff_fff0u32));
    std::fs::write(&stale, "partial").unwrap();
    a.extend(["--record", s(&rec)]);
    let ok = delan(&a);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(rec.is_file());
    assert!(!stale.exists(), "the dead recording's temporary was left");
}

fn train(out: &Path, epochs: &str, force: bool) -> Output {
    let mut a = vec![
        "train",
        "--data",
        DATA,
        "--width",
        "4",
        "--depth",
        "1",
        "--epochs",
        epochs,
        "--out",
        s(out),
    ];
    if force {
        a.push("--force");
    }
    delan(&a)
}

/// Defect 4: a symlinked `--out` (dangling, or to an existing checkpoint with `--force`) is
/// refused by the pre-flight check, at once, not after training.
#[test]
fn a_symlinked_out_is_refused_before_training() {
    let d = tmp("symlink-out");
    let ck = d.join("ck");
    let ok = train(&ck, "1", false);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let config = std::fs::read(ck.join("config.json")).unwrap();
    let to_ck = d.join("to-ck");
    symlink(&ck, &to_ck).unwrap();
    let dangling = d.join("dangling");
    symlink(d.join("nowhere"), &dangling).unwrap();
    for (link, want) in [(&to_ck, "symbolic link"), (&dangling, "does not exist")] {
        let t = Instant::now();
        // 100,000 epochs take minutes: a refusal in seconds was made before training.
        let err = refused(&train(link, "100000", true), &[s(link), want]);
        assert!(t.elapsed().as_secs() < 30, "{:?}: {err}", t.elapsed());
        assert!(std::fs::symlink_metadata(link)
            .unwrap()
            .file_type()
            .is_symlink());
    }
    assert_eq!(std::fs::read(ck.join("config.json")).unwrap(), config);
    assert!(!d.join("nowhere").exists());
}

/// Defect 20: `import` goes through the shared output check (a symlink loop as `--out` is
/// refused, not replaced) and removes what dead writers of its target left.
#[test]
fn import_uses_the_shared_output_check_and_sweeps_dead_temporaries() {
    let d = tmp("import");
    let csv = csv_log(&d);
    let (a, b) = (d.join("a.npz"), d.join("b.npz"));
    symlink(&b, &a).unwrap();
    symlink(&a, &b).unwrap();
    for force in [false, true] {
        refused(&import(&a, &csv, force), &["symbolic link loop"]);
        assert!(std::fs::symlink_metadata(&a)
            .unwrap()
            .file_type()
            .is_symlink());
    }
    // Temporaries of a dead writer (pid far above pid_max) of the target: the old naming
    // of write_npz and the atomic writer's; a live process's (ours) is left alone.
    let out = d.join("data.npz");
    let dead = 0x7fff_fff0u32;
    let stale = [
        d.join(format!("data.npz.tmp{dead}")),
        d.join(format!(".data.tmp-{dead}-17.npz")),
    ];
    for p in &stale {
        std::fs::write(p, "partial").unwrap();
    }
    let live = d.join(format!(".data.tmp-{}-1.npz", std::process::id()));
    std::fs::write(&live, "partial").unwrap();
    let ok = import(&out, &csv, false);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    for p in &stale {
        assert!(!p.exists(), "{} was left", p.display());
    }
    assert!(live.exists());
    // A failed import (no data line) leaves no temporary either.
    let empty = d.join("empty.csv");
    std::fs::write(&empty, "q0,q1,qd0,qd1,tau0,tau1\n").unwrap();
    refused(&import(&d.join("e.npz"), &empty, false), &[]);
    let mut names: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut want = vec![
        "a.npz".to_string(),
        "b.npz".into(),
        "data.npz".into(),
        "empty.csv".into(),
        "log.csv".into(),
        live.file_name().unwrap().to_string_lossy().into_owned(),
    ];
    want.sort();
    assert_eq!(names, want);
}

/// Defect 19: inputs are called inputs, a missing `--out` parent is named as such, a
/// non-finite `--eps` names the option, baseline settings errors name the model kind.
#[test]
fn messages_name_the_right_thing() {
    let d = tmp("messages");
    // `train --data <dir>`: an input, not an "output".
    let e = refused(
        &delan(&["train", "--data", s(&d), "--out", s(&d.join("ck"))]),
        &["input", "is a directory"],
    );
    assert!(!e.contains("output"), "{e}");
    // Symlink loops on --data and --checkpoint; eval --checkpoint <file>.
    let (a, b) = (d.join("a"), d.join("b"));
    symlink(&b, &a).unwrap();
    symlink(&a, &b).unwrap();
    let e = refused(
        &delan(&["train", "--data", s(&a), "--out", s(&d.join("ck"))]),
        &["input", "symbolic link loop"],
    );
    assert!(!e.contains("output"), "{e}");
    let file = d.join("file");
    std::fs::write(&file, "x").unwrap();
    for ck in [&a, &file] {
        let e = refused(
            &delan(&["eval", "--checkpoint", s(ck), "--data", DATA]),
            &[],
        );
        assert!(!e.contains("output"), "{e}");
    }
    // A missing parent of --out: the parent named, not the hidden lock file.
    let missing = d.join("no/such/ck");
    let e = refused(
        &train(&missing, "1", false),
        &["parent directory", "does not exist"],
    );
    assert!(!e.contains(".ck.lock"), "{e}");
    // --eps inf: the option and the value, not "invalid type: null".
    let e = refused(
        &delan(&[
            "train",
            "--data",
            DATA,
            "--eps",
            "inf",
            "--out",
            s(&d.join("ck2")),
        ]),
        &["eps = inf", "finite"],
    );
    assert!(!e.contains("null"), "{e}");
    // A baseline kind's settings are the model kind's, not a prior's.
    let e = refused(
        &delan(&[
            "train",
            "--data",
            DATA,
            "--model",
            "gpr",
            "--model-config",
            r#"{"bogus": 1}"#,
            "--out",
            s(&d.join("ck3")),
        ]),
        &["gpr", "bogus"],
    );
    assert!(!e.contains("prior 'gpr'"), "{e}");
}
