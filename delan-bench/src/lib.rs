//! The `delan` command line as a library: [`main_with`] runs it with a [`Catalog`] (priors,
//! model kinds, robots), so a crate of your own builds its own `delan` binary with its
//! entries registered. The catalog is built once here and handed by reference to every
//! command (`train`, `eval`, `online`, `dynamics`, `bench`, `reproduce`), so a prior of your
//! own can be named in a `reproduce` profile's `extra_priors` and a robot of your own by
//! `--robot`:
//!
//! ```no_run
//! fn main() -> anyhow::Result<()> {
//!     let mut catalog = delan_control::Catalog::builtin();
//!     // catalog.register_prior(my_prior::ENTRY)?;
//!     // catalog.register_robot(my_robot::robot())?;
//!     delan_bench::main_with(catalog)
//! }
//! ```
//!
//! `delan reproduce` reads its budgets from profile files; the one CI runs, with the hash
//! REPORT.md prints:
//!
//! ```
//! let p = delan_bench::reproduce::Profile::load("test")?;
//! assert_eq!(p.origin, "delan-bench/profiles/test.toml");
//! assert_eq!((p.profile.seeds, p.profile.seeding_seeds), (1, 20));
//! assert_eq!(p.sha256.len(), 64);
//! # Ok::<(), anyhow::Error>(())
//! ```
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use delan_control::Catalog;
use delan_core::Registry;

pub mod benchmark;
pub mod cmd;
pub mod reproduce;

#[derive(Parser)]
#[command(
    name = "delan",
    version,
    about = "Deep Lagrangian Networks: train, evaluate, simulate, benchmark"
)]
struct Cli {
    /// Worker threads for tensor kernels (1 is fastest on a shared 2-core machine); at most
    /// 4x the logical CPUs. A RAYON_NUM_THREADS in the environment wins, within the same
    /// bound.
    #[arg(long, global = true, default_value_t = 1, value_parser = parse_thread_count)]
    threads: usize,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train DeLaN or the FF-NN offline on a trajectory dataset and save a checkpoint.
    Train(Box<cmd::train::TrainArgs>),
    /// Evaluate a checkpoint on a dataset.
    Eval(cmd::train::EvalArgs),
    /// Turn CSV logs of a robot into a dataset: rate found, missing qd/qdd estimated.
    Import(Box<cmd::import::ImportArgs>),
    /// Online learning in the 500 Hz control loop on a simulated robot.
    Online(Box<cmd::online::OnlineArgs>),
    /// List the registered priors with their default settings.
    Priors(cmd::priors::PriorsArgs),
    /// The bounds table: the largest value accepted for every number you can type, and why.
    Bounds(cmd::bounds::BoundsArgs),
    /// Time the predictor, the candle model and a training step on this machine (medians).
    Bench(cmd::bench::BenchArgs),
    /// Rigid-body dynamics of a robot for each case of a JSON file (compare with another tool).
    Dynamics(cmd::dynamics::DynamicsArgs),
    /// Rerun the thesis' experiments (chapter 4): JSON, figures and REPORT.md.
    Reproduce(Box<reproduce::ReproduceArgs>),
    /// Score priors against the FF-NN, the shipped priors and GPR on a fixed task suite:
    /// SCORECARD.md with intervals and ranks.
    Benchmark(Box<benchmark::BenchmarkArgs>),
}

/// The `--prior` help text, naming the registered priors.
fn prior_help(registry: &Registry) -> String {
    format!(
        "DeLaN prior: {} (`delan priors` shows each one's settings; --prior-config sets them)",
        registry.names().join(", ")
    )
}

/// The `--model` help text, naming the registered model kinds.
fn model_help(registry: &Registry) -> String {
    format!(
        "Model: delan, ffnn, or a registered kind: {} (its settings: the --<kind>-* flags, or --model-config)",
        registry.model_names().join(", ")
    )
}

/// Runs the command line (arguments from the environment) with the priors, model kinds and
/// robots of `catalog`.
pub fn main_with(catalog: Catalog) -> anyhow::Result<()> {
    let registry = &catalog.registry;
    let help = prior_help(registry);
    let robot_help = cmd::online::robot_help(&catalog);
    let model_help = model_help(registry);
    let flags = cmd::model_flags::flags(registry);
    let command = Cli::command()
        .mut_subcommand("train", |c| {
            let c = cmd::train::with_option_help(c)
                .mut_arg("prior", |a| a.help(help.clone()))
                .mut_arg("model", |a| a.help(model_help.clone()));
            cmd::model_flags::add(c, &flags)
        })
        .mut_subcommand("online", |c| {
            let c = cmd::online::with_option_help(c)
                .mut_arg("prior", |a| a.help(help.clone()))
                .mut_arg("model", |a| a.help(model_help.clone()))
                .mut_arg("robot", |a| a.help(robot_help.clone()));
            cmd::model_flags::add(c, &flags)
        })
        .mut_subcommand("dynamics", |c| {
            c.mut_arg("robot", |a| a.help(robot_help.clone()))
        });
    let matches = command.get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let given = match matches.subcommand() {
        Some(("train" | "online", m)) => cmd::model_flags::given(m, &flags)?,
        _ => Default::default(),
    };
    set_threads(cli.threads)?;
    match cli.command {
        Command::Train(mut args) => {
            args.baseline_flags = given;
            cmd::train::run_train(*args, registry)
        }
        Command::Online(mut args) => {
            args.baseline_flags = given;
            cmd::online::run(*args, &catalog)
        }
        Command::Eval(args) => cmd::train::run_eval(args, registry),
        Command::Import(args) => cmd::import::run(*args),
        Command::Priors(args) => cmd::priors::run(args, registry),
        Command::Bounds(args) => cmd::bounds::run(args),
        Command::Bench(args) => cmd::bench::run(args, &catalog),
        Command::Dynamics(args) => cmd::dynamics::run(args, &catalog),
        Command::Reproduce(args) => reproduce::run(*args, &catalog),
        Command::Benchmark(args) => benchmark::run(*args, &catalog),
    }
}

/// The most threads delan starts for one purpose: the bounds table's
/// ([`delan_core::bounds::max_threads`]).
pub use delan_core::bounds::max_threads;

/// A thread or job count as typed ([`delan_core::bounds::parse_thread_count`]).
pub(crate) use delan_core::bounds::parse_thread_count;

/// candle and gemm read their thread count from the environment when first used, so it is
/// set here before any tensor exists. An explicit RAYON_NUM_THREADS wins, but is held to
/// --threads' bound: refused as --threads is (an error, not a clamp, so the number a user
/// set is never silently replaced). Empty counts as unset, as rayon reads it.
fn set_threads(n: usize) -> anyhow::Result<()> {
    match std::env::var_os("RAYON_NUM_THREADS") {
        Some(v) if !v.is_empty() => {
            let text = v.to_string_lossy();
            parse_thread_count(&text).map_err(|e| {
                anyhow::anyhow!(
                    "the environment's RAYON_NUM_THREADS '{text}' (kernel threads, as --threads) \
                     {}",
                    e.strip_prefix(&format!("'{text}' ")).unwrap_or(&e)
                )
            })?;
        }
        _ => std::env::set_var("RAYON_NUM_THREADS", n.max(1).to_string()),
    }
    Ok(())
}
