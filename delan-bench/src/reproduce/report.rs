//! REPORT.md: the thesis' claims next to what this run measured.
use super::{Ctx, EXPERIMENTS};
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::PathBuf;

/// A qualitative claim of the thesis, checked as a number.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Claim {
    pub experiment: String,
    /// The thesis' statement.
    pub claim: String,
    /// What was measured, with the criterion used.
    pub measured: String,
    pub held: bool,
}

impl Claim {
    pub fn new(experiment: &str, claim: &str, measured: String, held: bool) -> Self {
        Self {
            experiment: experiment.into(),
            claim: claim.into(),
            measured,
            held,
        }
    }
}

/// When and how an experiment's JSON was produced.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunInfo {
    pub profile: String,
    pub wall_seconds: f64,
    pub jobs: usize,
    pub seeds: usize,
}

/// Writes REPORT.md from every experiment whose claims are in the output directory, so
/// runs of single experiments (`--only`) accumulate into one report.
pub fn write(ctx: &Ctx, total_seconds: f64, plot_only: bool) -> Result<PathBuf> {
    let mut md = String::new();
    let _ = writeln!(md, "# delan reproduce: the thesis' experiments\n");
    let _ = writeln!(
        md,
        "Every number below comes from running the models in this directory's JSON files; each \
         figure is drawn from its JSON. A claim is *held* when the criterion stated in its row is \
         met, otherwise *not held*. The criteria restate the thesis' claims. One was narrowed \
         after a first run (friction-residual: only the joints the trajectories move); its row \
         says so and gives the numbers over all joints too.\n"
    );
    if !plot_only {
        let _ = writeln!(
            md,
            "Last invocation: profile `{}`, {} parallel jobs, {:.0} s.\n",
            ctx.profile.name, ctx.jobs, total_seconds
        );
    }
    let mut rows = String::new();
    let mut sections = String::new();
    let (mut held, mut total) = (0, 0);
    for (name, what) in EXPERIMENTS {
        let claims_path = ctx.out.join(format!("{name}.claims.json"));
        if !claims_path.exists() {
            continue;
        }
        let claims: Vec<Claim> = serde_json::from_str(
            &std::fs::read_to_string(&claims_path)
                .with_context(|| format!("reading {}", claims_path.display()))?,
        )
        .with_context(|| format!("parsing {}", claims_path.display()))?;
        let info: Option<RunInfo> =
            std::fs::read_to_string(ctx.out.join(format!("{name}.run.json")))
                .ok()
                .and_then(|s| serde_json::from_str(&s).ok());
        let _ = writeln!(sections, "## {name}\n\n{what}.\n");
        if let Some(i) = &info {
            let _ = writeln!(
                sections,
                "Profile `{}`, {} seeds per configuration, {:.0} s on {} parallel jobs.\n",
                i.profile, i.seeds, i.wall_seconds, i.jobs
            );
        }
        let _ = writeln!(
            sections,
            "![{name}]({name}.png)\n\nData: [`{name}.json`]({name}.json)\n"
        );
        for c in &claims {
            total += 1;
            held += usize::from(c.held);
            let _ = writeln!(
                rows,
                "| {name} | {} | {} | **{}** |",
                c.claim.replace('|', "\\|"),
                c.measured.replace('|', "\\|"),
                if c.held { "held" } else { "not held" }
            );
        }
    }
    let _ = writeln!(md, "**{held} of {total} claims held.**\n");
    let _ = writeln!(
        md,
        "| experiment | thesis claim | measured here | verdict |"
    );
    let _ = writeln!(md, "|---|---|---|---|");
    md.push_str(&rows);
    md.push('\n');
    md.push_str(&sections);
    let path = ctx.out.join("REPORT.md");
    std::fs::write(&path, md).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}
