//! `delan priors`: the registered priors and model kinds, each with its description and
//! default settings (what `--prior-config`, `--model-config` and the `--<kind>-*` flags
//! override).
use anyhow::Result;
use clap::Args;
use delan_core::Registry;

#[derive(Args, Debug)]
pub struct PriorsArgs {
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: PriorsArgs, registry: &Registry) -> Result<()> {
    // Priors and model kinds are listed alike: name, one line, default settings.
    let listing = |name: &str, about: &str, defaults: serde_json::Value| serde_json::json!({ "name": name, "about": about, "default_config": defaults });
    let all: Vec<serde_json::Value> = registry
        .entries()
        .map(|e| listing(e.name, e.about, (e.default_config)()))
        .collect();
    let models: Vec<serde_json::Value> = registry
        .model_entries()
        .map(|e| listing(e.name, e.about, (e.default_config)()))
        .collect();
    if args.json {
        println!("{}", serde_json::json!({ "priors": all, "models": models }));
        return Ok(());
    }
    for p in &all {
        println!(
            "{}: {}",
            p["name"].as_str().unwrap_or(""),
            p["about"].as_str().unwrap_or("")
        );
        println!("    defaults: {}", p["default_config"]);
    }
    println!("\nmodel kinds (--model NAME):");
    for p in &models {
        println!(
            "{}: {}",
            p["name"].as_str().unwrap_or(""),
            p["about"].as_str().unwrap_or("")
        );
        println!("    defaults: {}", p["default_config"]);
    }
    Ok(())
}
