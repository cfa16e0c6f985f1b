//! `delan benchmark`: a prior's scorecard. Each `--prior` is a row beside the profile's
//! reference rows (the FF-NN, the shipped priors, GPR), on a fixed task suite: data
//! efficiency on the 2-dof characters, Panda cosines, the WAM with friction, inertia error
//! and sensor noise, extrapolation to faster cosines, physical consistency and cost.
//!
//! Fairness is structural. Every network row gets the same learning-rate grid and tuning
//! seeds, scored on the task's validation trajectories only: the tuner's input is a
//! [`FitData`], which holds training and validation trajectories and refuses a test one, and
//! the scored sets are a separate [`data::TestData`] built apart. Scores are geometric
//! means over seeds with paired-bootstrap 95 % intervals; a row beats another where the
//! whole interval of their per-seed ratio lies below 1, and rows that do not separate share
//! a rank.
//!
//! ```no_run
//! // The shipped `delan benchmark --prior friction --profile bench-quick --out DIR`, from a
//! // crate of one's own: register the prior in the catalog, then run the command line.
//! let catalog = delan_control::Catalog::builtin();
//! delan_bench::main_with(catalog)?;
//! # Ok::<(), anyhow::Error>(())
//! ```
pub mod data;
mod export;
mod item;
mod num;
mod online;
pub mod profile;
pub mod rows;
mod score;
mod scorecard;
pub mod tasks;

pub use data::FitData;
pub use profile::BenchProfile;

use crate::reproduce::shard::{self, Identity, Mode, Runs, ShardSpec};
use anyhow::{bail, Context, Result};
use clap::Args;
use delan_control::Catalog;
use delan_core::io::preflight::OutputDir;
use delan_core::TrajectoryDataset;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use rows::Row;
use std::path::PathBuf;
use std::time::Instant;
use tasks::{run_item, Env, ItemResult, Task};

/// Flags of `delan benchmark`.
// clap prints these doc comments as --help, where <..> and [..] are placeholders and
// options, not HTML or links.
#[allow(
    rustdoc::invalid_html_tags,
    rustdoc::broken_intra_doc_links,
    rustdoc::private_intra_doc_links
)]
#[derive(Args, Debug)]
pub struct BenchmarkArgs {
    /// A prior under test, one row each (a registry name; repeat the flag for more rows).
    #[arg(long = "prior", value_name = "NAME")]
    pub priors: Vec<String>,
    /// Settings of the `--prior` at the same position, a JSON object merged over the
    /// prior's defaults (and the robot's mass-matrix settings); none, or one per --prior.
    #[arg(long = "prior-config", value_name = "JSON")]
    pub prior_configs: Vec<String>,
    /// bench-quick (minutes on 2 cores), bench-full (the published scorecard), bench-test
    /// (seconds, for CI): delan-bench/profiles/<name>.toml; or a file of your own (.toml).
    #[arg(long, default_value = "bench-quick")]
    pub profile: String,
    /// Output directory: SCORECARD.md, scorecard.json, scorecard.png (and runs/ when
    /// sharded); with --export-data, the data files.
    #[arg(long)]
    pub out: PathBuf,
    /// The character dataset.
    #[arg(long, default_value = "data/character_data.npz")]
    pub data: PathBuf,
    /// Items (row x task) run in parallel, each single-threaded (default: the cores).
    #[arg(long, value_parser = crate::parse_thread_count)]
    pub jobs: Option<usize>,
    /// Run only the i-th of n disjoint slices of the items and store them under
    /// --out/runs/ (then --merge).
    #[arg(long, value_name = "I/N", conflicts_with = "merge")]
    pub shard: Option<ShardSpec>,
    /// Combine the items `--shard i/n` stored in these directories and write the
    /// scorecard to --out; runs nothing. Give the same --prior flags as the shards.
    #[arg(long, value_name = "DIR", num_args = 1..)]
    pub merge: Option<Vec<PathBuf>>,
    /// Run nothing: write each cosine task's trajectories into --out as <task>.npz
    /// (validation, training, then test trajectories at scale 1), <task>-scales.npz (the
    /// test trajectories at the other scales) and <task>.json (the labels of each set and
    /// the `delan train` flags of the task's split), for other code to train on the same data.
    #[arg(long, conflicts_with_all = ["merge", "shard", "priors"])]
    pub export_data: bool,
}

/// The experiment name the items are stored under.
const STORE: &str = "benchmark";

/// One item: a row on a task. Its `Debug` text names it in the store, so a stored result
/// is only reused for the same row (settings included) and task.
#[derive(Debug)]
struct Item {
    row: Row,
    task: Task,
}

/// Runs `delan benchmark`.
pub fn run(args: BenchmarkArgs, catalog: &Catalog) -> Result<()> {
    let t0 = Instant::now();
    let loaded = BenchProfile::load(&args.profile)?;
    let p = &loaded.profile;
    p.check_names(catalog)
        .with_context(|| loaded.origin.clone())?;
    if args.export_data {
        for f in export::export(&loaded, catalog, &args.out)? {
            println!("{}", f.display());
        }
        return Ok(());
    }
    let rows = rows_of(&args, p, catalog)?;
    let out = OutputDir::open(&args.out)?;
    let tasks = Task::all(p);
    let items: Vec<Item> = tasks
        .iter()
        .flat_map(|t| {
            rows.iter().filter(|r| !t.skips(p, &r.name)).map(|r| Item {
                row: r.clone(),
                task: t.clone(),
            })
        })
        .collect();
    let characters = if args.merge.is_none() && !p.characters.sizes.is_empty() {
        Some(
            TrajectoryDataset::load_npz(&args.data)
                .with_context(|| format!("loading {}", args.data.display()))?,
        )
    } else {
        None
    };
    let identity = Identity {
        profile_sha256: loaded.sha256.clone(),
        seeds: p.seeds,
    };
    let mode = match (&args.shard, &args.merge) {
        (Some(s), _) => Mode::Shard(*s),
        (None, Some(dirs)) => {
            shard::check_manifests(dirs, &identity)?;
            Mode::Merge(Runs::gather(dirs)?)
        }
        (None, None) => Mode::Whole,
    };
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .stack_size(64 << 20)
        .build()?;
    let env = Env {
        profile: p,
        catalog,
        characters: characters.as_ref(),
        data_path: &args.data,
    };
    let runs = Runs::new(mode.clone(), out.path(), identity);
    runs.begin(STORE);
    let result = runs.map(
        &items,
        |todo: &[&Item], done: shard::Done<'_, ItemResult>| {
            let bar = ProgressBar::new(todo.len() as u64);
            bar.set_style(
                ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {msg}")
                    .expect("template")
                    .progress_chars("=> "),
            );
            bar.tick();
            let out = pool.install(|| {
                todo.par_iter()
                    .enumerate()
                    .map(|(j, it)| {
                        let t = Instant::now();
                        let r = run_item(&env, &it.row, &it.task).with_context(|| {
                            format!("row {} on task {}", it.row.name, it.task.name())
                        })?;
                        let s = t.elapsed().as_secs_f64();
                        done(j, &r, s)?;
                        bar.inc(1);
                        bar.set_message(format!("{} on {}", it.row.name, it.task.name()));
                        Ok((r, s))
                    })
                    .collect::<Result<Vec<_>>>()
            });
            bar.finish_and_clear();
            out
        },
    );
    let (incomplete, tally) = runs.end();
    if let Mode::Shard(spec) = mode {
        crate::reproduce::write_json(
            &out.path().join(shard::MANIFEST_FILE),
            &shard::Manifest {
                index: spec.index,
                count: spec.count,
                profile: p.name.clone(),
                profile_sha256: loaded.sha256.clone(),
                seeds: p.seeds,
                wall_seconds: t0.elapsed().as_secs_f64(),
                experiments: [(STORE.to_string(), (tally.computed, tally.loaded))].into(),
            },
        )?;
        if incomplete.is_some() {
            eprintln!(
                "shard {}/{} done in {:.0} s: {} items computed; combine all {} with --merge",
                spec.index,
                spec.count,
                t0.elapsed().as_secs_f64(),
                tally.computed,
                spec.count
            );
            return Ok(());
        }
    }
    let results = result?;
    let info = scorecard::Info {
        profile: loaded.profile.clone(),
        profile_origin: loaded.origin.clone(),
        profile_sha256: loaded.sha256.clone(),
        commit: scorecard::commit(),
        machine: scorecard::machine(),
        jobs,
        wall_seconds: t0.elapsed().as_secs_f64(),
        item_seconds: tally.item_seconds,
        shards: match &args.merge {
            Some(d) => d.len(),
            None => 1,
        },
    };
    let path = scorecard::write(out.path(), &info, &rows, &tasks, &results)?;
    eprintln!(
        "scorecard: {} ({:.0} s)",
        path.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The priors under test, then the reference rows; a name twice is refused.
fn rows_of(args: &BenchmarkArgs, p: &BenchProfile, catalog: &Catalog) -> Result<Vec<Row>> {
    if !args.prior_configs.is_empty() && args.prior_configs.len() != args.priors.len() {
        bail!(
            "--prior-config: {} given for {} --prior; give none, or one per --prior in the \
             same order",
            args.prior_configs.len(),
            args.priors.len()
        );
    }
    let mut rows = Vec::new();
    for (i, name) in args.priors.iter().enumerate() {
        let config = args
            .prior_configs
            .get(i)
            .map(|t| {
                serde_json::from_str::<serde_json::Value>(t)
                    .with_context(|| format!("--prior-config for {name}: not JSON"))
            })
            .transpose()?;
        if config.as_ref().is_some_and(|c| !c.is_object()) {
            bail!("--prior-config for {name}: a JSON object of the prior's settings");
        }
        rows.push(Row::prior(catalog, name, config)?);
    }
    for name in &p.references {
        rows.push(Row::reference(catalog, name)?);
    }
    for (i, r) in rows.iter().enumerate() {
        if rows[..i].iter().any(|o| o.name == r.name) {
            bail!(
                "row '{}' twice: it is {} (a prior under test needs a name of its own: \
                 register it under another name)",
                r.name,
                if r.reference {
                    "a reference row of the profile"
                } else {
                    "given twice"
                }
            );
        }
    }
    Ok(rows)
}
