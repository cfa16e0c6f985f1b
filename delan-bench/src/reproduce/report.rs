//! REPORT.md: the thesis' claims next to what this run measured.
use super::{Ctx, Experiment, EXPERIMENTS};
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
    /// The experiment's precondition failed (e.g. a learner that did not learn), so the row
    /// is no verdict on the thesis: why, with the numbers. `held` is then false.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub set_up_failed: Option<String>,
}

impl Claim {
    pub fn new(experiment: &str, claim: &str, measured: String, held: bool) -> Self {
        Self {
            experiment: experiment.into(),
            claim: claim.into(),
            measured,
            held,
            set_up_failed: None,
        }
    }

    /// The claims of an experiment whose precondition may have failed: with `failure`
    /// (Some(reason)), every one reads "set-up failed" instead of held or not held.
    pub fn gated(claims: Vec<Claim>, failure: Option<String>) -> Vec<Claim> {
        match failure {
            None => claims,
            Some(why) => claims
                .into_iter()
                .map(|c| Claim {
                    held: false,
                    set_up_failed: Some(why.clone()),
                    ..c
                })
                .collect(),
        }
    }
}

/// When and how an experiment's JSON was produced.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunInfo {
    pub profile: String,
    /// SHA-256 of the profile file's text (absent in results written before it existed).
    #[serde(default)]
    pub profile_sha256: String,
    pub wall_seconds: f64,
    pub jobs: usize,
    pub seeds: usize,
    /// Shards whose runs a `--merge` combined (1: one invocation ran everything).
    #[serde(default = "one")]
    pub shards: usize,
    /// Sum of the wall times of the experiment's runs, s (its compute; across shards when
    /// merged).
    #[serde(default)]
    pub item_seconds: f64,
}

fn one() -> usize {
    1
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
    if !super::plot::DRAWN {
        let _ = writeln!(
            md,
            "**{}.** A build with it draws them from this directory's JSON: `delan reproduce \
             --plot-only --out DIR`.\n",
            super::plot::NOT_DRAWN
        );
    }
    if !plot_only {
        let _ = writeln!(
            md,
            "Last invocation: profile `{}` ({}, SHA-256 `{}`{}), {} parallel jobs, {:.0} s{}.\n",
            ctx.profile.name,
            ctx.profile_origin,
            ctx.profile_sha256,
            if ctx.seeds_overridden {
                format!("; seeds overridden to {} by --seeds", ctx.profile.seeds)
            } else {
                String::new()
            },
            ctx.jobs,
            total_seconds,
            if ctx.shards > 1 {
                format!(" (a --merge of {} shards' runs)", ctx.shards)
            } else {
                String::new()
            }
        );
    }
    let mut rows = String::new();
    let mut sections = String::new();
    let (mut held, mut total, mut failed) = (0, 0, 0);
    for &Experiment { name, what, .. } in &EXPERIMENTS {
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
            let hash = match i.profile_sha256.get(..12) {
                Some(h) => format!(" (SHA-256 {h}…)"),
                None => String::new(),
            };
            let how = if i.shards > 1 {
                format!(
                    "merged from {} shards whose runs took {:.0} s in sum",
                    i.shards, i.item_seconds
                )
            } else {
                format!("{:.0} s on {} parallel jobs", i.wall_seconds, i.jobs)
            };
            let _ = writeln!(
                sections,
                "Profile `{}`{hash}, {} seeds per configuration, {how}.\n",
                i.profile, i.seeds
            );
        }
        if super::plot::DRAWN {
            let _ = writeln!(
                sections,
                "![{name}]({name}.png)\n\nData: [`{name}.json`]({name}.json)\n"
            );
        } else {
            let _ = writeln!(
                sections,
                "Data: [`{name}.json`]({name}.json) (figure not drawn)\n"
            );
        }
        for c in &claims {
            total += 1;
            held += usize::from(c.held);
            failed += usize::from(c.set_up_failed.is_some());
            let (measured, verdict) = match &c.set_up_failed {
                Some(why) => (
                    format!("{}; set-up failed: {why}", c.measured),
                    "set-up failed",
                ),
                None => (c.measured.clone(), if c.held { "held" } else { "not held" }),
            };
            let _ = writeln!(
                rows,
                "| {name} | {} | {} | **{verdict}** |",
                c.claim.replace('|', "\\|"),
                measured.replace('|', "\\|"),
            );
        }
    }
    let _ = writeln!(
        md,
        "**{held} of {total} claims held**{}.\n",
        if failed > 0 {
            format!(
                "; {failed} of the others are no verdict: their set-up failed (a learned model \
                 did not beat PD-only on its own training trajectories)"
            )
        } else {
            String::new()
        }
    );
    let _ = writeln!(
        md,
        "| experiment | thesis claim | measured here | verdict |"
    );
    let _ = writeln!(md, "|---|---|---|---|");
    md.push_str(&rows);
    md.push('\n');
    md.push_str(&criteria(ctx));
    md.push_str(&set_up(ctx));
    md.push_str(&sections);
    // The change log's own title becomes a section of the report.
    md.push_str(&super::CHANGELOG.replacen("# ", "## ", 1));
    let path = ctx.out.join("REPORT.md");
    std::fs::write(&path, md).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// The "Claim criteria" section: every threshold and factor the verdicts above compared
/// with, as the profile states them.
fn criteria(ctx: &Ctx) -> String {
    let text = toml::to_string(&ctx.profile.criteria)
        .unwrap_or_else(|e| format!("# the criteria could not be written: {e}\n"));
    format!(
        "## Claim criteria\n\nThe `[criteria]` table of profile `{}` ({}, SHA-256 `{}`), fixed \
         before the runs it judges; each claim function reads its thresholds from here (see the \
         comments in delan-bench/profiles/quick.toml):\n\n```toml\n{text}```\n\n",
        ctx.profile.name,
        ctx.profile_origin,
        ctx.profile_sha256.get(..12).unwrap_or_default()
    )
}

/// The "Set-up" section: the choices the thesis does not state, read from the code that
/// runs the experiments (so it cannot go stale).
fn set_up(ctx: &Ctx) -> String {
    use delan_control::OnlineConfig;
    let mut md = String::from(
        "## Set-up: choices the thesis does not state\n\n\
         Read from the code that ran (delan-control's defaults); the profile file holds the \
         budgets.\n\n",
    );
    let extra = &ctx.profile.extra_priors;
    let _ = writeln!(
        md,
        "- Rows: `delan` is the thesis' DeLaN, which every claim judges: its prior (H = L L^T + \
         eps I from heads l_d, l_o, and a linear gravity head g(q)), a SoftPlus diagonal (as its \
         sec. 4.4 recommends), width 64 and depth 2 (the public code's; the thesis states none). \
         Offline (2-dof) its hidden layers and the FF-NN's are ReLU (sec. 4.1); online they are \
         SoftPlus, which delan-control's learner fixes. Additional rows, labelled \
         `delan-<prior>`, never in a claim: {} (the prior's defaults, SoftPlus hidden layers; \
         `delan-energy` is the first edition's DeLaN).",
        if extra.is_empty() {
            "none".to_string()
        } else {
            extra
                .iter()
                .map(|p| format!("`delan-{p}`"))
                .collect::<Vec<_>>()
                .join(", ")
        }
    );
    let o = OnlineConfig::default();
    let _ = writeln!(
        md,
        "- Control at {} Hz, desired state and feed-forward refreshed at {} Hz; cosine 1x = \
         beta {} over {} s; characters rescaled to {} s.",
        o.control_hz, o.feedforward_hz, o.cosine_beta, o.cosine_duration, o.character.duration
    );
    for robot in ["two-link", "wam7"] {
        let Ok(r) = ctx.catalog.robot(robot) else {
            continue;
        };
        if let Ok(g) = r.gains() {
            let _ = writeln!(md, "- PD gains, {robot}: kp {:?}, kd {:?}.", g.kp, g.kd);
        }
        let Ok(l) =
            super::common::learner(&ctx.catalog, &ctx.profile, robot, super::common::PRIMARY)
        else {
            continue;
        };
        let _ = writeln!(
            md,
            "- Online learner, {robot}: width {}, depth {}, {} hidden layers, lr {}, {:?} loss, \
             batch {}, every {}th control step a sample, joints {}, prior `{}` {}.",
            l.network.width,
            l.network.depth,
            l.network.activation,
            l.training.lr,
            l.training.loss,
            l.training.batch_size,
            l.sample_stride,
            l.joints
                .as_ref()
                .map_or("all".to_string(), |j| format!("{j:?}")),
            l.prior.name,
            l.prior.config
        );
    }
    let tuned: Vec<String> = ctx
        .profile
        .tuned
        .iter()
        .map(|(robot, rows)| {
            let r: Vec<String> = rows.iter().map(|(row, lr)| format!("{row} {lr}")).collect();
            format!("{robot}: {}", r.join(", "))
        })
        .collect();
    let _ = writeln!(
        md,
        "- Online learning rates: {}.",
        if tuned.is_empty() {
            "the robots' defaults, not chosen on validation data".to_string()
        } else {
            format!(
                "chosen by `--tune` on the validation cosines cos_2, cos_3 (held out of \
                 training and test; delan-bench/profiles/tuned/) for {}; other rows the \
                 robots' defaults",
                tuned.join("; ")
            )
        }
    );
    md.push('\n');
    md
}

/// Test check: every claim got a verdict (no "set-up failed") and the verdict is `held`.
#[cfg(test)]
pub(crate) fn assert_verdicts(claims: &[Claim], held: bool) {
    assert!(
        claims
            .iter()
            .all(|c| c.held == held && c.set_up_failed.is_none()),
        "{claims:?}"
    );
}

/// Test check: the claim's `measured` text contains `part`.
#[cfg(test)]
pub(crate) fn assert_measured(claim: &Claim, part: &str) {
    assert!(claim.measured.contains(part), "{}", claim.measured);
}
