//! `delan reproduce`: the thesis' experiments (chapter 4) end to end on the simulated robots.
//!
//! Each experiment runs its models, writes `<out>/<name>.json`, then draws
//! `<out>/<name>.png` from that JSON (never from the in-memory results, so a figure always
//! shows what the file says), and contributes claims to `<out>/REPORT.md`: the thesis'
//! qualitative statements, each checked as a number and marked held or not held.
use anyhow::{bail, Context, Result};
use clap::Args;
use delan_core::TrajectoryDataset;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

mod common;
mod friction;
mod offline;
mod online;
/// Figures drawn with plotters.
pub mod plot;
mod report;
mod seeding;
/// Quantiles and rank correlation.
pub mod stats;

pub use report::Claim;

/// Flags of `delan reproduce`.
#[derive(Args, Debug)]
pub struct ReproduceArgs {
    /// quick (minutes on 2 cores), full (the thesis' settings), test (seconds, for CI): the
    /// files delan-bench/profiles/<name>.toml; or a profile file of your own (FILE.toml).
    #[arg(long, default_value = "quick")]
    pub profile: String,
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
    /// Independent runs executed in parallel (default: the machine's cores). Each run is
    /// single-threaded, so this is the number of cores used.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Redraw the figures and REPORT.md from the JSON already in --out; run nothing.
    #[arg(long)]
    pub plot_only: bool,
    /// List the experiments and exit.
    #[arg(long)]
    pub list: bool,
}

/// How much of each experiment to run, read from a profile file ([`PROFILES`]). `quick`
/// keeps every experiment but with fewer runs and shorter training; `full` follows the
/// thesis where it states its settings; `test` exercises the code paths in seconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    pub name: String,
    /// Runs (seeds) per configuration of the sample-size and online experiments.
    pub seeds: usize,
    /// Gradient steps of every offline training run, whatever the training set size, so
    /// small sets are not under-trained relative to large ones (offline-validation, a
    /// single run, trains four times as long).
    pub offline_steps: usize,
    /// Training set sizes (characters) of `offline-sample-size`.
    pub sample_sizes: Vec<usize>,
    /// Training set sizes of `online-characters`.
    pub online_sizes: Vec<usize>,
    /// Held-out test characters of `online-characters` (training characters are drawn from
    /// the others).
    pub online_test: Vec<String>,
    /// Passes over the training trajectories in the online experiments.
    pub online_iterations: usize,
    /// Lockstep: gradient steps trained after each executed training trajectory.
    pub online_steps: usize,
    /// Passes over cos_0 and cos_1 in `cosine-extrapolation` and `wam-cosine`: two 8 s
    /// trajectories give far fewer samples per pass than the characters.
    pub cosine_iterations: usize,
    /// Cosine velocity scales tested in `cosine-extrapolation` and `wam-cosine`.
    pub velocity_scales: Vec<f64>,
    /// Velocity scales of the cosines that collect the `friction-residual` data.
    pub friction_scales: Vec<f64>,
    /// Offline gradient steps on the WAM data of `friction-residual`.
    pub friction_steps: usize,
    /// Seeds of the `seeding` experiment (at least 20).
    pub seeding_seeds: usize,
    /// Gradient steps of each `seeding` run.
    pub seeding_steps: usize,
}

/// The shipped profiles, `delan-bench/profiles/<name>.toml`: every budget and seed count
/// as data, versioned with the code, fixed before the runs they judge.
pub const PROFILES: [(&str, &str); 3] = [
    ("quick", include_str!("../../profiles/quick.toml")),
    ("full", include_str!("../../profiles/full.toml")),
    ("test", include_str!("../../profiles/test.toml")),
];

/// Changes made after seeing a result (`delan-bench/profiles/CHANGELOG.md`), copied into
/// REPORT.md.
pub const CHANGELOG: &str = include_str!("../../profiles/CHANGELOG.md");

/// A profile with where it came from and the SHA-256 of its text, so a report names exactly
/// the settings it ran with.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedProfile {
    pub profile: Profile,
    /// `delan-bench/profiles/<name>.toml` (shipped) or the path given.
    pub origin: String,
    /// SHA-256 of the file's bytes, hex.
    pub sha256: String,
}

impl Profile {
    /// A shipped profile by name (`quick`, `full`, `test`), or a profile file of your own
    /// (any argument ending in `.toml`).
    pub fn named(name: &str) -> Result<Self> {
        Ok(Self::load(name)?.profile)
    }

    /// As [`Profile::named`], with the origin and hash of the text.
    pub fn load(name: &str) -> Result<LoadedProfile> {
        let (origin, text) = if name.ends_with(".toml") {
            let text =
                std::fs::read_to_string(name).with_context(|| format!("reading profile {name}"))?;
            (name.to_string(), text)
        } else {
            match PROFILES.iter().find(|(n, _)| *n == name) {
                Some((n, text)) => (format!("delan-bench/profiles/{n}.toml"), text.to_string()),
                None => {
                    bail!("unknown profile '{name}' (quick, full, test, or a file ending in .toml)")
                }
            }
        };
        let profile: Profile =
            toml::from_str(&text).with_context(|| format!("profile {origin}"))?;
        profile
            .validate()
            .with_context(|| format!("profile {origin}"))?;
        use sha2::Digest as _;
        let sha256 = sha2::Sha256::digest(text.as_bytes())
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        Ok(LoadedProfile {
            profile,
            origin,
            sha256,
        })
    }

    /// Rejects budgets no experiment can run with, naming the field.
    fn validate(&self) -> Result<()> {
        for (field, v) in [
            ("seeds", self.seeds),
            ("offline_steps", self.offline_steps),
            ("online_iterations", self.online_iterations),
            ("online_steps", self.online_steps),
            ("cosine_iterations", self.cosine_iterations),
            ("friction_steps", self.friction_steps),
            ("seeding_steps", self.seeding_steps),
        ] {
            if v == 0 {
                bail!("{field} must be at least 1");
            }
        }
        if self.seeding_seeds < 20 {
            bail!(
                "seeding_seeds must be at least 20, got {}",
                self.seeding_seeds
            );
        }
        for (field, v) in [
            ("sample_sizes", &self.sample_sizes),
            ("online_sizes", &self.online_sizes),
        ] {
            if v.is_empty() || v.contains(&0) {
                bail!("{field} must list training set sizes of at least 1 character");
            }
        }
        for (field, v) in [
            ("velocity_scales", &self.velocity_scales),
            ("friction_scales", &self.friction_scales),
        ] {
            if v.is_empty() || v.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
                bail!("{field} must list positive, finite velocity scales");
            }
        }
        if self.online_test.is_empty() {
            bail!("online_test must name at least one test character");
        }
        Ok(())
    }
}

/// What every experiment needs.
pub struct Ctx {
    pub profile: Profile,
    /// Where the profile came from and the SHA-256 of its text ([`LoadedProfile`]).
    pub profile_origin: String,
    pub profile_sha256: String,
    /// `--seeds` replaced the profile's seed count.
    pub seeds_overridden: bool,
    pub data_path: PathBuf,
    pub data: TrajectoryDataset,
    pub out: PathBuf,
    pool: rayon::ThreadPool,
    pub jobs: usize,
}

impl Ctx {
    /// Runs `f` over `items` on the worker pool with a progress bar; results keep the
    /// order of `items`, and the first error wins.
    pub fn par_map<T, R, F>(&self, what: &str, items: &[T], f: F) -> Result<Vec<R>>
    where
        T: Sync,
        R: Send,
        F: Fn(&T) -> Result<R> + Sync,
    {
        let bar = ProgressBar::new(items.len() as u64);
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {msg}")
                .expect("template")
                .progress_chars("=> "),
        );
        bar.set_message(what.to_string());
        bar.tick();
        let out = self.pool.install(|| {
            items
                .par_iter()
                .map(|it| {
                    let r = f(it);
                    bar.inc(1);
                    r
                })
                .collect::<Result<Vec<R>>>()
        });
        bar.finish_and_clear();
        out
    }
}

/// The experiments in the order they run.
pub const EXPERIMENTS: [(&str, &str); 7] = [
    (
        "offline-validation",
        "4.2.1, fig. 4.2 a-d: DeLaN trained offline on six characters, its torque components on a, d, e",
    ),
    (
        "offline-sample-size",
        "fig. 4.2 e: offline test MSE of DeLaN and the FF-NN over training set sizes",
    ),
    (
        "online-characters",
        "4.2.2, figs. 4.3, 4.4 a, 4.8: online learning on characters; PD, RNE, FF-NN, DeLaN",
    ),
    (
        "cosine-extrapolation",
        "4.2.3, fig. 4.5 a-b: trained online at velocity scale 1, tested up to 3 (2-dof)",
    ),
    (
        "wam-cosine",
        "4.3.1, fig. 4.5 c-d: the same on a WAM plant with friction and perturbed inertias",
    ),
    (
        "friction-residual",
        "4.3.3, fig. 4.7: DeLaN's offline error on the friction plant binned over |qd|",
    ),
    (
        "seeding",
        "4.4: share of seeds whose ReLU diagonal of L dies, versus SoftPlus",
    ),
];

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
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
    let json = ctx.out.join(format!("{name}.json"));
    let png = ctx.out.join(format!("{name}.png"));
    if !plot_only {
        let t0 = Instant::now();
        eprintln!("== {name}");
        let result = run(ctx).with_context(|| format!("experiment {name}"))?;
        write_json(&json, &result)?;
        write_json(
            &ctx.out.join(format!("{name}.run.json")),
            &report::RunInfo {
                profile: ctx.profile.name.clone(),
                profile_sha256: ctx.profile_sha256.clone(),
                wall_seconds: t0.elapsed().as_secs_f64(),
                jobs: ctx.jobs,
                seeds: ctx.profile.seeds,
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
    draw(&result, &png).with_context(|| format!("drawing {}", png.display()))?;
    let cl = claims(&result);
    write_json(&ctx.out.join(format!("{name}.claims.json")), &cl)?;
    Ok(())
}

/// Runs the selected experiments, then writes REPORT.md from every result in `--out`.
pub fn run(args: ReproduceArgs) -> Result<()> {
    if args.list {
        for (name, what) in EXPERIMENTS {
            println!("{name:<22} {what}");
        }
        return Ok(());
    }
    let LoadedProfile {
        mut profile,
        origin: profile_origin,
        sha256: profile_sha256,
    } = Profile::load(&args.profile)?;
    if let Some(s) = args.seeds {
        if s == 0 {
            bail!("--seeds must be at least 1");
        }
        profile.seeds = s;
    }
    let seeds_overridden = args.seeds.is_some();
    let selected: Vec<&str> = match &args.only {
        None => EXPERIMENTS.iter().map(|(n, _)| *n).collect(),
        Some(list) => {
            let mut v = Vec::new();
            for name in list {
                let Some((n, _)) = EXPERIMENTS.iter().find(|(n, _)| n == name) else {
                    bail!(
                        "unknown experiment '{name}' (one of: {})",
                        EXPERIMENTS.map(|(n, _)| n).join(", ")
                    );
                };
                v.push(*n);
            }
            v
        }
    };
    let data = if args.plot_only {
        // Redrawing reads the results in --out only: no dataset, and nothing to draw is an
        // error, not "0 of 0 claims held".
        let found: Vec<&str> = selected
            .iter()
            .copied()
            .filter(|n| args.out.join(format!("{n}.json")).is_file())
            .collect();
        if found.is_empty() {
            bail!(
                "--plot-only: {} holds no experiment results ({}.json); run without \
                 --plot-only first",
                args.out.display(),
                selected.join(".json, ")
            );
        }
        TrajectoryDataset {
            n_dof: 0,
            trajectories: Vec::new(),
        }
    } else {
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("creating {}", args.out.display()))?;
        TrajectoryDataset::load_npz(&args.data)
            .with_context(|| format!("loading {}", args.data.display()))?
    };
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        // Online runs train on a thread of their own; candle's backward pass recurses deeply.
        .stack_size(64 << 20)
        .build()?;
    let ctx = Ctx {
        profile,
        profile_origin,
        profile_sha256,
        seeds_overridden,
        data_path: args.data.clone(),
        data,
        out: args.out.clone(),
        pool,
        jobs,
    };
    let t0 = Instant::now();
    for name in &selected {
        let po = args.plot_only;
        match *name {
            "offline-validation" => stage(
                &ctx,
                name,
                po,
                offline::validation,
                offline::plot_validation,
                offline::claims_validation,
            )?,
            "offline-sample-size" => stage(
                &ctx,
                name,
                po,
                offline::sample_size,
                offline::plot_sample_size,
                offline::claims_sample_size,
            )?,
            "online-characters" => stage(
                &ctx,
                name,
                po,
                online::characters,
                online::plot_characters,
                online::claims_characters,
            )?,
            "cosine-extrapolation" => stage(
                &ctx,
                name,
                po,
                online::cosine_two_link,
                online::plot_cosine,
                online::claims_cosine_two_link,
            )?,
            "wam-cosine" => stage(
                &ctx,
                name,
                po,
                online::cosine_wam,
                online::plot_cosine,
                online::claims_cosine_wam,
            )?,
            "friction-residual" => stage(
                &ctx,
                name,
                po,
                friction::run,
                friction::plot,
                friction::claims,
            )?,
            "seeding" => stage(&ctx, name, po, seeding::run, seeding::plot, seeding::claims)?,
            _ => unreachable!("names come from EXPERIMENTS"),
        }
    }
    let report = report::write(&ctx, t0.elapsed().as_secs_f64(), args.plot_only)?;
    eprintln!(
        "done in {:.0} s; report: {}",
        t0.elapsed().as_secs_f64(),
        report.display()
    );
    Ok(())
}
