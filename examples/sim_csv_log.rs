//! Writes a robot log as CSV files the way a real arm's logger would, from delan-sim: one
//! file per run with a header and columns t, q0.., qd0.., tau0.. (no accelerations), and
//! `truth.npz` beside them holding the same runs with the plant's true qdd, to compare what
//! `delan import` estimates against.
//!
//! cargo run --release --example sim_csv_log -- OUT_DIR [robot] [rate_hz] [seconds] [runs]
//!     [q_std] [qd_std] [seed]
//! Defaults: two-link 250 4 6 1e-4 1e-2 0.
#[allow(dead_code)]
#[path = "../tests/common/simlog.rs"]
mod simlog;

use delan_core::dataset::{Trajectory, TrajectoryDataset};
use std::fmt::Write as _;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(out) = args.first().map(PathBuf::from) else {
        return Err(
            "usage: sim_csv_log OUT_DIR [robot] [rate_hz] [seconds] [runs] [q_std] [qd_std] [seed]"
                .into(),
        );
    };
    let arg = |i: usize, default: &str| args.get(i).cloned().unwrap_or_else(|| default.into());
    let robot: &'static str = Box::leak(arg(1, "two-link").into_boxed_str());
    let rate: f64 = arg(2, "250").parse()?;
    let seconds: f64 = arg(3, "4").parse()?;
    let runs: usize = arg(4, "6").parse()?;
    let q_std: f64 = arg(5, "1e-4").parse()?;
    let qd_std: f64 = arg(6, "1e-2").parse()?;
    let seed: u64 = arg(7, "0").parse()?;
    std::fs::create_dir_all(&out)?;
    let mut truth = Vec::new();
    for k in 0..runs {
        let log = simlog::simulate(&simlog::LogSpec {
            robot,
            rate_hz: rate,
            seconds,
            seed: seed * 1000 + k as u64,
            q_std,
            qd_std,
        });
        let n = log.n_dof;
        let mut csv = String::from("t");
        for name in ["q", "qd", "tau"] {
            for j in 0..n {
                write!(csv, ",{name}{j}")?;
            }
        }
        csv.push('\n');
        for i in 0..log.t.len() {
            write!(csv, "{}", log.t[i])?;
            for v in [&log.q, &log.qd, &log.tau] {
                for j in 0..n {
                    // Rust's shortest round-trip form: the CSV holds the exact doubles.
                    write!(csv, ",{}", v[i * n + j])?;
                }
            }
            csv.push('\n');
        }
        let label = format!("run_{k}");
        std::fs::write(out.join(format!("{label}.csv")), csv)?;
        truth.push(Trajectory {
            label,
            n_dof: n,
            t: Some(log.t),
            q: log.q,
            qd: log.qd,
            qdd: log.qdd_true,
            tau: log.tau,
            truth: None,
        });
    }
    TrajectoryDataset::new(truth)?.save_npz(out.join("truth.npz"), false)?;
    println!(
        "wrote {runs} CSV logs and truth.npz ({robot}, {rate} Hz, {seconds} s, noise q {q_std} qd {qd_std}) to {}",
        out.display()
    );
    Ok(())
}
