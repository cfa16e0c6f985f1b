//! What the CLI test binaries share: running the `delan` binary, a fresh scratch directory,
//! and reading a command's JSON report.
#![allow(dead_code)] // each test binary uses its own subset
use serde_json::Value;
use std::path::PathBuf;
use std::process::{Command, Output};

/// The shipped character dataset.
pub const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");

/// Runs the `delan` binary of this build with `args`.
pub fn delan(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_delan"))
        .args(args)
        .output()
        .expect("runs")
}

/// An empty directory `delan-<suite>-<pid>-<name>` under the system temp dir (emptied if a
/// previous run left it).
pub fn scratch(suite: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("delan-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The command succeeded and printed one JSON object on stdout: that object.
pub fn json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}
