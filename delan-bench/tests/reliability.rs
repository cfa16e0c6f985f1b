//! The CLI defects of issue 11 (items 6-11): refused before any work, with a message that
//! names the option, file, case or field, and nothing written.
mod common;
use common::{delan, DATA};

use std::path::{Path, PathBuf};
use std::process::Output;

fn tmp(name: &str) -> PathBuf {
    common::scratch("rel", name)
}

/// Fails (not 0, not a signal) and says every `want`.
fn refused(out: &Output, want: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.code().is_some_and(|c| c != 0),
        "exit {:?}: {err}",
        out.status
    );
    for w in want {
        assert!(err.contains(w), "'{w}' not in: {err}");
    }
}

fn online(extra: &[&str]) -> Output {
    let mut args = vec!["online", "--data", DATA];
    args.extend(extra);
    delan(&args)
}

#[test]
fn online_options_are_validated_before_anything_runs() {
    let cases: [(&[&str], &[&str]); 9] = [
        (&["--lr", "nan"], &["learning rate", "NaN"]),
        (&["--lr=-1"], &["learning rate", "-1"]),
        (&["--weight-decay=-1"], &["weight decay", "-1"]),
        (&["--iterations", "0"], &["iterations must be at least 1"]),
        (&["--model", "pd", "--iterations", "0"], &["iterations"]),
        (&["--test", "a,b,c,d,g,h"], &["'a'", "training and a test"]),
        (
            &["--trajectories", "cosine", "--test", "cos_0@1e9"],
            &["velocity scale", "cos_0@1e9", "[0.01, 10]"],
        ),
        (&["--duration", "1e9"], &["limit of 2 GiB", "at most"]),
        (&["--width", "0"], &["at least 1"]),
    ];
    for (args, want) in cases {
        let t = std::time::Instant::now();
        let out = online(args);
        refused(&out, want);
        // Refused up front, not after a run (a run takes seconds at least).
        assert!(
            t.elapsed().as_secs_f64() < 5.0,
            "{args:?} took {:?}",
            t.elapsed()
        );
    }
}

#[test]
fn online_record_refuses_existing_files_and_the_dataset() {
    let d = tmp("record");
    let rec = d.join("run.mcap");
    std::fs::write(&rec, "precious").unwrap();
    let short = [
        "--model",
        "pd",
        "--train",
        "a",
        "--test",
        "e",
        "--duration",
        "0.5",
        "--record",
    ];
    let mut args: Vec<&str> = short.to_vec();
    args.push(rec.to_str().unwrap());
    refused(&online(&args), &["already exists", "--force"]);
    assert_eq!(std::fs::read_to_string(&rec).unwrap(), "precious");
    // The dataset itself is never overwritten, --force or not.
    let mut args: Vec<&str> = short.to_vec();
    args.extend([DATA, "--force"]);
    refused(&online(&args), &["would overwrite the character dataset"]);
    // With --force the old file is replaced by a complete recording, and nothing else is
    // left in the directory.
    let mut args: Vec<&str> = short.to_vec();
    args.extend([rec.to_str().unwrap(), "--force"]);
    let out = online(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = delan_control::mcap_log::read_recording(&rec).unwrap();
    assert_eq!(r.recovery, None);
    assert_eq!(r.trajectories.len(), 3);
    let names: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["run.mcap"]);
}

#[test]
fn threads_are_bounded_by_the_cpus() {
    let cpus = std::thread::available_parallelism().unwrap().get();
    let too_many = (4 * cpus + 1).to_string();
    for n in ["100000", too_many.as_str(), "0"] {
        let out = delan(&["--threads", n, "reproduce", "--list"]);
        refused(&out, &["--threads", &format!("4x the {cpus} logical CPUs")]);
    }
    let ok = (4 * cpus).to_string();
    assert!(delan(&["--threads", &ok, "reproduce", "--list"])
        .status
        .success());
}

/// `delan args` with RAYON_NUM_THREADS set to `threads`.
fn delan_with_rayon_threads(threads: &str, args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_delan"))
        .args(args)
        .env("RAYON_NUM_THREADS", threads)
        .output()
        .expect("runs")
}

/// RAYON_NUM_THREADS and `reproduce --jobs` have --threads' bound (before, 2000 kernel
/// threads or 100,000 parallel runs were started as asked).
#[test]
fn rayon_num_threads_and_jobs_are_bounded_like_threads() {
    let cpus = std::thread::available_parallelism().unwrap().get();
    let bound = format!("4x the {cpus} logical CPUs");
    let too_many = (4 * cpus + 1).to_string();
    let most = (4 * cpus).to_string();
    for n in ["2000", too_many.as_str(), "0", "two"] {
        let out = delan_with_rayon_threads(n, &["priors"]);
        refused(&out, &[&format!("RAYON_NUM_THREADS '{n}'"), &bound]);
    }
    // Before any work: a training is refused at once, and writes nothing.
    let out_dir = tmp("rayon").join("ck");
    let o = out_dir.to_str().unwrap();
    let t = std::time::Instant::now();
    let args = ["train", "--data", DATA, "--out", o, "--epochs", "1"];
    refused(
        &delan_with_rayon_threads("2000", &args),
        &["RAYON_NUM_THREADS"],
    );
    assert!(t.elapsed().as_secs_f64() < 5.0, "{:?}", t.elapsed());
    assert!(!out_dir.exists());
    for n in [most.as_str(), "1", ""] {
        let out = delan_with_rayon_threads(n, &["priors"]);
        assert!(
            out.status.success(),
            "RAYON_NUM_THREADS={n}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    for n in ["100000", too_many.as_str(), "0"] {
        refused(
            &delan(&["reproduce", "--jobs", n, "--list"]),
            &["--jobs", &bound],
        );
    }
    assert!(delan(&["reproduce", "--jobs", &most, "--list"])
        .status
        .success());
}

#[test]
fn dynamics_errors_name_the_case_and_the_field() {
    let d = tmp("dynamics");
    let input = d.join("cases.json");
    std::fs::write(
        &input,
        r#"{"cases": [{"q":[0,0],"v":[0,0],"a":[0,0],"tau_in":[0,0]},
                      {"q":[0,0],"v":[0,0],"a":[0,"x"],"tau_in":[0,0]}]}"#,
    )
    .unwrap();
    let i = input.to_str().unwrap();
    refused(
        &delan(&["dynamics", "--robot", "two-link", "--input", i]),
        &[
            "cases.json",
            "case 1: `a`[1] is a string, expected a number",
        ],
    );
    std::fs::write(&input, r#"[{"q":[0,0],"v":[0,0],"a":[0,0]}]"#).unwrap();
    refused(
        &delan(&["dynamics", "--robot", "two-link", "--input", i]),
        &["case 0: missing field `tau_in`"],
    );
    std::fs::write(&input, r#"[{"q":[0],"v":[0,0],"a":[0,0],"tau_in":[0,0]}]"#).unwrap();
    refused(
        &delan(&["dynamics", "--robot", "two-link", "--input", i]),
        &["case 0: `q` has 1 entries"],
    );
    // A URDF nested 30,000 deep: an error, not a stack overflow.
    std::fs::write(&input, "[]").unwrap();
    let urdf = d.join("deep.urdf");
    std::fs::write(
        &urdf,
        format!(
            "<robot name='r'>{}{}</robot>",
            "<x>".repeat(30_000),
            "</x>".repeat(30_000)
        ),
    )
    .unwrap();
    refused(
        &delan(&["dynamics", "--urdf", urdf.to_str().unwrap(), "--input", i]),
        &["30001 deep", "limit of 100"],
    );
}

#[cfg(unix)]
#[test]
fn a_symlink_loop_is_reported_as_such() {
    let d = tmp("loop");
    let a = d.join("a.npz");
    std::os::unix::fs::symlink(d.join("b.npz"), &a).unwrap();
    std::os::unix::fs::symlink(&a, d.join("b.npz")).unwrap();
    let out_dir = d.join("ck");
    refused(
        &delan(&[
            "train",
            "--data",
            a.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ]),
        &["a.npz", "symbolic link loop"],
    );
    refused(
        &delan(&[
            "dynamics",
            "--robot",
            "two-link",
            "--input",
            a.to_str().unwrap(),
        ]),
        &["symbolic link loop"],
    );
}

#[test]
fn plot_only_on_an_empty_directory_is_an_error_and_needs_no_data() {
    let d = tmp("plot");
    let missing = Path::new("/nonexistent/data.npz");
    let out = delan(&[
        "reproduce",
        "--plot-only",
        "--out",
        d.to_str().unwrap(),
        "--data",
        missing.to_str().unwrap(),
    ]);
    refused(&out, &["--plot-only", "holds no experiment results"]);
    assert!(
        std::fs::read_dir(&d).unwrap().next().is_none(),
        "wrote into {d:?}"
    );
}

#[test]
fn training_on_a_recording_cut_short_warns_how_much_was_recovered() {
    let d = tmp("cut");
    let rec = d.join("run.mcap");
    let out = online(&[
        "--model",
        "pd",
        "--train",
        "a",
        "--test",
        "e,q",
        "--duration",
        "20",
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&rec).unwrap();
    let cut = d.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let ck = d.join("ck");
    let out = delan(&[
        "train",
        "--data",
        cut.to_str().unwrap(),
        "--test",
        "a#0",
        "--epochs",
        "1",
        "--width",
        "8",
        "--out",
        ck.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("warning") && err.contains("cut short") && err.contains("complete chunks"),
        "{err}"
    );
}

/// Item 2: a second training into a locked `--out` is refused naming the holder, and the
/// directory is left alone.
#[test]
fn a_locked_out_directory_is_refused_naming_the_holder() {
    let d = tmp("locked");
    let out = d.join("ck");
    let lock = delan_core::io::artifact::ArtifactLock::acquire(&out).unwrap();
    let args = [
        "train", "--data", DATA, "--width", "4", "--depth", "1", "--epochs", "1", "--out",
    ];
    let mut a = args.to_vec();
    a.push(out.to_str().unwrap());
    let me = std::process::id().to_string();
    refused(&delan(&a), &["locked", &me]);
    assert!(!out.exists());
    drop(lock);
    let ok = delan(&a);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(out.join("config.json").is_file());
}

/// Item 3: `--out` is checked before any work: a file in its place fails at once (100,000
/// epochs would take minutes), and the file is untouched.
#[test]
fn out_is_checked_before_training() {
    let d = tmp("out-file");
    let out = d.join("ck");
    std::fs::write(&out, b"not a directory").unwrap();
    let t = std::time::Instant::now();
    refused(
        &delan(&[
            "train",
            "--data",
            DATA,
            "--epochs",
            "100000",
            "--out",
            out.to_str().unwrap(),
        ]),
        &[out.to_str().unwrap()],
    );
    assert!(t.elapsed().as_secs() < 60, "{:?}", t.elapsed());
    assert_eq!(std::fs::read(&out).unwrap(), b"not a directory");
}

/// Item 11: eval's text output describes the checkpoint it evaluated, not a training that
/// did not happen.
#[test]
fn eval_text_output_reports_no_phantom_training() {
    let d = tmp("eval-text");
    let ck = d.join("ck");
    let t = delan(&[
        "train",
        "--data",
        DATA,
        "--width",
        "4",
        "--depth",
        "1",
        "--epochs",
        "2",
        "--out",
        ck.to_str().unwrap(),
    ]);
    assert!(t.status.success(), "{}", String::from_utf8_lossy(&t.stderr));
    let e = delan(&["eval", "--checkpoint", ck.to_str().unwrap(), "--data", DATA]);
    let text = String::from_utf8_lossy(&e.stdout);
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    assert!(
        !text.contains("null") && !text.contains("0 samples/s") && text.contains("torque"),
        "{text}"
    );
}

/// Defect 17 of issue 32: a run whose every training attempt fails (a learning rate that
/// makes every loss non-finite) still prints its report, and then exits non-zero saying
/// why; the same run at a sane rate exits 0.
#[test]
fn online_fails_when_no_training_attempt_succeeded() {
    let base = [
        "--iterations",
        "1",
        "--train",
        "a,b",
        "--test",
        "c",
        "--epochs",
        "2",
        "--json",
    ];
    let mut args = base.to_vec();
    args.extend(["--lr", "1e30"]);
    let out = online(&args);
    refused(
        &out,
        &["every training attempt failed", "no model swapped in"],
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("the report");
    assert_eq!(report["model_swaps"], 0);
    assert!(!report["trainer_failures"].as_array().unwrap().is_empty());
    let ok = online(&base);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
}
