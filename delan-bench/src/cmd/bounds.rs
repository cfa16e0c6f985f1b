//! `delan bounds`: the bounds table, the largest value delan accepts for every number a
//! user can type, with where it is typed and why the maximum is what it is
//! ([`delan_core::bounds`], [`delan_control::bounds`], and this crate's thread counts).
use anyhow::Result;
use clap::Args;
use delan_core::bounds::{Bound, Limit};

/// The flags of `delan bounds`.
#[derive(Args, Debug)]
pub struct BoundsArgs {
    /// Print one JSON array on stdout (field, given_in, max, why).
    #[arg(long)]
    pub json: bool,
}

/// The thread counts ([`delan_core::bounds::max_threads`]).
const THREADS: Bound = Bound {
    field: "--threads, RAYON_NUM_THREADS, reproduce --jobs",
    given_in: "every command's flags, the environment",
    max: Limit::PerCpu(4),
    why: "more only oversubscribes the cores: RAYON_NUM_THREADS=2000 made a 0.3 s training \
          take over 120 s at 720 MB",
};

/// The rollout lengths of `delan eval`.
const ROLLOUT: [Bound; 2] = [
    Bound {
        field: "eval --rollout",
        given_in: "eval flags",
        max: Limit::Count(super::train::MAX_ROLLOUT_STEPS),
        why: "every state of a window is kept; past it every learned model has diverged",
    },
    Bound {
        field: "eval --rollout-stride",
        given_in: "eval flags",
        max: Limit::Count(super::train::MAX_ROLLOUT_STRIDE),
        why: "windows further apart leave most datasets with one",
    },
];

/// Every bound, in the order printed.
pub fn table() -> Vec<Bound> {
    let mut t = delan_control::bounds::table();
    t.extend(ROLLOUT);
    t.push(THREADS);
    t
}

/// Prints [`table`] as a Markdown table (field, given in, maximum, why), or as JSON.
pub fn run(args: BoundsArgs) -> Result<()> {
    let rows = table();
    if args.json {
        let v: Vec<serde_json::Value> = rows
            .iter()
            .map(|b| {
                serde_json::json!({
                    "field": b.field, "given_in": b.given_in, "max": b.max.to_string(), "why": b.why,
                })
            })
            .collect();
        println!("{}", serde_json::Value::Array(v));
        return Ok(());
    }
    println!("| field | given in | maximum | why |\n|---|---|---|---|");
    for b in &rows {
        println!("| {} | {} | {} | {} |", b.field, b.given_in, b.max, b.why);
    }
    Ok(())
}
