//! `delan reproduce`: the thesis' experiments (chapter 4) end to end on the simulated robots.
//!
//! Each experiment runs its models, writes `<out>/<name>.json`, then draws (feature `figures`)
//! `<out>/<name>.png` from that JSON (never from the in-memory results, so a figure always
//! shows what the file says), and contributes claims to `<out>/REPORT.md`: the thesis'
//! qualitative statements, each checked as a number and marked held or not held.
use anyhow::{bail, Context, Result};
use clap::Args;
use delan_control::Catalog;
use delan_core::io::preflight::OutputDir;
use delan_core::TrajectoryDataset;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

mod baselines;
pub(crate) mod common;
mod components;
mod forward_rollout;
mod friction;
mod friction_prior;
mod long_term;
mod mpc;
mod noise;
mod offline;
mod online;
mod payload;
/// Figures drawn with plotters.
pub mod plot;
mod profile;
mod report;
mod row;
mod seeding;
/// `--shard i/n` and `--merge DIR...`: the runs split over machines.
pub mod shard;
mod splits;
/// Quantiles and rank correlation.
pub mod stats;
mod task_space;
mod tune;

pub(crate) use profile::{profile_text, sha256_hex};
pub use profile::{Criteria, LoadedProfile, Profile, CHANGELOG, MAX_SEEDS, MAX_STEPS, PROFILES};
pub use report::Claim;

/// Flags of `delan reproduce`.
// clap prints these doc comments as --help, where <..> and [..] are placeholders and
// options, not HTML or links.
#[allow(
    rustdoc::invalid_html_tags,
    rustdoc::broken_intra_doc_links,
    rustdoc::private_intra_doc_links
)]
#[derive(Args, Debug)]
pub struct ReproduceArgs {
    /// quick (minutes on 2 cores), full (the thesis' settings), test (seconds, for CI): the
    /// files delan-bench/profiles/<name>.toml; or a profile file of your own (FILE.toml).
    /// Default: quick; with --plot-only, the profile the results were run with (as their
    /// *.run.json record it), and a --profile other than that is refused.
    #[arg(long)]
    pub profile: Option<String>,
    /// Run only these experiments (comma separated; see --list).
    #[arg(long, value_delimiter = ',')]
    pub only: Option<Vec<String>>,
    /// Runs (seeds) per configuration, overriding the profile's (the seeding experiment
    /// always uses its own, at least 20).
    #[arg(long)]
    pub seeds: Option<usize>,
    /// Output directory for the JSON, figures and REPORT.md.
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// The character dataset (not read with --plot-only).
    #[arg(long, default_value = "data/character_data.npz")]
    pub data: PathBuf,
    /// Independent runs executed in parallel (default: the machine's cores); at most 4x the
    /// logical CPUs, as --threads. Each run is single-threaded, so this is the number of
    /// cores used.
    #[arg(long, value_parser = crate::parse_thread_count)]
    pub jobs: Option<usize>,
    /// Redraw the figures and REPORT.md from the JSON already in --out; run nothing.
    #[arg(long)]
    pub plot_only: bool,
    /// List the experiments and exit.
    #[arg(long)]
    pub list: bool,
    /// Run only the i-th of n disjoint slices of the runs (1 <= i <= n) and store each
    /// run's result under --out/runs/; experiments that need other slices' runs stop there.
    /// One line per machine, then --merge (README: a Slurm job array).
    #[arg(long, value_name = "I/N", conflicts_with_all = ["merge", "plot_only"])]
    pub shard: Option<shard::ShardSpec>,
    /// Where the run store goes: each run's result as it finishes (DIR/runs/), the
    /// shard.json that lists them, and the task-space experiment's robot files. With
    /// --shard the default is --out; without, a run given --store stores its runs there
    /// (and resumes from them) as the one shard of one, and still writes its report. A store outside the repository keeps a published run's --out to its report,
    /// JSON and figures; tools/manifest.py lists the store's runs for the repository.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["merge", "plot_only"])]
    pub store: Option<PathBuf>,
    /// Combine the runs that `--shard i/n` stored in these directories (all n of them)
    /// and write the JSON, figures and REPORT.md to --out; computes no run.
    #[arg(long, value_name = "DIR", num_args = 1.., conflicts_with = "plot_only")]
    pub merge: Option<Vec<PathBuf>>,
    /// Instead of the experiments: choose each learned row's online learning rate on the
    /// robot's validation cosines (cos_2, cos_3; the profile's [tune] grid), write
    /// --out/tune-ROBOT.json and print the [tuned.ROBOT] table for the profile.
    #[arg(long, value_name = "ROBOT", conflicts_with_all = ["merge", "shard", "plot_only", "only"])]
    pub tune: Option<String>,
}

/// What every experiment needs.
pub struct Ctx {
    /// The priors, model kinds and robots `main` was given: every name an experiment
    /// resolves (a profile's `extra_priors`, a robot) goes through it.
    pub catalog: Catalog,
    pub profile: Profile,
    /// Where the profile came from and the SHA-256 of its text ([`LoadedProfile`]).
    pub profile_origin: String,
    pub profile_sha256: String,
    /// `--seeds` replaced the profile's seed count.
    pub seeds_overridden: bool,
    pub data_path: PathBuf,
    pub data: TrajectoryDataset,
    pub out: PathBuf,
    /// Where the run store and the task-space robot files go (`--store`, default `out`).
    pub store: PathBuf,
    pool: rayon::ThreadPool,
    pub jobs: usize,
    /// Where the runs of `par_map` come from: computed, a shard's slice, or merged.
    runs: shard::Runs,
    /// Per experiment run so far: runs computed and taken from a store.
    tallies: Mutex<BTreeMap<String, shard::Tally>>,
    /// The number of shards a `--merge` combines (1 otherwise).
    pub shards: usize,
    /// The locks on `out` (and `store`), held for the whole run.
    _locks: Vec<OutputDir>,
}

impl Ctx {
    /// Runs `f` over `items` on the worker pool with a progress bar; results keep the
    /// order of `items`, and the first error wins. Every run of an experiment goes through
    /// here, so this is where `--shard` computes only its slice (storing each result) and
    /// `--merge` takes the results from the shards ([`shard`]); `Debug` names an item in
    /// its stored file.
    pub fn par_map<T, R, F>(&self, what: &str, items: &[T], f: F) -> Result<Vec<R>>
    where
        T: Sync + Debug,
        R: Send + Serialize + DeserializeOwned,
        F: Fn(&T) -> Result<R> + Sync,
    {
        self.runs
            .map(items, |todo: &[&T], done: shard::Done<'_, R>| {
                let bar = ProgressBar::new(todo.len() as u64);
                bar.set_style(
                    ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {msg}")
                        .expect("template")
                        .progress_chars("=> "),
                );
                bar.set_message(what.to_string());
                bar.tick();
                let out = self.pool.install(|| {
                    todo.par_iter()
                        .enumerate()
                        .map(|(j, it)| {
                            let t0 = Instant::now();
                            let r = f(*it)?;
                            let seconds = t0.elapsed().as_secs_f64();
                            done(j, &r, seconds)?;
                            bar.inc(1);
                            Ok((r, seconds))
                        })
                        .collect::<Result<Vec<_>>>()
                });
                bar.finish_and_clear();
                out
            })
    }
}

/// One experiment of `delan reproduce`: its name, the thesis section and figure it
/// reproduces, and its stage (run, write the JSON, draw, judge the claims; `stage`).
/// Adding an experiment is its file (run, plot, claims) and one entry in [`EXPERIMENTS`].
pub struct Experiment {
    pub name: &'static str,
    pub what: &'static str,
    /// `stage(ctx, name, plot_only, ...)` with the experiment's own functions.
    stage: fn(&Ctx, &str, bool) -> Result<()>,
}

/// The experiments, in the order they run and appear in REPORT.md.
pub const EXPERIMENTS: [Experiment; 16] = [
    Experiment {
        name: "offline-validation",
        what: "4.2.1, fig. 4.2 a-d: DeLaN trained offline on six characters, its torque components on a, d, e",
        stage: |c, n, po| stage(c, n, po, offline::validation, offline::plot_validation, |r| offline::claims_validation(r, &c.profile.criteria)),
    },
    Experiment {
        name: "offline-sample-size",
        what: "fig. 4.2 e: offline test MSE of DeLaN and the FF-NN over training set sizes",
        stage: |c, n, po| stage(c, n, po, offline::sample_size, offline::plot_sample_size, |r| offline::claims_sample_size(r, &c.profile.criteria)),
    },
    Experiment {
        name: "online-characters",
        what: "4.2.2, figs. 4.3, 4.4 a, 4.8: online learning on characters; PD, RNE, FF-NN, DeLaN",
        stage: |c, n, po| stage(c, n, po, online::characters, online::plot_characters, |r| online::claims_characters(r, &c.profile.criteria)),
    },
    Experiment {
        name: "cosine-extrapolation",
        what: "4.2.3, fig. 4.5 a-b: trained online at velocity scale 1, tested up to 3 (2-dof)",
        stage: |c, n, po| stage(c, n, po, online::cosine_two_link, online::plot_cosine, |r| online::claims_cosine_two_link(r, &c.profile.criteria)),
    },
    Experiment {
        name: "wam-cosine",
        what: "4.3.1, fig. 4.5 c-d: the same on a WAM plant with friction and perturbed inertias",
        stage: |c, n, po| stage(c, n, po, online::cosine_wam, online::plot_cosine, |r| online::claims_cosine_wam(r, &c.profile.criteria)),
    },
    Experiment {
        name: "wam-components",
        what: "4.3.2, fig. 4.6: DeLaN trained offline on real-like WAM data (friction, 10 % inertia error, sensor noise), its components against the analytical model's",
        stage: |c, n, po| stage(c, n, po, components::run, components::plot, |r| components::claims(r, &c.profile.criteria)),
    },
    Experiment {
        name: "friction-residual",
        what: "4.3.3, fig. 4.7: DeLaN's offline error on the friction plant binned over |qd|",
        stage: |c, n, po| stage(c, n, po, friction::run, friction::plot, |r| friction::claims(r, &c.profile.criteria)),
    },
    Experiment {
        name: "seeding",
        what: "4.4: share of seeds whose ReLU diagonal of L dies, versus SoftPlus",
        stage: |c, n, po| stage(c, n, po, seeding::run, seeding::plot, seeding::claims),
    },
    Experiment {
        name: "friction-prior",
        what: "5.3: WAM cosines with the friction and residual priors beside energy/thesis, FF-NN, RNE, PD",
        stage: |c, n, po| stage(c, n, po, friction_prior::run, friction_prior::plot, friction_prior::claims),
    },
    Experiment {
        name: "noise",
        what: "5.5: 2-dof cosines with Gaussian noise on the measured q, qd, qdd at several levels",
        stage: |c, n, po| stage(c, n, po, noise::run, noise::plot, noise::claims),
    },
    Experiment {
        name: "task-space",
        what: "5.5: trained with the first joint in one half of its swing, tested on the mirrored half (2-dof, WAM)",
        stage: |c, n, po| stage(c, n, po, task_space::run, task_space::plot, task_space::claims),
    },
    Experiment {
        name: "baselines",
        what: "5.4: GPR, SVR, LWPR offline and online on characters and online on the 2-dof cosines",
        stage: |c, n, po| stage(c, n, po, baselines::run, baselines::plot, baselines::claims),
    },
    Experiment {
        name: "long-term",
        what: "5.5: 10x the passes on the 2-dof cosines, test error over time, with and without early stopping",
        stage: |c, n, po| stage(c, n, po, long_term::run, long_term::plot, long_term::claims),
    },
    Experiment {
        name: "payload",
        what: "5.5: a mass added to the end effector after k passes (2-dof, WAM): recovery per model and buffer size",
        stage: |c, n, po| stage(c, n, po, payload::run, payload::plot, payload::claims),
    },
    Experiment {
        name: "mpc",
        what: "5.7: MPPI tracks held-out cosines (2-dof, WAM) with forward models from DeLaN (inverse, combined loss), an FF-NN and the true and perturbed rigid body",
        stage: |c, n, po| stage(c, n, po, mpc::run, mpc::plot, mpc::claims),
    },
    Experiment {
        name: "forward-rollout",
        what: "issue 30: rollout error after 1, 10, 100 steps of forward models (DeLaN with the thesis, energy, friction and Hamiltonian priors, a forward FF-NN, the true ABA) on held-out characters and WAM cosines under their measured torques",
        stage: |c, n, po| stage_with_table(c, n, po, forward_rollout::run, forward_rollout::plot, forward_rollout::claims, |r| Some(forward_rollout::table(r))),
    },
];

/// Writes one file of the results (JSON, REPORT.md, a stored run, a robot file) through the
/// workspace's one atomic writer: a temporary beside `path`, fsynced and renamed over it,
/// so a full disk or a kill at any point leaves the old file or the new one, never a
/// truncated one.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    delan_core::io::artifact::write_file_atomic(path, |w| w.write_all(bytes))
        .with_context(|| format!("writing {}", path.display()))
}

pub(crate) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    write_atomic(path, serde_json::to_string_pretty(value)?.as_bytes())
}

fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Run (unless plotting only), write the JSON, read it back, draw, and return the claims.
fn stage<T, R, P, C>(
    ctx: &Ctx,
    name: &str,
    plot_only: bool,
    run: R,
    draw: P,
    claims: C,
) -> Result<()>
where
    T: Serialize + DeserializeOwned,
    R: FnOnce(&Ctx) -> Result<T>,
    P: FnOnce(&T, &Path) -> Result<()>,
    C: FnOnce(&T) -> Vec<Claim>,
{
    stage_with_table(ctx, name, plot_only, run, draw, claims, |_| None)
}

/// [`stage`] for an experiment whose REPORT.md section carries more than its figure:
/// `table` writes it (Markdown) from the JSON read back, to `<name>.table.md`, which the
/// report puts under the figure.
fn stage_with_table<T, R, P, C, M>(
    ctx: &Ctx,
    name: &str,
    plot_only: bool,
    run: R,
    draw: P,
    claims: C,
    table: M,
) -> Result<()>
where
    T: Serialize + DeserializeOwned,
    R: FnOnce(&Ctx) -> Result<T>,
    P: FnOnce(&T, &Path) -> Result<()>,
    C: FnOnce(&T) -> Vec<Claim>,
    M: FnOnce(&T) -> Option<String>,
{
    let json = ctx.out.join(format!("{name}.json"));
    let png = ctx.out.join(format!("{name}.png"));
    if !plot_only {
        let t0 = Instant::now();
        eprintln!("== {name}");
        ctx.runs.begin(name);
        let result = run(ctx);
        let (incomplete, tally) = ctx.runs.end();
        ctx.tallies
            .lock()
            .expect("tallies")
            .insert(name.to_string(), tally);
        let result = match (result, incomplete) {
            (Ok(r), _) => r,
            (Err(_), Some(why)) => {
                eprintln!(
                    "   {name}: computed {} runs, found {} stored, in {:.0} s; stopped: {why}",
                    tally.computed,
                    tally.loaded,
                    t0.elapsed().as_secs_f64()
                );
                return Ok(());
            }
            (Err(e), None) => return Err(e.context(format!("experiment {name}"))),
        };
        write_json(&json, &result)?;
        write_json(
            &ctx.out.join(format!("{name}.run.json")),
            &report::RunInfo {
                profile: ctx.profile.name.clone(),
                profile_sha256: ctx.profile_sha256.clone(),
                profile_origin: ctx.profile_origin.clone(),
                wall_seconds: t0.elapsed().as_secs_f64(),
                jobs: ctx.jobs,
                seeds: ctx.profile.seeds,
                shards: match &ctx.runs.mode {
                    shard::Mode::Merge(_) => ctx.shards,
                    _ => 1,
                },
                item_seconds: tally.item_seconds,
            },
        )?;
        eprintln!(
            "   {name}: {:.0} s, wrote {}",
            t0.elapsed().as_secs_f64(),
            json.display()
        );
    } else if !json.exists() {
        return Ok(());
    }
    let result: T = read_json(&json)?;
    // Each figure file is written atomically by the figure functions (plot::draw).
    draw(&result, &png).with_context(|| format!("drawing {}", png.display()))?;
    if let Some(md) = table(&result) {
        write_atomic(&ctx.out.join(format!("{name}.table.md")), md.as_bytes())?;
    }
    let cl = claims(&result);
    write_json(&ctx.out.join(format!("{name}.claims.json")), &cl)?;
    Ok(())
}

/// Runs the selected experiments, their priors, kinds and robots resolved through
/// `catalog`, then writes REPORT.md from every result in `--out`.
pub fn run(args: ReproduceArgs, catalog: &Catalog) -> Result<()> {
    if args.list {
        for e in &EXPERIMENTS {
            println!("{:<22} {}", e.name, e.what);
        }
        return Ok(());
    }
    let selected = select(args.only.as_deref())?;
    let ctx = context(&args, &selected, catalog)?;
    if let Some(robot) = &args.tune {
        let t0 = Instant::now();
        let tuned = tune::run(&ctx, robot)?;
        eprintln!("tuned in {:.0} s", t0.elapsed().as_secs_f64());
        print!("{}", tune::toml_table(&tuned));
        return Ok(());
    }
    if !plot::DRAWN {
        eprintln!("note: {}", plot::NOT_DRAWN);
    }
    let t0 = Instant::now();
    for e in &selected {
        (e.stage)(&ctx, e.name, args.plot_only)?;
    }
    if let Some(spec) = args.shard {
        return write_manifest(&ctx, spec, t0);
    }
    if args.store.is_some() {
        // An unsharded run with a store is the one shard of one: its manifest too.
        write_manifest(&ctx, WHOLE, t0)?;
    }
    let report = report::write(&ctx, t0.elapsed().as_secs_f64(), args.plot_only)?;
    eprintln!(
        "done in {:.0} s; report: {}",
        t0.elapsed().as_secs_f64(),
        report.display()
    );
    Ok(())
}

/// The experiments `--only` names (all without it), refusing an unknown name.
fn select(only: Option<&[String]>) -> Result<Vec<&'static Experiment>> {
    let Some(list) = only else {
        return Ok(EXPERIMENTS.iter().collect());
    };
    list.iter()
        .map(|name| {
            EXPERIMENTS.iter().find(|e| e.name == name).ok_or_else(|| {
                anyhow::anyhow!(
                    "unknown experiment '{name}' (one of: {})",
                    EXPERIMENTS.map(|e| e.name).join(", ")
                )
            })
        })
        .collect()
}

/// The run's context: the profile (with --seeds), the dataset, the thread pool and the
/// shard or merge mode.
fn context(args: &ReproduceArgs, selected: &[&Experiment], catalog: &Catalog) -> Result<Ctx> {
    let (loaded, recorded_seeds) = if args.plot_only {
        recorded_profile(&args.out, selected, args.profile.as_deref())?
    } else {
        (
            Profile::load(args.profile.as_deref().unwrap_or("quick"))?,
            None,
        )
    };
    let LoadedProfile {
        mut profile,
        origin: profile_origin,
        sha256: profile_sha256,
    } = loaded;
    // Redrawn results report the seed count they ran with, whatever the profile says.
    let profile_seeds = profile.seeds;
    if let Some(s) = recorded_seeds {
        profile.seeds = s;
    }
    // The profile's names against the catalog, before any run: a prior of the user's crate
    // is found here, a misspelt one is refused naming the catalog's priors.
    for (i, name) in profile.extra_priors.iter().enumerate() {
        common::prior_config(catalog, name)
            .with_context(|| format!("{}: extra_priors[{i}]", profile_origin))?;
    }
    profile
        .baselines
        .check_names(&catalog.registry)
        .with_context(|| profile_origin.clone())?;
    profile
        .task_space
        .check_names(catalog)
        .with_context(|| profile_origin.clone())?;
    for robot in profile.tuned.keys() {
        catalog
            .robot(robot)
            .with_context(|| format!("{profile_origin}: [tuned.{robot}]"))?;
    }
    if let Some(s) = args.seeds {
        if s == 0 || s > MAX_SEEDS {
            bail!("--seeds must be 1 to {MAX_SEEDS}, got {s}");
        }
        profile.seeds = s;
    }
    // The output directory (and a separate store) resolved, swept of dead writers'
    // temporaries and locked before any work: a second run into it fails here, naming
    // this one, instead of both writing the same files.
    let mut locks = vec![OutputDir::open(&args.out)?];
    // Every file the run will write there, checked now (a FIFO at REPORT.md was refused
    // only after the experiments had run).
    let mut outputs = vec!["REPORT.md".to_string()];
    for e in selected {
        for ext in ["json", "claims.json", "run.json", "png", "table.md"] {
            outputs.push(format!("{}.{ext}", e.name));
        }
    }
    locks[0].check_files(&outputs)?;
    if let Some(store) = &args.store {
        // A store that is --out itself is locked already (a second lock would conflict).
        if store.canonicalize().ok().as_deref() != Some(locks[0].path()) {
            locks.push(OutputDir::open(store)?);
        }
    }
    for lock in &locks {
        let runs = lock.path().join("runs");
        for e in std::fs::read_dir(&runs).into_iter().flatten().flatten() {
            delan_core::io::artifact::sweep_dir(&e.path())?;
        }
    }
    let data = load_data(args, selected)?;
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        // Online runs train on a thread of their own; candle's backward pass recurses deeply.
        .stack_size(64 << 20)
        .build()?;
    let identity = shard::Identity {
        profile_sha256: profile_sha256.clone(),
        seeds: profile.seeds,
    };
    let store = args.store.as_deref().unwrap_or(&args.out);
    let (mode, shards) = match (&args.shard, &args.merge) {
        (Some(spec), _) => (shard::Mode::Shard(*spec), 1),
        // Every run stored as it finishes, as a shard stores its slice (and a rerun into
        // the same store resumes from it).
        (None, None) if args.store.is_some() => (shard::Mode::Shard(WHOLE), 1),
        (None, Some(dirs)) => {
            let manifests = shard::check_manifests(dirs, &identity)?;
            (
                shard::Mode::Merge(shard::Runs::gather(dirs)?),
                manifests[0].count,
            )
        }
        (None, None) => (shard::Mode::Whole, 1),
    };
    Ok(Ctx {
        catalog: catalog.clone(),
        runs: shard::Runs::new(mode, store, identity),
        tallies: Mutex::new(BTreeMap::new()),
        shards,
        profile,
        profile_origin,
        profile_sha256,
        seeds_overridden: args.seeds.is_some()
            || recorded_seeds.is_some_and(|s| s != profile_seeds),
        data_path: args.data.clone(),
        data,
        out: args.out.clone(),
        store: store.to_path_buf(),
        pool,
        jobs,
        _locks: locks,
    })
}

/// With `--plot-only`: the profile the results in `out` were run with, found by the name,
/// SHA-256 and origin each `<name>.run.json` records (`requested`, `--profile`, if given,
/// else the shipped profiles, else the file the run read), and the seed count they ran
/// with. The claims are re-judged by that profile's criteria and nothing else: results of
/// different profiles, a `--profile` that is not theirs, or a profile that can no longer be
/// found are refused rather than judged by another profile's thresholds.
fn recorded_profile(
    out: &Path,
    selected: &[&Experiment],
    requested: Option<&str>,
) -> Result<(LoadedProfile, Option<usize>)> {
    let mut recorded: Vec<(&str, report::RunInfo)> = Vec::new();
    for e in selected {
        if !out.join(format!("{}.json", e.name)).is_file() {
            continue;
        }
        let run = out.join(format!("{}.run.json", e.name));
        if !run.is_file() {
            bail!(
                "--plot-only: {} has no {} recording the profile it was run with, so its \
                 claims cannot be re-judged by the right criteria; rerun the experiment",
                out.join(format!("{}.json", e.name)).display(),
                run.display()
            );
        }
        let info: report::RunInfo = read_json(&run)?;
        if info.profile_sha256.is_empty() {
            bail!(
                "--plot-only: {} records no SHA-256 of its profile (written by an older \
                 delan); rerun the experiment",
                run.display()
            );
        }
        recorded.push((e.name, info));
    }
    let Some((first_name, first)) = recorded.first() else {
        // Nothing to judge; load_data says so.
        return Ok((Profile::load(requested.unwrap_or("quick"))?, None));
    };
    if let Some((name, other)) = recorded
        .iter()
        .find(|(_, i)| i.profile_sha256 != first.profile_sha256)
    {
        bail!(
            "--plot-only: the results in {} were run with different profiles: {first_name} \
             with `{}` (SHA-256 {}), {name} with `{}` (SHA-256 {}); redraw each set with \
             --only",
            out.display(),
            first.profile,
            first.profile_sha256,
            other.profile,
            other.profile_sha256
        );
    }
    let want = &first.profile_sha256;
    if let Some(r) = requested {
        let given = Profile::load(r)?;
        if &given.sha256 != want {
            bail!(
                "--plot-only: the results in {} were run with profile `{}` (SHA-256 {want}), \
                 not --profile {r} (SHA-256 {}); judging them by another profile's criteria \
                 would misreport them: omit --profile, or pass the one they were run with",
                out.display(),
                first.profile,
                given.sha256
            );
        }
        return Ok((given, Some(first.seeds)));
    }
    let mut candidates: Vec<&str> = PROFILES.iter().map(|(n, _)| *n).collect();
    if first.profile_origin.ends_with(".toml") {
        candidates.push(&first.profile_origin);
    }
    for c in candidates {
        if let Ok(l) = Profile::load(c) {
            if &l.sha256 == want {
                return Ok((l, Some(first.seeds)));
            }
        }
    }
    bail!(
        "--plot-only: the results in {} were run with profile `{}` (SHA-256 {want}{}), which \
         is no shipped profile and cannot be read there any more; pass that profile file with \
         --profile FILE.toml",
        out.display(),
        first.profile,
        if first.profile_origin.is_empty() {
            String::new()
        } else {
            format!(", from {}", first.profile_origin)
        }
    )
}

/// The character dataset, or with --plot-only none (redrawing reads the results in --out
/// only, and nothing to draw is an error, not "0 of 0 claims held").
fn load_data(args: &ReproduceArgs, selected: &[&Experiment]) -> Result<TrajectoryDataset> {
    if !args.plot_only {
        return TrajectoryDataset::load_npz(&args.data)
            .with_context(|| format!("loading {}", args.data.display()));
    }
    let names: Vec<&str> = selected.iter().map(|e| e.name).collect();
    if !names
        .iter()
        .any(|n| args.out.join(format!("{n}.json")).is_file())
    {
        bail!(
            "--plot-only: {} holds no experiment results ({}.json); run without \
             --plot-only first",
            args.out.display(),
            names.join(".json, ")
        );
    }
    Ok(TrajectoryDataset {
        n_dof: 0,
        trajectories: Vec::new(),
    })
}

/// The slice of an unsharded run with `--store`: all of it.
const WHOLE: shard::ShardSpec = shard::ShardSpec { index: 1, count: 1 };

/// A shard's manifest (`shard.json`): which slice it ran, of which profile, and what each
/// experiment computed and found stored.
fn write_manifest(ctx: &Ctx, spec: shard::ShardSpec, t0: Instant) -> Result<()> {
    let path = ctx.store.join(shard::MANIFEST_FILE);
    let tallies = ctx.tallies.lock().expect("tallies");
    write_json(
        &path,
        &shard::Manifest {
            index: spec.index,
            count: spec.count,
            profile: ctx.profile.name.clone(),
            profile_sha256: ctx.profile_sha256.clone(),
            seeds: ctx.profile.seeds,
            wall_seconds: t0.elapsed().as_secs_f64(),
            experiments: tallies
                .iter()
                .map(|(k, t)| (k.clone(), (t.computed, t.loaded)))
                .collect(),
        },
    )?;
    // The runs are in the store (`--store`, by default `--out`); a run of the whole
    // profile has nothing to merge.
    let runs = ctx.store.join("runs");
    if spec.count > 1 {
        eprintln!(
            "shard {}/{} done in {:.0} s; its runs are in {}; combine all {} with --merge",
            spec.index,
            spec.count,
            t0.elapsed().as_secs_f64(),
            runs.display(),
            spec.count
        );
    } else {
        eprintln!("runs stored in {}", runs.display());
    }
    Ok(())
}
