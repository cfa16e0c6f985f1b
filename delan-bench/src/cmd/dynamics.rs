//! `delan dynamics`: placeholder, filled in with delan-sim.
use clap::Args;

#[derive(Args)]
pub struct DynamicsArgs {}

pub fn run(_args: DynamicsArgs) -> anyhow::Result<()> {
    anyhow::bail!("not yet built")
}
