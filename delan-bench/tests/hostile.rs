//! The hostile-input corpus (`tests/hostile/`, issue 32): every case of
//! `tests/hostile/cases.toml` runs one `delan` command on one hostile file (or with one
//! hostile number) and must end with the exit code and the stderr fragment the case names:
//! an error that says what is wrong, never a panic, an abort or a hang. Every file of the
//! corpus belongs to exactly one case, so a file cannot be dropped from the replay unseen.
mod common;

use serde::Deserialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const CORPUS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/hostile");
const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../delan-sim/robots/two_link_arm.urdf"
);

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Cases {
    case: Vec<Case>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    file: Option<String>,
    args: Vec<String>,
    #[serde(default = "refused")]
    exit: i32,
    error: String,
    #[serde(default)]
    env: BTreeMap<String, String>,
}

/// How long a case may run before it counts as a hang and is killed (each takes
/// milliseconds; a run that a hostile number set going would take hours).
const LIMIT: Duration = Duration::from_secs(60);

/// `cmd`'s output, or `None` when it ran past [`LIMIT`] (it is killed then).
fn run_bounded(cmd: &mut Command) -> Option<std::process::Output> {
    // From the repository root, as a user runs it (defaults such as the character data
    // are paths relative to it).
    let mut child = cmd
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .env_remove("RUST_BACKTRACE")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("runs");
    let start = Instant::now();
    loop {
        if child.try_wait().expect("waits").is_some() {
            return Some(child.wait_with_output().expect("output"));
        }
        if start.elapsed() > LIMIT {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn refused() -> i32 {
    1
}

/// The corpus's files (relative paths), the generator, the cases and the README aside.
fn corpus_files(dir: &Path, root: &Path, out: &mut BTreeSet<String>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            corpus_files(&p, root, out);
        } else {
            let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
            if !matches!(rel.as_str(), "cases.toml" | "make.py" | "README.md") {
                out.insert(rel);
            }
        }
    }
}

#[test]
fn every_hostile_input_gets_its_stated_error() {
    let root = PathBuf::from(CORPUS);
    let cases: Cases = toml::from_str(&std::fs::read_to_string(root.join("cases.toml")).unwrap())
        .expect("cases.toml reads");
    let mut files = BTreeSet::new();
    corpus_files(&root, &root, &mut files);
    let named: Vec<&str> = cases
        .case
        .iter()
        .filter_map(|c| c.file.as_deref())
        .collect();
    let named_set: BTreeSet<String> = named.iter().map(|s| s.to_string()).collect();
    assert_eq!(
        named.len(),
        named_set.len(),
        "a file belongs to one case only"
    );
    let orphans: Vec<_> = files.difference(&named_set).collect();
    assert!(
        orphans.is_empty(),
        "corpus files without a case: {orphans:?}"
    );
    let missing: Vec<_> = named_set.difference(&files).collect();
    assert!(missing.is_empty(), "cases naming no file: {missing:?}");

    // DELAN_HOSTILE_BIN replays the corpus against another build (an older one, to see
    // which cases it failed); by default the binary of this build.
    let bin = std::env::var_os("DELAN_HOSTILE_BIN")
        .map_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_delan")), PathBuf::from);
    let dir = common::scratch("hostile", "run");
    // The checkpoint the eval cases read, and a valid dynamics case file.
    let ckpt = dir.join("ckpt");
    let ck = ckpt.to_str().unwrap();
    let trained = common::delan(&[
        "train",
        "--data",
        common::DATA,
        "--epochs",
        "1",
        "--width",
        "4",
        "--out",
        ck,
    ]);
    assert!(
        trained.status.success(),
        "{}",
        String::from_utf8_lossy(&trained.stderr)
    );
    let ok_cases = dir.join("cases.json");
    std::fs::write(
        &ok_cases,
        r#"{"cases":[{"q":[0.1,0.2],"v":[0,0],"a":[0,0],"tau_in":[0,0]}]}"#,
    )
    .unwrap();

    let mut failures = Vec::new();
    for (i, c) in cases.case.iter().enumerate() {
        let file = c.file.as_ref().map(|f| root.join(f));
        let out = dir.join(format!("out{i}"));
        let args: Vec<String> = c
            .args
            .iter()
            .map(|a| {
                a.replace(
                    "{file}",
                    file.as_deref().map_or("", |f| f.to_str().unwrap()),
                )
                .replace("{ckpt}", ck)
                .replace("{out}", out.to_str().unwrap())
                .replace("{cases}", ok_cases.to_str().unwrap())
                .replace("{data}", common::DATA)
                .replace("{urdf}", URDF)
            })
            .collect();
        let start = Instant::now();
        let o = run_bounded(Command::new(&bin).args(&args).envs(&c.env));
        let took = start.elapsed();
        let Some(o) = o else {
            failures.push(format!(
                "{}: still running after {LIMIT:?}, killed",
                args.join(" ")
            ));
            continue;
        };
        let stderr = String::from_utf8_lossy(&o.stderr);
        let what = c.file.clone().unwrap_or_else(|| args.join(" "));
        // The expected fragment may name the case's own paths.
        let want = c
            .error
            .replace(
                "{file}",
                file.as_deref().map_or("", |f| f.to_str().unwrap()),
            )
            .replace("{out}", out.to_str().unwrap());
        if o.status.code() != Some(c.exit) || !stderr.contains(&want) {
            failures.push(format!(
                "{what}: exit {:?} (want {}), stderr:\n{stderr}\n(want it to contain {:?})",
                o.status.code(),
                c.exit,
                want
            ));
        }
        // Refused before any work: a hostile input must not start the run it describes.
        if took > Duration::from_secs(10) {
            failures.push(format!(
                "{what}: took {took:?}, refused before any work should be quick"
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases:\n{}",
        failures.len(),
        cases.case.len(),
        failures.join("\n")
    );
}
