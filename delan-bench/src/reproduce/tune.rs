//! `delan reproduce --tune ROBOT`: the online learning rate of each learned row (the DeLaN
//! rows and the FF-NN), chosen on validation trajectories that neither training nor any
//! test uses. On both robots the online experiments train on cos_0 and cos_1 and test on
//! the same cosines at higher speeds; the robots' cos_2 and cos_3 (other frequencies on the
//! same joints, [`delan_control::robots`]) are the validation set.
//!
//! Each (row, rate, seed) is one lockstep online run with the profile's cosine budget
//! (`cosine_iterations` passes, `online_steps` per trajectory) on the plant of the robot's
//! cosine experiment (the nominal 2-dof arm; the WAM's `wam-like`). Its score is the mean
//! thesis tracking error over the validation cosines at 1x; a rate's score is the median
//! over seeds, and the lowest wins. A win at the grid's edge extends that row's grid by a
//! half-decade beyond it, at most [`EXTENSIONS`] times. The result is written to `--out` as
//! `tune-<robot>.json` (every score) and printed as the profile's `[tuned.<robot>]` table;
//! a profile that cites it (the JSON committed beside it in `delan-bench/profiles/tuned/`)
//! runs each row at its chosen rate in every experiment on that robot.
use super::common::learner_untuned;
use super::common::online;
use super::online::{kind, label, learned_rows, COSINES};
use super::row::Row;
use super::splits::TUNE_VALIDATION;
use super::stats::{mean, median};
use super::{Ctx, Profile};
use anyhow::{bail, Result};
use delan_control::{Clock, OnlineConfig, TrajectoryKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The profile's `[tune]` table: the grid and the runs per rate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// Learning rates tried for every learned row.
    pub lrs: Vec<f64>,
    /// Seeds per (row, rate).
    pub seeds: usize,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            lrs: vec![1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2],
            seeds: 3,
        }
    }
}

impl Settings {
    /// Rejects an empty grid, a rate that is not positive and finite, and zero seeds.
    pub fn validate(&self) -> Result<()> {
        if self.lrs.is_empty() || self.lrs.iter().any(|l| !(l.is_finite() && *l > 0.0)) {
            bail!("tune.lrs must be positive learning rates, at least one");
        }
        if self.seeds == 0 {
            bail!("tune.seeds must be at least 1");
        }
        Ok(())
    }
}

/// What `--tune` found: every score, and the rate chosen per row.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tuned {
    pub robot: String,
    pub profile: String,
    pub train: Vec<String>,
    pub validation: Vec<String>,
    pub iterations: usize,
    pub steps_per_trajectory: usize,
    pub seeds: usize,
    /// row -> one entry per rate of the grid.
    pub scores: BTreeMap<String, Vec<Score>>,
    /// row -> the rate with the lowest median validation error.
    pub chosen: BTreeMap<String, f64>,
    /// row -> the rates added beyond the grid's edge, in the order they were tried (a
    /// choice at the edge extends the grid; see [`EXTENSIONS`]).
    #[serde(default)]
    pub extended: BTreeMap<String, Vec<f64>>,
}

/// One rate of one row: the validation error of each seed and their median.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Score {
    pub lr: f64,
    pub per_seed: Vec<f64>,
    pub median: f64,
}

/// The rate of each row with the lowest median score (the first on a tie).
pub fn choose(scores: &BTreeMap<String, Vec<Score>>) -> BTreeMap<String, f64> {
    scores
        .iter()
        .filter_map(|(row, s)| {
            s.iter()
                .filter(|s| s.median.is_finite())
                .min_by(|a, b| a.median.total_cmp(&b.median))
                .map(|best| (row.clone(), best.lr))
        })
        .collect()
}

/// Runs the grid on `robot` and writes `tune-<robot>.json` to the output directory.
pub fn run(ctx: &Ctx, robot: &str) -> Result<Tuned> {
    let p = &ctx.profile;
    let s = &p.tune;
    let plant = super::online::cosine_plant(&ctx.catalog, robot)
        .map_err(|e| anyhow::anyhow!("--tune: {e}"))?;
    // The grid's rows by their strings, the keys of the scores in `tune-<robot>.json`.
    let rows: Vec<String> = rows(p, robot).iter().map(Row::to_string).collect();
    let grid = |rows: &[String], lrs: &[f64]| -> Vec<(String, f64, u64)> {
        let mut jobs = Vec::new();
        for row in rows {
            for &lr in lrs {
                for seed in 0..s.seeds as u64 {
                    jobs.push((row.clone(), lr, seed));
                }
            }
        }
        jobs
    };
    let mut jobs = grid(&rows, &s.lrs);
    ctx.runs.begin(&format!("tune-{robot}"));
    let score = |(row, lr, seed): &(String, f64, u64)| -> Result<f64> {
        let row = Row::named(row);
        let mut learner = learner_untuned(&ctx.catalog, p, robot, &row)?;
        learner.training.lr = *lr;
        let cfg = OnlineConfig {
            robot: robot.into(),
            trajectories: TrajectoryKind::Cosine,
            train: COSINES.map(String::from).to_vec(),
            test: TUNE_VALIDATION.iter().map(|c| label(c, 1.0)).collect(),
            model: kind(&row),
            iterations: p.cosine_iterations,
            seed: *seed,
            clock: Clock::Lockstep,
            data: ctx.data_path.clone(),
            learner,
            plant: plant.clone(),
            ..OnlineConfig::default()
        };
        let (report, _, _) = online(&ctx.catalog, &cfg, |_| false, None)?;
        let e: Vec<f64> = report.test.per_trajectory.values().copied().collect();
        // A diverged run scores infinity rather than failing the whole grid.
        Ok(
            if e.len() == TUNE_VALIDATION.len() && e.iter().all(|v| v.is_finite()) {
                mean(&e)
            } else {
                f64::INFINITY
            },
        )
    };
    let what = format!("tuning the online rates on {robot}");
    let mut errors = ctx.par_map(&what, &jobs, score)?;
    let mut scores = tabulate(&jobs, &errors);
    // A choice at the grid's edge says the best rate may lie beyond it: the grid grows by a
    // half-decade on that side, at most EXTENSIONS times, for that row only.
    let mut extended: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for _ in 0..EXTENSIONS {
        let more: Vec<(String, f64, u64)> = choose(&scores)
            .iter()
            .filter_map(|(row, lr)| beyond_edge(&scores[row], *lr).map(|next| (row.clone(), next)))
            .flat_map(|(row, next)| {
                extended.entry(row.clone()).or_default().push(next);
                grid(&[row], &[next])
            })
            .collect();
        if more.is_empty() {
            break;
        }
        errors.extend(ctx.par_map(&format!("{what}, beyond the grid's edge"), &more, score)?);
        jobs.extend(more);
        scores = tabulate(&jobs, &errors);
    }
    ctx.runs.end();
    let tuned = Tuned {
        robot: robot.into(),
        profile: p.name.clone(),
        train: COSINES.map(String::from).to_vec(),
        validation: TUNE_VALIDATION.map(String::from).to_vec(),
        iterations: p.cosine_iterations,
        steps_per_trajectory: p.online_steps,
        seeds: s.seeds,
        chosen: choose(&scores),
        scores,
        extended,
    };
    let path = ctx.out.join(format!("tune-{robot}.json"));
    super::write_json(&path, &tuned)?;
    eprintln!("wrote {}", path.display());
    Ok(tuned)
}

/// Half-decade extensions of the grid allowed per side and row.
pub const EXTENSIONS: usize = 2;

/// Every learned row an experiment runs on `robot` that has a rate of its own (PD and RNE
/// learn nothing; the activation ablation runs at the primary row's rate, so that only its
/// hidden layers differ): the DeLaN rows and the FF-NN, and on the WAM the friction-prior
/// experiment's DeLaN rows.
pub fn rows(p: &Profile, robot: &str) -> Vec<Row> {
    let mut rows = learned_rows(p);
    rows.retain(|r| *r != Row::DelanSoftplus);
    if robot == "wam7" {
        for prior in &p.friction_prior.priors {
            let row = Row::delan(prior);
            if !rows.contains(&row) {
                rows.push(row);
            }
        }
    }
    rows
}

/// The scores of `jobs` (row, rate, seed) from their `errors`, per row and rate in grid
/// order, each with its median over seeds.
fn tabulate(jobs: &[(String, f64, u64)], errors: &[f64]) -> BTreeMap<String, Vec<Score>> {
    let mut scores: BTreeMap<String, Vec<Score>> = BTreeMap::new();
    for ((row, lr, _), e) in jobs.iter().zip(errors) {
        let list = scores.entry(row.clone()).or_default();
        match list.iter_mut().find(|s| s.lr == *lr) {
            Some(s) => s.per_seed.push(*e),
            None => list.push(Score {
                lr: *lr,
                per_seed: vec![*e],
                median: f64::NAN,
            }),
        }
    }
    for list in scores.values_mut() {
        list.sort_by(|a, b| a.lr.total_cmp(&b.lr));
        for s in list.iter_mut() {
            s.median = median(&s.per_seed);
        }
    }
    scores
}

/// The next half-decade rate beyond the edge of `scores`' rates when `chosen` is the
/// lowest or highest of them (1e-4 -> 3e-5, 3e-2 -> 1e-1); None for an interior choice.
pub fn beyond_edge(scores: &[Score], chosen: f64) -> Option<f64> {
    let lo = scores.iter().map(|s| s.lr).fold(f64::INFINITY, f64::min);
    let hi = scores
        .iter()
        .map(|s| s.lr)
        .fold(f64::NEG_INFINITY, f64::max);
    if lo == hi {
        return None;
    }
    let step = |lr: f64, dir: f64| {
        // Half-decades: 10^(k/2) rounded to one significant digit (1, 3, 10, 30, ...).
        let k = (2.0 * lr.log10()).round() + dir;
        // Through the one-digit decimal form, so the rate is the literal a profile would
        // write (3e-5, not 3.0000000000000004e-5).
        format!("{:.0e}", 10f64.powf(k / 2.0))
            .parse::<f64>()
            .expect("a formatted float parses")
    };
    if chosen == lo {
        Some(step(lo, -1.0))
    } else if chosen == hi {
        Some(step(hi, 1.0))
    } else {
        None
    }
}

/// The profile table that makes the experiments use `t`'s rates.
pub fn toml_table(t: &Tuned) -> String {
    let mut s = format!(
        "# chosen by `delan reproduce --profile {} --tune {}` on {} (see tuned/{}-{}.json)\n[tuned.{}]\n",
        t.profile,
        t.robot,
        t.validation.join(", "),
        t.profile,
        t.robot,
        t.robot
    );
    for (row, lr) in &t.chosen {
        let note = match t.extended.get(row) {
            Some(more) => {
                let edge = t.scores[row].first().map(|s| s.lr) == Some(*lr)
                    || t.scores[row].last().map(|s| s.lr) == Some(*lr);
                format!(
                    "  # the grid was extended to {}{}",
                    more.iter()
                        .map(|r| format!("{r:e}"))
                        .collect::<Vec<_>>()
                        .join(", "),
                    if edge { "; still at its edge" } else { "" }
                )
            }
            None => String::new(),
        };
        s.push_str(&format!("{row} = {lr:e}{note}\n"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use delan_control::Catalog;

    fn score(lr: f64, median: f64) -> Score {
        Score {
            lr,
            per_seed: vec![median],
            median,
        }
    }

    #[test]
    fn the_lowest_median_wins_and_a_diverged_rate_never_does() {
        let scores = BTreeMap::from([
            (
                "delan".to_string(),
                vec![score(1e-3, 50.0), score(1e-2, 20.0), score(3e-2, 30.0)],
            ),
            (
                "ffnn".to_string(),
                vec![
                    score(1e-3, f64::INFINITY),
                    score(1e-2, f64::NAN),
                    score(3e-2, 9.0),
                ],
            ),
            ("broken".to_string(), vec![score(1e-3, f64::NAN)]),
        ]);
        let c = choose(&scores);
        assert_eq!(c.get("delan"), Some(&1e-2));
        assert_eq!(c.get("ffnn"), Some(&3e-2));
        assert_eq!(c.get("broken"), None);
    }

    #[test]
    fn a_tuned_rate_replaces_the_robots_for_its_robot_and_row_only() {
        let mut p = super::super::Profile::named("test").unwrap();
        p.tuned
            .insert("wam7".into(), BTreeMap::from([("delan".into(), 4e-3)]));
        let lr = |robot: &str, row: &Row| {
            super::super::common::learner(&Catalog::builtin(), &p, robot, row)
                .unwrap()
                .training
                .lr
        };
        let default = |robot: &str| Catalog::builtin().robot(robot).unwrap().learner.training.lr;
        assert_eq!(lr("wam7", &Row::Delan), 4e-3);
        assert_eq!(lr("wam7", &Row::Ffnn), default("wam7"));
        assert_eq!(lr("two-link", &Row::Delan), default("two-link"));
    }

    #[test]
    fn a_choice_at_the_edge_extends_the_grid_by_a_half_decade() {
        let grid: Vec<Score> = [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2]
            .iter()
            .map(|&lr| score(lr, 1.0))
            .collect();
        assert_eq!(beyond_edge(&grid, 1e-4), Some(3e-5));
        assert_eq!(beyond_edge(&grid, 3e-2), Some(1e-1));
        assert_eq!(beyond_edge(&grid, 1e-3), None);
        let mut wider = grid.clone();
        wider.insert(0, score(3e-5, 1.0));
        assert_eq!(beyond_edge(&wider, 3e-5), Some(1e-5));
        assert_eq!(beyond_edge(&[score(1e-3, 1.0)], 1e-3), None);
    }

    #[test]
    fn every_learned_row_of_a_robot_is_tuned() {
        let p = super::super::Profile::named("quick").unwrap();
        let two = rows(&p, "two-link");
        assert!(two.contains(&Row::Delan) && two.contains(&Row::Ffnn));
        let wam = rows(&p, "wam7");
        for prior in &p.friction_prior.priors {
            assert!(wam.contains(&Row::delan(prior)), "{wam:?}");
        }
        // The activation ablation runs (quick has it) but takes the primary row's rate.
        assert!(p.activation_ablation);
        assert!(!two.contains(&Row::DelanSoftplus) && !wam.contains(&Row::DelanSoftplus));
        // No row twice.
        let mut unique = wam.clone();
        unique.dedup();
        assert_eq!(unique.len(), wam.len());
    }

    /// Issue 32 defect 10: an unknown `[tuned.<robot>]` row (a misspelt one would run at
    /// the robot's rate unnoticed) is an error naming it and the robot's learned rows.
    #[test]
    fn an_unknown_tuned_row_is_refused_naming_the_known_ones() {
        let mut p = super::super::Profile::named("quick").unwrap();
        assert!(p.validate().is_ok());
        p.tuned
            .get_mut("two-link")
            .unwrap()
            .insert("delan-enrgy".into(), 1e-3);
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("tuned.two-link.delan-enrgy"), "{e}");
        for row in rows(&p, "two-link") {
            assert!(e.contains(&row.to_string()), "{row} not listed: {e}");
        }
        // Through the profile file as well.
        let text = super::super::PROFILES[0]
            .1
            .replace("[tuned.wam7]\n", "[tuned.wam7]\nfnn = 1e-2\n");
        let e = toml::from_str::<super::super::Profile>(&text)
            .unwrap()
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("tuned.wam7.fnn") && e.contains("ffnn"), "{e}");
    }

    #[test]
    fn settings_are_checked() {
        assert!(Settings::default().validate().is_ok());
        for bad in [
            Settings {
                lrs: vec![],
                ..Settings::default()
            },
            Settings {
                lrs: vec![1e-3, -1.0],
                ..Settings::default()
            },
            Settings {
                seeds: 0,
                ..Settings::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn the_table_names_its_source_and_every_row() {
        let t = Tuned {
            robot: "wam7".into(),
            profile: "quick".into(),
            train: vec!["cos_0".into(), "cos_1".into()],
            validation: TUNE_VALIDATION.map(String::from).to_vec(),
            iterations: 1,
            steps_per_trajectory: 1,
            seeds: 1,
            scores: BTreeMap::new(),
            chosen: BTreeMap::from([("delan".into(), 3e-3), ("ffnn".into(), 1e-2)]),
            extended: BTreeMap::new(),
        };
        let text = toml_table(&t);
        assert!(
            text.contains("[tuned.wam7]\ndelan = 3e-3\nffnn = 1e-2\n"),
            "{text}"
        );
        assert!(text.contains("tuned/quick-wam7.json"), "{text}");
        #[derive(Deserialize)]
        struct P {
            tuned: BTreeMap<String, BTreeMap<String, f64>>,
        }
        let p: P = toml::from_str(&text).unwrap();
        assert_eq!(p.tuned["wam7"]["delan"], 3e-3);
    }
}
