//! `delan`: train, evaluate and benchmark Deep Lagrangian Networks, check rigid-body dynamics,
//! and rerun the thesis experiments.
use clap::{Parser, Subcommand};

mod cmd;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(name = "delan", version, about = "Deep Lagrangian Networks: train, evaluate, simulate, benchmark")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Rigid-body dynamics of a robot for each case of a JSON file (compare with another tool).
    Dynamics(cmd::dynamics::DynamicsArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Dynamics(args) => cmd::dynamics::run(args),
    }
}
