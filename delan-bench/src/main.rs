//! `delan`: train, evaluate and benchmark Deep Lagrangian Networks, check rigid-body dynamics,
//! and rerun the thesis experiments.
use clap::{Parser, Subcommand};

mod cmd;
mod reproduce;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(
    name = "delan",
    version,
    about = "Deep Lagrangian Networks: train, evaluate, simulate, benchmark"
)]
struct Cli {
    /// Worker threads for tensor kernels (1 is fastest on a shared 2-core machine).
    #[arg(long, global = true, default_value_t = 1)]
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
    /// Time the predictor, the candle model and a training step on this machine (medians).
    Bench(cmd::bench::BenchArgs),
    /// Rigid-body dynamics of a robot for each case of a JSON file (compare with another tool).
    Dynamics(cmd::dynamics::DynamicsArgs),
    /// Rerun the thesis' experiments (chapter 4): JSON, figures and REPORT.md.
    Reproduce(Box<reproduce::ReproduceArgs>),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    set_threads(cli.threads);
    match cli.command {
        Command::Train(args) => cmd::train::run_train(*args),
        Command::Eval(args) => cmd::train::run_eval(args),
        Command::Import(args) => cmd::import::run(*args),
        Command::Bench(args) => cmd::bench::run(args),
        Command::Online(args) => cmd::online::run(*args),
        Command::Dynamics(args) => cmd::dynamics::run(args),
        Command::Reproduce(args) => reproduce::run(*args),
    }
}

/// candle and gemm read their thread count from the environment when first used, so it is
/// set here before any tensor exists; an explicit RAYON_NUM_THREADS wins.
fn set_threads(n: usize) {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", n.max(1).to_string());
    }
}
