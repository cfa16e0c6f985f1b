//! `noise` (thesis 5.5): the 2-dof cosine experiment with zero-mean Gaussian noise on the
//! measured q, qd and qdd at several levels, everything else fixed and seeded (the same
//! trajectories, budgets, model settings and seeds at every level; the noise's standard
//! normals come from the run seed, so a level scales the same draws).
//!
//! The learners train on what the noisy sensors recorded. The PD feedback reads the true
//! state, so the noise reaches the tracking only through the learned feed-forward; but the
//! tracking error is computed from the measured positions, which adds samples x joints x
//! sigma_q^2 in expectation (the noise is independent of the true error). That floor is
//! subtracted from every error, so a level's error is the tracking the model achieved.
//! The test trajectories are the robot's held-out test cosines cos_4 and cos_5 (other
//! frequencies on the same joints, never trained on, and apart from the tuning cosines
//! cos_2 and cos_3; until 2026-12-24 the test set was cos_2, cos_3, which `--tune` also
//! scored rates on).
use super::common::learner;
use super::friction_prior::{cosine_runs, CosineJob};
use super::online::{learners_learned, COSINES};
use super::plot::{self, colors, Panel, Series};
use super::report::{Claim, Test};
use super::row::Row;
use super::splits::NOISE_TEST;
use super::stats::{
    band_point, by_seed, mean, median, median_at as med, paired_bootstrap, sig, Criterion,
};
use super::Ctx;
use anyhow::{bail, Result};
use delan_control::controller::Phase;
use delan_control::{NoiseSpec, OnlineReport, PlantConfig};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The profile's `[noise]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// Passes over cos_0 and cos_1.
    pub iterations: usize,
    /// Standard deviations per level (the same length, at least 4, the first 0): q in rad,
    /// qd in rad/s, qdd in rad/s^2.
    pub q_std: Vec<f64>,
    pub qd_std: Vec<f64>,
    pub qdd_std: Vec<f64>,
}

impl Settings {
    /// Rejects settings the experiment cannot run or judge with, naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.iterations == 0 {
            bail!("noise.iterations must be at least 1");
        }
        let n = self.q_std.len();
        if n < 4 || self.qd_std.len() != n || self.qdd_std.len() != n {
            bail!(
                "noise.q_std, qd_std and qdd_std must list the same number (>= 4) of levels, got {}, {}, {}",
                n,
                self.qd_std.len(),
                self.qdd_std.len()
            );
        }
        for (field, v) in [
            ("q_std", &self.q_std),
            ("qd_std", &self.qd_std),
            ("qdd_std", &self.qdd_std),
        ] {
            if v.iter().any(|x| !(x.is_finite() && *x >= 0.0)) || v[0] != 0.0 {
                bail!("noise.{field} must be finite, non-negative and start at 0, got {v:?}");
            }
        }
        if (1..n).any(|i| self.q_std[i] == 0.0 && self.qd_std[i] == 0.0 && self.qdd_std[i] == 0.0) {
            bail!("noise: only the first level may be noise-free");
        }
        Ok(())
    }

    fn spec(&self, level: usize) -> Option<NoiseSpec> {
        (level > 0).then(|| NoiseSpec {
            q_std: self.q_std[level],
            qd_std: self.qd_std[level],
            qdd_std: self.qdd_std[level],
        })
    }
}

/// One run at one noise level.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct NoiseRun {
    pub model: String,
    pub level: usize,
    pub seed: u64,
    /// Test-phase label -> tracking error as measured (noisy positions).
    pub measured: BTreeMap<String, f64>,
    /// Label -> the expected noise floor, samples x joints x sigma_q^2.
    pub floor: BTreeMap<String, f64>,
    /// Mean over the held-out cosines of measured - floor.
    pub test: f64,
    /// The same over the training cosines, executed again after training.
    pub train: f64,
    pub wall_seconds: f64,
}

/// The `noise` experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Noise {
    pub settings: Settings,
    pub seeds: usize,
    pub runs: Vec<NoiseRun>,
}

const MODELS: [Row; 4] = [Row::Pd, Row::Rne, Row::Ffnn, Row::Delan];

/// Floors of every test-phase execution of `report`: samples x joints x sigma_q^2.
fn floors(report: &OnlineReport, n_dof: usize, q_std: f64) -> BTreeMap<String, f64> {
    report
        .executions
        .iter()
        .filter(|e| e.phase == Phase::Test)
        .map(|e| (e.label.clone(), (e.samples * n_dof) as f64 * q_std * q_std))
        .collect()
}

/// Mean over `labels` of measured - floor.
fn corrected(
    measured: &BTreeMap<String, f64>,
    floor: &BTreeMap<String, f64>,
    labels: &[String],
) -> f64 {
    mean(
        &labels
            .iter()
            .map(|l| {
                measured.get(l).copied().unwrap_or(f64::NAN) - floor.get(l).copied().unwrap_or(0.0)
            })
            .collect::<Vec<_>>(),
    )
}

/// PD and RNE once per level, DeLaN and the FF-NN per level and seed.
pub fn run(ctx: &Ctx) -> Result<Noise> {
    let s = ctx.profile.noise.clone();
    s.validate()?;
    // Every row at its own learner and rate (PD and RNE learn nothing; theirs is unused).
    let learners: BTreeMap<&Row, _> = MODELS
        .iter()
        .map(|m| Ok((m, learner(&ctx.catalog, &ctx.profile, "two-link", m)?)))
        .collect::<Result<_>>()?;
    let mut jobs = Vec::new();
    for level in 0..s.q_std.len() {
        let plant = PlantConfig {
            noise: s.spec(level),
            ..PlantConfig::default()
        };
        let job = |model: Row, seed: u64| CosineJob {
            key: format!("{model}#{level}"),
            model: model.kind().expect("fixed names"),
            learner: learners[&model].clone(),
            plant: plant.clone(),
            seed,
        };
        jobs.push(job(Row::Pd, 0));
        jobs.push(job(Row::Rne, 0));
        for seed in 0..ctx.profile.seeds as u64 {
            jobs.push(job(Row::Ffnn, seed));
            jobs.push(job(Row::Delan, seed));
        }
    }
    let test: Vec<String> = NOISE_TEST.map(String::from).to_vec();
    let train: Vec<String> = COSINES.map(String::from).to_vec();
    let out = cosine_runs(
        ctx,
        "online runs with sensor noise",
        "two-link",
        s.iterations,
        &test,
        &jobs,
    )?;
    let runs = out
        .into_iter()
        .zip(&jobs)
        .map(|((run, report), job)| {
            let (model, level) = job.key.split_once('#').expect("key model#level");
            let level: usize = level.parse().expect("level index");
            let floor = floors(&report, 2, s.q_std[level]);
            let mut measured = report.test.per_trajectory.clone();
            measured.extend(report.train.per_trajectory.clone());
            NoiseRun {
                model: model.into(),
                level,
                seed: run.seed,
                test: corrected(&measured, &floor, &test),
                train: corrected(&measured, &floor, &train),
                measured,
                floor,
                wall_seconds: run.wall_seconds,
            }
        })
        .collect();
    Ok(Noise {
        settings: s,
        seeds: ctx.profile.seeds,
        runs,
    })
}

fn values(n: &Noise, model: &Row, level: usize, field: fn(&NoiseRun) -> f64) -> Vec<f64> {
    n.runs
        .iter()
        .filter(|r| r.model == *model && r.level == level)
        .map(field)
        .collect()
}

fn median_at(n: &Noise, model: &Row, level: usize, field: fn(&NoiseRun) -> f64) -> f64 {
    median(&values(n, model, level, field))
}

fn levels(n: &Noise) -> usize {
    n.settings.q_std.len()
}

/// Test error over the noise level per model, and each learner's error relative to its
/// noise-free one.
pub fn plot(n: &Noise, path: &Path) -> Result<()> {
    let x = |l: usize| l as f64;
    let abs = MODELS
        .iter()
        .map(|m| {
            let pts: Vec<_> = (0..levels(n))
                .map(|l| band_point(x(l), &values(n, m, l, |r| r.test)))
                .collect();
            let s = Series::line(
                plot::row_label(m),
                colors::row(m),
                pts.iter().map(|p| (p.0, p.1.max(1e-9))).collect(),
            )
            .with_markers();
            if !m.learns() {
                s.dashed()
            } else {
                s.with_band(
                    pts.iter()
                        .map(|p| (p.0, p.2.max(1e-9), p.3.max(1e-9)))
                        .collect(),
                )
            }
        })
        .collect();
    let rel = [Row::Ffnn, Row::Delan]
        .iter()
        .map(|m| {
            let e0 = median_at(n, m, 0, |r| r.test);
            Series::line(
                plot::row_label(m),
                colors::row(m),
                (0..levels(n))
                    .map(|l| (x(l), median_at(n, m, l, |r| r.test) / e0))
                    .collect(),
            )
            .with_markers()
        })
        .collect();
    let s = &n.settings;
    let legend = (0..levels(n))
        .map(|l| format!("{l}: {}/{}/{}", s.q_std[l], s.qd_std[l], s.qdd_std[l]))
        .collect::<Vec<_>>()
        .join(", ");
    plot::line_figure(
        path,
        &format!(
            "2-dof cosines with sensor noise (std of q rad / qd rad/s / qdd rad/s^2 per level: {legend}); median, 5-95 % of {} runs",
            n.seeds
        ),
        &[
            Panel {
                title: "held-out cos_4, cos_5: tracking error minus the noise floor".into(),
                x_label: "noise level".into(),
                y_label: "tracking error, rad^2".into(),
                log_y: true,
                series: abs,
                ..Panel::default()
            },
            Panel {
                title: "relative to the noise-free level (median)".into(),
                x_label: "noise level".into(),
                y_label: "error / error at level 0".into(),
                log_y: true,
                series: rel,
                ..Panel::default()
            },
        ],
        2,
        (820, 540),
    )
}

/// DeLaN's error grows less with the noise than the FF-NN's, at every noisy level; gated on
/// both learners beating PD-only on their training cosines at every level.
pub fn claims(n: &Noise) -> Vec<Claim> {
    let mut failures = Vec::new();
    for l in 0..levels(n) {
        let learned = [("DeLaN", Row::Delan), ("FF-NN", Row::Ffnn)].map(|(name, m)| {
            (
                format!("{name} (level {l})"),
                median_at(n, &m, l, |r| r.train),
            )
        });
        if let Some(why) = learners_learned(
            median_at(n, &Row::Pd, l, |r| r.train),
            &learned,
            "at the same level",
        ) {
            failures.push(why);
        }
    }
    let gate = (!failures.is_empty()).then(|| failures.join("; "));
    let ratio = |m: &Row, l: usize| median_at(n, m, l, |r| r.test) / median_at(n, m, 0, |r| r.test);
    let rows: Vec<(usize, f64, f64)> = (1..levels(n))
        .map(|l| (l, ratio(&Row::Delan, l), ratio(&Row::Ffnn, l)))
        .collect();
    let detail = rows
        .iter()
        .map(|(l, d, f)| format!("level {l}: DeLaN {d:.2}x, FF-NN {f:.2}x"))
        .collect::<Vec<_>>()
        .join("; ");
    // Per level, DeLaN's growth over the FF-NN's: growth is each learner's median test error
    // at the level over its noise-free one, both over the same resampled seeds.
    let test = |m: &Row, l: usize| per_seed(n, m, l, |r| r.test);
    let (d, f): (Vec<_>, Vec<_>) = (0..levels(n))
        .map(|l| (test(&Row::Delan, l), test(&Row::Ffnn, l)))
        .unzip();
    let growth = |v: &[Vec<f64>], l: usize, pick: &[usize]| med(&v[l], pick) / med(&v[0], pick);
    let tests = (1..levels(n))
        .map(|l| {
            Test::new(
                format!("DeLaN / FF-NN growth at level {l}"),
                paired_bootstrap(n.seeds, |pick| growth(&d, l, pick) / growth(&f, l, pick)),
                Criterion::AtMost(1.0),
            )
        })
        .collect::<Vec<_>>();
    let claim = "DeLaN handles sensor noise better than the FF-NN: its tracking error grows less with the noise level (5.5)";
    let measured = format!(
        "median over {} runs of the held-out cosines' error minus the noise floor, relative to the noise-free level (DeLaN {}, FF-NN {}): {detail} (held if DeLaN's growth is at most the FF-NN's at every noisy level)",
        n.seeds,
        sig(median_at(n, &Row::Delan, 0, |r| r.test)),
        sig(median_at(n, &Row::Ffnn, 0, |r| r.test)),
    );
    Claim::gated(vec![Claim::judged("noise", claim, measured, tests)], gate)
}

/// `field` of `model`'s run at `level` per seed, in seed order (NaN for a missing run), so
/// the bootstrap can pair the rows by seed.
fn per_seed(n: &Noise, model: &Row, level: usize, field: fn(&NoiseRun) -> f64) -> Vec<f64> {
    by_seed(n.seeds, |seed| {
        n.runs
            .iter()
            .find(|r| r.model == *model && r.level == level && r.seed == seed)
            .map(field)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reproduce::report::assert_measured;

    fn settings() -> Settings {
        Settings {
            iterations: 1,
            q_std: vec![0.0, 1e-3, 3e-3, 1e-2],
            qd_std: vec![0.0, 1e-2, 3e-2, 1e-1],
            qdd_std: vec![0.0, 0.1, 0.3, 1.0],
        }
    }

    /// Runs with these (train, test) errors per model and level, three seeds each.
    fn noise(errors: &[(Row, [(f64, f64); 4])]) -> Noise {
        let runs = errors
            .iter()
            .flat_map(|(m, per_level)| {
                per_level
                    .iter()
                    .enumerate()
                    .flat_map(move |(level, &(train, test))| {
                        (0..3).map(move |seed| NoiseRun {
                            model: m.to_string(),
                            level,
                            seed,
                            measured: BTreeMap::new(),
                            floor: BTreeMap::new(),
                            test,
                            train,
                            wall_seconds: 0.0,
                        })
                    })
            })
            .collect();
        Noise {
            settings: settings(),
            seeds: 3,
            runs,
        }
    }

    const PD: [(f64, f64); 4] = [(100.0, 100.0); 4];

    #[test]
    fn delan_degrading_less_holds_and_more_does_not() {
        let ok = noise(&[
            (Row::Pd, PD),
            (Row::Delan, [(1.0, 2.0), (1.0, 2.2), (1.0, 3.0), (2.0, 4.0)]),
            (Row::Ffnn, [(1.0, 1.0), (1.0, 1.5), (1.0, 2.0), (2.0, 3.0)]),
        ]);
        let c = claims(&ok);
        assert!(c[0].held && c[0].set_up_failed.is_none(), "{c:?}");
        assert_measured(&c[0], "level 3: DeLaN 2.00x, FF-NN 3.00x");
        // DeLaN worse at one level (level 2: 2.5x against 2.0x) is not held.
        let bad = noise(&[
            (Row::Pd, PD),
            (Row::Delan, [(1.0, 2.0), (1.0, 2.2), (1.0, 5.0), (2.0, 4.0)]),
            (Row::Ffnn, [(1.0, 1.0), (1.0, 1.5), (1.0, 2.0), (2.0, 3.0)]),
        ]);
        let c = claims(&bad);
        assert!(!c[0].held && c[0].set_up_failed.is_none(), "{c:?}");
    }

    #[test]
    fn a_learner_worse_than_pd_at_any_level_fails_the_set_up() {
        let bad = noise(&[
            (Row::Pd, PD),
            (
                Row::Delan,
                [(1.0, 2.0), (1.0, 2.2), (1.0, 3.0), (150.0, 4.0)],
            ),
            (Row::Ffnn, [(1.0, 1.0), (1.0, 1.5), (1.0, 2.0), (2.0, 3.0)]),
        ]);
        let c = claims(&bad);
        let why = c[0].set_up_failed.as_ref().expect("set-up failed");
        assert!(!c[0].held);
        assert!(why.contains("DeLaN (level 3) 150 >= PD-only 100"), "{why}");
    }

    #[test]
    fn the_noise_floor_is_samples_times_joints_times_variance() {
        let measured = BTreeMap::from([("cos_4".to_string(), 10.0), ("cos_5".to_string(), 20.0)]);
        let floor = BTreeMap::from([("cos_4".to_string(), 4.0), ("cos_5".to_string(), 4.0)]);
        let labels = NOISE_TEST.map(String::from);
        assert_eq!(corrected(&measured, &floor, &labels), 11.0);
    }

    #[test]
    fn settings_are_checked() {
        assert!(settings().validate().is_ok());
        let mut three = settings();
        three.q_std.pop();
        three.qd_std.pop();
        three.qdd_std.pop();
        let mut noisy_first = settings();
        noisy_first.q_std[0] = 1e-3;
        let mut ragged = settings();
        ragged.qdd_std.push(2.0);
        let mut silent = settings();
        silent.q_std[2] = 0.0;
        silent.qd_std[2] = 0.0;
        silent.qdd_std[2] = 0.0;
        for bad in [three, noisy_first, ragged, silent] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
