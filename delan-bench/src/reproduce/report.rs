//! REPORT.md: the thesis' claims next to what this run measured.
use super::row::Row;
use super::stats::{decide, sig, Criterion, Interval};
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
    /// True when the verdict is held.
    pub held: bool,
    /// The claim's premise failed (e.g. a learner that did not learn), so the row is no
    /// verdict on the thesis: why, with the numbers. `held` is then false.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub set_up_failed: Option<String>,
    /// The statistics the verdict rests on, each with its seed interval and criterion
    /// (empty for a claim judged on point values, as every claim was before intervals).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tests: Vec<Test>,
}

/// One statistic of a claim: its paired-bootstrap interval over seeds and what it must do.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Test {
    /// What the statistic is, e.g. "FF-NN / DeLaN median test MSE at n=1".
    pub statistic: String,
    pub interval: Interval,
    pub criterion: Criterion,
}

impl Test {
    /// `statistic` with its interval and criterion.
    pub fn new(statistic: impl Into<String>, interval: Interval, criterion: Criterion) -> Self {
        Self {
            statistic: statistic.into(),
            interval,
            criterion,
        }
    }

    /// Held when the whole interval meets the criterion, not held when none of it does.
    pub fn verdict(&self) -> Verdict {
        match decide(&self.interval, self.criterion) {
            Some(true) => Verdict::Held,
            Some(false) => Verdict::NotHeld,
            None => Verdict::Inconclusive,
        }
    }

    /// "stat 1.23 [0.98, 1.61] (95 %, 10 seeds; held if > 1)".
    pub fn describe(&self) -> String {
        let iv = &self.interval;
        format!(
            "{} {} [{}, {}] ({:.0} %, {} seeds; holds if {})",
            self.statistic,
            sig(iv.estimate),
            sig(iv.low),
            sig(iv.high),
            100.0 * iv.level,
            iv.seeds,
            self.criterion
        )
    }
}

/// How a claim fared. With intervals: *held* when every test's interval meets its
/// criterion, *not held* when some test's interval lies wholly beyond, *inconclusive*
/// otherwise; *cannot be judged* when the claim's premise failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Held,
    NotHeld,
    Inconclusive,
    CannotBeJudged,
}

impl Verdict {
    /// The word REPORT.md prints.
    pub fn word(self) -> &'static str {
        match self {
            Self::Held => "held",
            Self::NotHeld => "not held",
            Self::Inconclusive => "inconclusive",
            Self::CannotBeJudged => "cannot be judged",
        }
    }

    /// A conjunction of tests: not held if any is, else inconclusive if any is, else held.
    fn all(verdicts: impl IntoIterator<Item = Verdict>) -> Verdict {
        verdicts
            .into_iter()
            .fold(Verdict::Held, |acc, v| match (acc, v) {
                (Self::NotHeld, _) | (_, Self::NotHeld) => Self::NotHeld,
                (Self::Inconclusive, _) | (_, Self::Inconclusive) => Self::Inconclusive,
                _ => Self::Held,
            })
    }
}

impl Claim {
    /// A claim judged on point values: held or not held.
    pub fn new(experiment: &str, claim: &str, measured: String, held: bool) -> Self {
        Self {
            experiment: experiment.into(),
            claim: claim.into(),
            measured,
            held,
            set_up_failed: None,
            tests: Vec::new(),
        }
    }

    /// A claim judged on intervals: held only if every test holds (the conjunction of their verdicts); with
    /// no test (nothing to measure, e.g. no size small enough) it is not held.
    pub fn judged(experiment: &str, claim: &str, measured: String, tests: Vec<Test>) -> Self {
        let mut c = Self::new(experiment, claim, measured, false);
        c.held =
            !tests.is_empty() && Verdict::all(tests.iter().map(Test::verdict)) == Verdict::Held;
        c.tests = tests;
        c
    }

    /// The verdict, from the premise, the tests (if any) or the point judgement.
    pub fn verdict(&self) -> Verdict {
        if self.set_up_failed.is_some() {
            Verdict::CannotBeJudged
        } else if !self.tests.is_empty() {
            Verdict::all(self.tests.iter().map(Test::verdict))
        } else if self.held {
            Verdict::Held
        } else {
            Verdict::NotHeld
        }
    }

    /// The claims of an experiment whose premise may have failed: with `failure`
    /// (Some(reason)), every one reads "cannot be judged" instead of a verdict.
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
    /// Where the profile came from ([`super::LoadedProfile::origin`]), so `--plot-only` can
    /// find a profile file of the user's own again (absent in older results).
    #[serde(default)]
    pub profile_origin: String,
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
         figure is drawn from its JSON. A claim judged with intervals gives each statistic \
         its paired-bootstrap 95 % interval over seeds (seeds resampled together across the \
         rows compared): *held* when every interval clears its criterion, *not held* when one \
         lies wholly beyond it, *inconclusive* when one straddles it (the seeds cannot tell); \
         a claim without intervals is *held* when the criterion stated in its row is met on \
         the point values, otherwise *not held*. *Cannot be judged* means the claim's premise \
         failed (said why). With the quick profile's three seeds, intervals are wide and many \
         claims read inconclusive. The criteria restate the thesis' claims. One was narrowed \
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
    // Indexed by Verdict as usize: held, not held, inconclusive, cannot be judged.
    let mut counts = [0usize; 4];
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
        // An experiment's table of numbers, written from its JSON beside the claims.
        if let Ok(table) = std::fs::read_to_string(ctx.out.join(format!("{name}.table.md"))) {
            sections.push_str(&table);
            sections.push('\n');
        }
        for c in &claims {
            let verdict = c.verdict();
            counts[verdict as usize] += 1;
            let mut measured = c.measured.clone();
            for t in &c.tests {
                let _ = write!(measured, "; {}: {}", t.describe(), t.verdict().word());
            }
            if let Some(why) = &c.set_up_failed {
                let _ = write!(measured, "; premise failed: {why}");
            }
            let _ = writeln!(
                rows,
                "| {name} | {} | {} | **{}** |",
                c.claim.replace('|', "\\|"),
                measured.replace('|', "\\|"),
                verdict.word()
            );
        }
    }
    let total: usize = counts.iter().sum();
    let [held, not_held, inconclusive, unjudged] = counts;
    let _ = writeln!(
        md,
        "**{held} of {total} claims held**, {not_held} not held, {inconclusive} inconclusive, \
         {unjudged} cannot be judged{}.\n",
        if unjudged > 0 {
            " (their premise failed, e.g. a learned model that did not beat PD-only on its own \
             training trajectories)"
        } else {
            ""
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
    super::write_atomic(&path, md.as_bytes())?;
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
         Its hidden layers and the FF-NN's are ReLU (sec. 4.1), offline and online. {}Additional \
         rows, labelled `delan-<prior>`, never in a claim: {} (the prior's defaults, SoftPlus \
         hidden layers; `delan-energy` is the first edition's DeLaN).",
        if ctx.profile.activation_ablation {
            "The activation ablation `delan-softplus` is that DeLaN with SoftPlus hidden layers, \
             everything else (prior, sizes, learning rate) the primary row's; its numbers stand \
             beside the claims that judge the primary row, never in their verdicts. "
        } else {
            ""
        },
        if extra.is_empty() {
            "none".to_string()
        } else {
            extra
                .iter()
                .map(|p| format!("`{}`", Row::delan(p)))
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
        let Ok(l) = super::common::learner(&ctx.catalog, &ctx.profile, robot, &Row::Delan) else {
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
        "- Online learning rates: every learned row runs at its own rate in every experiment \
         (DeLaN rows and the FF-NN alike; GPR, SVR and LWPR at their kinds' settings, not \
         tuned here). {}.",
        if tuned.is_empty() {
            "No rate was chosen on validation data: the robots' defaults".to_string()
        } else {
            format!(
                "Chosen by `--tune` on the validation cosines {} (held out of training and \
                 of every test; delan-bench/profiles/tuned/): {}; a row not listed runs at \
                 its robot's default",
                super::splits::TUNE_VALIDATION.join(", "),
                tuned.join("; ")
            )
        }
    );
    let _ = writeln!(
        md,
        "- Chosen on test data in the first edition and kept, declared here: the offline \
         learning rate {} (from a 3x lower DeLaN test error at 5,000 steps), and the 2-dof PD \
         gains (chosen so that the PD-only arm visibly leaves the path, as in fig. 4.8; they \
         shape the \"PD-only >= 10x worse\" claim).",
        super::common::OFFLINE_LR
    );
    md.push('\n');
    md.push_str(&splits(ctx));
    md
}

/// The "Data splits" section: per experiment, what trains, what chooses (tuning or early
/// stopping) and what tests, from the constants the experiments run with.
fn splits(ctx: &Ctx) -> String {
    let p = &ctx.profile;
    let tune = super::splits::TUNE_VALIDATION.join(", ");
    let scales = |v: &[f64]| {
        v.iter()
            .filter(|s| **s > 1.0)
            .map(|s| format!("{s}x"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let rows: Vec<[String; 4]> = vec![
        [
            "offline-validation".into(),
            "every character but the test ones".into(),
            "none (a fixed step budget)".into(),
            super::splits::OFFLINE_VALIDATION_TEST.join(", "),
        ],
        [
            "offline-sample-size, seeding".into(),
            "n characters drawn per seed".into(),
            "none (a fixed step budget)".into(),
            "the remaining characters".into(),
        ],
        [
            "online-characters, baselines (characters)".into(),
            "n characters drawn per seed from the non-test pool".into(),
            format!("rates: {tune}; SVR's grid: one more drawn character"),
            p.online_test.join(", "),
        ],
        [
            "cosine-extrapolation, wam-cosine, baselines (cosines), friction-prior".into(),
            "cos_0, cos_1 at 1x".into(),
            format!("rates: {tune}"),
            format!(
                "cos_0, cos_1 at {} (baselines {}, friction-prior {})",
                scales(&p.velocity_scales),
                scales(&p.baselines.scales),
                scales(&p.friction_prior.scales)
            ),
        ],
        [
            "noise".into(),
            "cos_0, cos_1".into(),
            format!("rates: {tune}"),
            super::splits::NOISE_TEST.join(", "),
        ],
        [
            "long-term".into(),
            super::splits::LONG_TERM_TRAIN[..super::splits::LONG_TERM_VALIDATION].join(", "),
            format!(
                "rates: {tune}; early stopping: {}",
                super::splits::LONG_TERM_TRAIN[super::splits::LONG_TERM_VALIDATION]
            ),
            super::splits::LONG_TERM_TEST.join(", "),
        ],
        [
            "task-space".into(),
            "cos_0, cos_1 in one half of the first joint's swing".into(),
            format!("rates: {tune}"),
            "their mirror images in the other half".into(),
        ],
        [
            "payload".into(),
            "cos_0, cos_1 (the payload on from a fixed pass; on the WAM all seven joints learned)"
                .into(),
            format!("rates: {tune}"),
            "none: the claims read the training passes".into(),
        ],
        [
            "forward-rollout (characters)".into(),
            "every character but the test and validation ones".into(),
            format!("rates: {}", p.forward_rollout.validation.join(", ")),
            super::splits::OFFLINE_VALIDATION_TEST.join(", "),
        ],
        [
            "mpc (both robots), forward-rollout (wam7)".into(),
            format!("{} cosines drawn for training", p.mpc.train),
            format!("rates: {} cosines drawn for validation", p.mpc.validation),
            format!("{} cosines drawn for test", p.mpc.test),
        ],
        [
            "friction-residual".into(),
            "cos_0 at every scale (measured under PD + RNE)".into(),
            format!("the WAM DeLaN row's rate: {tune}"),
            "cos_1 at every scale".into(),
        ],
    ];
    let mut md = String::from(
        "## Data splits\n\nWhole trajectories, never random samples. No tuning or early-stopping \
         trajectory is a test trajectory of any experiment.\n\n| experiment | train | choices \
         (validation) | test |\n|---|---|---|---|\n",
    );
    for r in rows {
        let _ = writeln!(md, "| {} | {} | {} | {} |", r[0], r[1], r[2], r[3]);
    }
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

#[cfg(test)]
mod tests {
    use super::super::stats::{Criterion, Interval, LEVEL, RESAMPLES};
    use super::*;

    fn test(low: f64, high: f64, criterion: Criterion) -> Test {
        let interval = Interval {
            estimate: (low + high) / 2.0,
            low,
            high,
            level: LEVEL,
            seeds: 3,
            resamples: RESAMPLES,
        };
        Test::new("ratio", interval, criterion)
    }

    #[test]
    fn a_straddling_interval_is_inconclusive_and_a_failed_premise_cannot_be_judged() {
        let judged = |tests| Claim::judged("e", "c", "m".into(), tests);
        let held = judged(vec![test(1.5, 3.0, Criterion::Above(1.0))]);
        assert_eq!((held.verdict(), held.held), (Verdict::Held, true));
        let straddles = judged(vec![
            test(1.5, 3.0, Criterion::Above(1.0)),
            test(0.5, 3.0, Criterion::Above(1.0)),
        ]);
        assert_eq!(
            (straddles.verdict(), straddles.held),
            (Verdict::Inconclusive, false)
        );
        // One test wholly beyond its criterion decides, whatever the others say.
        let beyond = judged(vec![
            test(0.5, 3.0, Criterion::Above(1.0)),
            test(0.1, 0.9, Criterion::Above(1.0)),
        ]);
        assert_eq!(beyond.verdict(), Verdict::NotHeld);
        // Nothing measured holds nothing.
        let empty = judged(vec![]);
        assert_eq!((empty.verdict(), empty.held), (Verdict::NotHeld, false));
        let gated = Claim::gated(vec![held.clone()], Some("PD-only won".into()));
        assert_eq!(
            (gated[0].verdict(), gated[0].held),
            (Verdict::CannotBeJudged, false)
        );
        // Point-value claims keep their two verdicts; old JSON (no tests) reads the same.
        let old: Claim =
            serde_json::from_str(r#"{"experiment":"e","claim":"c","measured":"m","held":true}"#)
                .unwrap();
        assert_eq!(old.verdict(), Verdict::Held);
        let round: Claim =
            serde_json::from_str(&serde_json::to_string(&straddles).unwrap()).unwrap();
        assert_eq!(round.tests, straddles.tests);
        assert_eq!(round.verdict(), Verdict::Inconclusive);
        assert!(
            straddles.tests[1]
                .describe()
                .contains("[0.500, 3.00] (95 %, 3 seeds; holds if > 1.00)"),
            "{}",
            straddles.tests[1].describe()
        );
    }
}
