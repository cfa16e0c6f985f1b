//! `delan import`: CSV logs of a robot into a training dataset (.npz), one trajectory per
//! file, with the rate found and missing velocities/accelerations estimated (delan-core's
//! `dataset::import_csv`; this only parses flags and prints).
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use delan_core::dataset::csv::{ColumnMap, CsvOptions, Delimiter};
use delan_core::dataset::estimate::{EstimateOptions, EstimateReport, RateSpec, DEFAULT_ORDER};
use delan_core::dataset::import_csv;
use delan_core::io::preflight::{lock_output_target, TargetKind};
use serde_json::json;
use std::path::{Path, PathBuf};

/// Input formats of `delan import`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ImportFormat {
    Csv,
}

// clap prints these doc comments as --help, where <..> and [..] are placeholders and
// options, not HTML or links.
#[allow(
    rustdoc::invalid_html_tags,
    rustdoc::broken_intra_doc_links,
    rustdoc::private_intra_doc_links
)]
#[derive(Args, Debug)]
pub struct ImportArgs {
    /// Input format.
    #[arg(long, value_enum, default_value = "csv")]
    pub format: ImportFormat,
    /// Column ranges, zero-based and half-open: q=A:B,tau=C:D[,qd=..][,qdd=..][,t=COL].
    /// Missing qd and qdd are estimated.
    #[arg(long)]
    pub columns: String,
    /// The first line of each file names the columns.
    #[arg(long)]
    pub header: bool,
    /// Column separator: auto, ',', space (any run of blanks) or tab.
    #[arg(long, default_value = "auto")]
    pub delimiter: String,
    /// Sample rate in Hz, or auto: from the t column, else inferred from q and qd.
    #[arg(long, default_value = "auto")]
    pub rate: String,
    /// Savitzky-Golay window in samples (odd), or auto: 0.1 s at the rate.
    #[arg(long, default_value = "auto")]
    pub sg_window: String,
    /// Savitzky-Golay polynomial degree.
    #[arg(long, default_value_t = DEFAULT_ORDER)]
    pub sg_order: usize,
    /// What a missing qdd is differentiated from: q (second derivative) or qd (first
    /// derivative of the logged velocities).
    #[arg(long, default_value = "q")]
    pub qdd_from: String,
    /// Output dataset (.npz).
    #[arg(long)]
    pub out: PathBuf,
    /// Deflate the members (as np.savez_compressed); default stored (as np.savez).
    #[arg(long)]
    pub compress: bool,
    /// Replace an existing --out.
    #[arg(long)]
    pub force: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// CSV logs, one trajectory each, labelled by file stem.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
}

fn report_json(r: &EstimateReport) -> serde_json::Value {
    serde_json::to_value(r).expect("reports serialise")
}

pub fn run(args: ImportArgs) -> Result<()> {
    let ImportFormat::Csv = args.format;
    let columns: ColumnMap = args.columns.parse()?;
    let delimiter: Delimiter = args.delimiter.parse()?;
    let rate: RateSpec = args.rate.parse()?;
    let window = match args.sg_window.as_str() {
        "auto" => None,
        w => Some(
            w.parse::<usize>()
                .ok()
                .with_context(|| format!("--sg-window '{w}' must be 'auto' or a sample count"))?,
        ),
    };
    let estimate = EstimateOptions {
        rate,
        window,
        order: args.sg_order,
        qdd_from: args.qdd_from.parse()?,
    };
    // The shared output check (a regular file or nothing, never a link, a device or one of
    // the inputs; --force to replace) and the lock, before any file is read.
    let inputs: Vec<&Path> = args.files.iter().map(PathBuf::as_path).collect();
    let _lock = lock_output_target(&args.out, args.force, TargetKind::File, &inputs)?;
    let csv = CsvOptions {
        columns,
        header: args.header,
        delimiter,
    };
    let (dataset, reports) = import_csv(&args.files, &csv, &estimate)?;
    dataset
        .save_npz(&args.out, args.compress)
        .with_context(|| format!("writing {}", args.out.display()))?;
    for r in &reports {
        for w in &r.warnings {
            eprintln!("warning: trajectory '{}': {w}", r.label);
        }
    }
    if args.json {
        let out = json!({
            "out": args.out,
            "n_dof": dataset.n_dof,
            "trajectories": reports.iter().map(report_json).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string(&out)?);
    } else {
        for r in &reports {
            let source = |s| {
                serde_json::to_value(s)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default()
            };
            println!(
                "{}: {} samples at {} ({}), qd {}, qdd {}, qd consistency {}",
                r.label,
                r.samples,
                r.rate_hz
                    .map_or("unknown rate".into(), |h| format!("{h:.4} Hz")),
                r.rate_source.map(source).unwrap_or_default(),
                source(r.qd_source),
                source(r.qdd_source),
                r.qd_consistency
                    .map_or("n/a".into(), |c| format!("R^2 {c:.4}")),
            );
        }
        println!(
            "wrote {} trajectories of {} joints to {}",
            reports.len(),
            dataset.n_dof,
            args.out.display()
        );
    }
    Ok(())
}
