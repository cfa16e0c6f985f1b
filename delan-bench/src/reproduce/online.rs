//! The online experiments: `online-characters` (thesis 4.2.2, figs. 4.3, 4.4 a, 4.8),
//! `cosine-extrapolation` (4.2.3, fig. 4.5 a-b) and `wam-cosine` (4.3.1, fig. 4.5 c-d).
//!
//! All runs use the lockstep clock, so every number is reproducible from its seed; the
//! learner trains a fixed number of gradient steps after each executed training trajectory,
//! the lockstep stand-in for a trainer that runs while the robot moves.
use super::common::{online, two_link_task_space, KeptExecution};
use super::plot::{self, colors, BoxGroup, BoxPanel, Panel, PathPanel, Series};
use super::report::Claim;
use super::stats::{band_point, mean, median, sig};
use super::{common::choose, Ctx, Profile};
use anyhow::Result;
use delan_control::{Clock, LearnerConfig, ModelKind, OnlineConfig, PlantConfig, TrajectoryKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

const MODELS: [&str; 4] = ["pd", "rne", "ffnn", "delan"];
/// Path samples kept per figure trajectory: every 10th control step (50 Hz).
const PATH_STRIDE: usize = 10;

fn kind(model: &str) -> ModelKind {
    model.parse().expect("model names are fixed")
}

/// The online learner of the experiments: the crate's defaults with the profile's budget.
fn learner(p: &Profile, robot: &str) -> LearnerConfig {
    LearnerConfig {
        steps_per_trajectory: Some(p.online_steps),
        ..delan_control::robots::get(robot)
            .expect("the experiments' robots are bundled")
            .learner
            .clone()
    }
}

/// One run of `online-characters`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CharacterRun {
    pub model: String,
    /// Training characters (none for PD and RNE, which learn nothing).
    pub n: usize,
    pub seed: u64,
    pub train: Vec<String>,
    /// Test character -> the thesis' tracking error.
    pub test: BTreeMap<String, f64>,
    pub test_mean: f64,
    /// Mean over the training characters, executed again after training.
    pub train_mean: f64,
    pub wall_seconds: f64,
}

/// Desired and executed task-space path of one test character (tip y, z in m).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskPath {
    pub model: String,
    pub n: usize,
    pub label: String,
    pub desired: Vec<[f64; 2]>,
    pub executed: Vec<[f64; 2]>,
}

/// The `online-characters` experiment: every run and seed 0's task-space paths.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Characters {
    pub sizes: Vec<usize>,
    pub seeds: usize,
    pub test: Vec<String>,
    pub iterations: usize,
    pub steps_per_trajectory: usize,
    pub character_duration: f64,
    pub runs: Vec<CharacterRun>,
    /// Seed 0's test paths of every model and size.
    pub paths: Vec<TaskPath>,
}

fn paths_of(model: &str, n: usize, kept: &[KeptExecution]) -> Result<Vec<TaskPath>> {
    let arm = delan_control::robots::get("two-link")?.model()?;
    kept.iter()
        .map(|k| {
            Ok(TaskPath {
                model: model.into(),
                n,
                label: k.label.clone(),
                desired: two_link_task_space(&arm, &k.q_des, PATH_STRIDE)?,
                executed: two_link_task_space(&arm, &k.q, PATH_STRIDE)?,
            })
        })
        .collect()
}

/// PD and RNE once, DeLaN and the FF-NN per training-set size and seed.
pub fn characters(ctx: &Ctx) -> Result<Characters> {
    let p = &ctx.profile;
    let all: Vec<String> = ctx.data.labels().into_iter().map(String::from).collect();
    for t in &p.online_test {
        anyhow::ensure!(
            all.contains(t),
            "test character '{t}' is not in the dataset"
        );
    }
    let pool: Vec<String> = all
        .iter()
        .filter(|l| !p.online_test.contains(l))
        .cloned()
        .collect();
    // (model, n, seed): the fixed models once, the learned ones per size and seed.
    let mut jobs: Vec<(&str, usize, u64)> = vec![("pd", 0, 0), ("rne", 0, 0)];
    for &n in &p.online_sizes {
        anyhow::ensure!(
            (1..=pool.len()).contains(&n),
            "{n} training characters: only {} are not test characters",
            pool.len()
        );
        for seed in 0..p.seeds as u64 {
            for m in ["delan", "ffnn"] {
                jobs.push((m, n, seed));
            }
        }
    }
    let base = OnlineConfig::default();
    let out = ctx.par_map("online runs on characters", &jobs, |&(model, n, seed)| {
        let train = if n == 0 {
            Vec::new()
        } else {
            choose(&pool, n, seed)
        };
        let cfg = OnlineConfig {
            robot: "two-link".into(),
            trajectories: TrajectoryKind::Characters,
            train: train.clone(),
            test: p.online_test.clone(),
            model: kind(model),
            iterations: p.online_iterations,
            seed,
            clock: Clock::Lockstep,
            data: ctx.data_path.clone(),
            learner: learner(p, "two-link"),
            ..base.clone()
        };
        let (report, kept, _) = online(&cfg, move |_| seed == 0, None)?;
        let paths = paths_of(model, n, &kept)?;
        Ok((
            CharacterRun {
                model: model.into(),
                n,
                seed,
                train,
                test_mean: report.test.tracking_error,
                test: report.test.per_trajectory.clone(),
                train_mean: report.train.tracking_error,
                wall_seconds: report.wall_seconds,
            },
            paths,
        ))
    })?;
    let (runs, paths): (Vec<_>, Vec<_>) = out.into_iter().unzip();
    Ok(Characters {
        sizes: p.online_sizes.clone(),
        seeds: p.seeds,
        test: p.online_test.clone(),
        iterations: p.online_iterations,
        steps_per_trajectory: p.online_steps,
        character_duration: base.character.duration,
        runs,
        paths: paths.into_iter().flatten().collect(),
    })
}

fn runs_of<'a>(
    c: &'a Characters,
    model: &'a str,
    n: usize,
) -> impl Iterator<Item = &'a CharacterRun> {
    c.runs
        .iter()
        .filter(move |r| r.model == model && (r.n == n || !kind(model).is_learned()))
}

/// Figure 4.3 (box plots per test character), 4.4 a (mean over test characters) and 4.8
/// (task-space paths), side by side in three files: `<name>.png`, `<name>-mean.png`,
/// `<name>-paths.png`.
pub fn plot_characters(c: &Characters, path: &Path) -> Result<()> {
    let boxes: Vec<BoxPanel> = c
        .sizes
        .iter()
        .map(|&n| BoxPanel {
            title: format!("n = {n} training characters"),
            y_label: "tracking error, rad^2".into(),
            x_label: "test character".into(),
            categories: c.test.clone(),
            groups: MODELS
                .iter()
                .map(|m| BoxGroup {
                    name: plot::model_label(m).into(),
                    color: colors::model(m),
                    values: c
                        .test
                        .iter()
                        .map(|l| {
                            runs_of(c, m, n)
                                .filter_map(|r| r.test.get(l).copied())
                                .collect()
                        })
                        .collect(),
                })
                .collect(),
        })
        .collect();
    plot::box_figure(
        path,
        &format!(
            "Online tracking error per test character over {} runs (thesis fig. 4.3)",
            c.seeds
        ),
        &boxes,
        2,
        (820, 480),
    )?;

    let stem = path.with_extension("");
    let series = MODELS
        .iter()
        .map(|m| {
            let pts: Vec<(f64, f64, f64, f64)> = c
                .sizes
                .iter()
                .map(|&n| {
                    let v: Vec<f64> = runs_of(c, m, n).map(|r| r.test_mean).collect();
                    band_point(n as f64, &v)
                })
                .collect();
            let mut s = Series::line(
                plot::model_label(m),
                colors::model(m),
                pts.iter().map(|x| (x.0, x.1)).collect(),
            )
            .with_markers();
            if kind(m).is_learned() {
                s = s.with_band(pts.iter().map(|x| (x.0, x.2, x.3)).collect());
            } else {
                s = s.dashed();
            }
            s
        })
        .collect();
    plot::line_figure(
        &with_suffix(&stem, "-mean.png"),
        &format!(
            "Mean tracking error over the test characters, median and 5-95 % of {} runs (fig. 4.4 a)",
            c.seeds
        ),
        &[Panel {
            title: format!("test characters {}", c.test.join(", ")),
            x_label: "training characters n".into(),
            y_label: "tracking error, rad^2".into(),
            log_y: true,
            series,
            ..Panel::default()
        }],
        1,
        (1100, 620),
    )?;

    let mut rows = Vec::new();
    let mut row = |label: String, model: &str, n: usize| {
        let panels: Vec<PathPanel> = c
            .test
            .iter()
            .filter_map(|l| {
                c.paths
                    .iter()
                    .find(|p| p.model == model && p.n == n && &p.label == l)
            })
            .map(|p| PathPanel {
                title: format!("'{}'", p.label),
                desired: p.desired.iter().map(|x| (x[0], x[1])).collect(),
                executed: p.executed.iter().map(|x| (x[0], x[1])).collect(),
            })
            .collect();
        rows.push((label, panels));
    };
    row("RNE".into(), "rne", 0);
    row("PD only".into(), "pd", 0);
    for m in ["ffnn", "delan"] {
        for &n in &c.sizes {
            row(format!("{}, n = {n}", plot::model_label(m)), m, n);
        }
    }
    plot::path_figure(
        &with_suffix(&stem, "-paths.png"),
        "Test characters in task space, seed 0 (thesis fig. 4.8)",
        &rows,
        ("y", "z"),
        190,
    )
}

fn with_suffix(stem: &Path, suffix: &str) -> std::path::PathBuf {
    let mut s = stem.as_os_str().to_owned();
    s.push(suffix);
    s.into()
}

/// The median over runs of `model` at training-set size `n` of one field of the run.
fn median_of(c: &Characters, model: &str, n: usize, field: fn(&CharacterRun) -> f64) -> f64 {
    median(&runs_of(c, model, n).map(field).collect::<Vec<_>>())
}

fn median_test(c: &Characters, model: &str, n: usize) -> f64 {
    median_of(c, model, n, |r| r.test_mean)
}

/// The online claims' precondition: a learner that did not learn is a failed set-up, not
/// a verdict. Every learned model's median error on its own training trajectories must be
/// below PD-only's; otherwise the reason, naming each model that is not.
fn learners_learned(pd: f64, learned: &[(String, f64)], reference: &str) -> Option<String> {
    let bad: Vec<String> = learned
        .iter()
        // A NaN error (no run) counts as not learned.
        .filter(|(_, e)| e.partial_cmp(&pd) != Some(std::cmp::Ordering::Less))
        .map(|(m, e)| format!("{m} {} >= PD-only {}", sig(*e), sig(pd)))
        .collect();
    (!bad.is_empty()).then(|| {
        format!(
            "on their own training trajectories (median; PD-only {reference}): {}",
            bad.join(", ")
        )
    })
}

/// DeLaN below the FF-NN at every n, and PD at least 10x worse than both; no verdict if a
/// learned model does not beat PD-only on its training characters.
pub fn claims_characters(c: &Characters) -> Vec<Claim> {
    // PD-only learns nothing and executes no training characters, so its reference is its
    // error on the test characters, which come from the same dataset.
    let pd_train = median_test(c, "pd", 0);
    let learned: Vec<(String, f64)> = c
        .sizes
        .iter()
        .flat_map(|&n| {
            [("DeLaN", "delan"), ("FF-NN", "ffnn")].map(|(name, m)| {
                (
                    format!("{name} (n={n})"),
                    median_of(c, m, n, |r| r.train_mean),
                )
            })
        })
        .collect();
    Claim::gated(
        claims_characters_ungated(c),
        learners_learned(pd_train, &learned, "on the test characters"),
    )
}

fn claims_characters_ungated(c: &Characters) -> Vec<Claim> {
    let pd = median_test(c, "pd", 0);
    let rne = median_test(c, "rne", 0);
    let per_n: Vec<(usize, f64, f64)> = c
        .sizes
        .iter()
        .map(|&n| (n, median_test(c, "delan", n), median_test(c, "ffnn", n)))
        .collect();
    let fmt = |v: &[(usize, f64, f64)]| {
        v.iter()
            .map(|(n, d, f)| format!("n={n}: DeLaN {} vs FF-NN {}", sig(*d), sig(*f)))
            .collect::<Vec<_>>()
            .join("; ")
    };
    let worst_learned: Vec<(usize, f64)> =
        per_n.iter().map(|(n, d, f)| (*n, pd / d.max(*f))).collect();
    vec![
        Claim::new(
            "online-characters",
            "DeLaN's online test tracking error is below the FF-NN's for n = 1, 6, 8, 10 training characters (4.2.2, figs. 4.3, 4.4 a)",
            format!(
                "median over {} runs of the mean over test characters: {} (held if DeLaN is lower at every n)",
                c.seeds,
                fmt(&per_n)
            ),
            per_n.iter().all(|(_, d, f)| d < f),
        ),
        Claim::new(
            "online-characters",
            "PD-only control is at least 10x worse than the learned models (fig. 4.3: one to two orders of magnitude)",
            format!(
                "PD {}, RNE {}; PD / worse learned model: {} (held if >= 10 at every n)",
                sig(pd),
                sig(rne),
                worst_learned
                    .iter()
                    .map(|(n, r)| format!("n={n}: {r:.1}x"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            worst_learned.iter().all(|(_, r)| *r >= 10.0),
        ),
    ]
}

/// One run of a cosine experiment: tracking error per test trajectory.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CosineRun {
    pub model: String,
    pub seed: u64,
    /// `cos_k@scale` -> tracking error.
    pub errors: BTreeMap<String, f64>,
    /// Tracking error of each training pass (mean over cos_0, cos_1 at 1x).
    pub train_history: Vec<f64>,
    pub wall_seconds: f64,
}

/// A cosine experiment (2-dof or WAM): every run's error per trajectory and scale.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Cosine {
    pub robot: String,
    pub plant: PlantConfig,
    pub scales: Vec<f64>,
    pub seeds: usize,
    pub iterations: usize,
    pub steps_per_trajectory: usize,
    /// Velocity scale beta at 1x and trajectory length.
    pub beta: f64,
    pub duration: f64,
    pub runs: Vec<CosineRun>,
}

const COSINES: [&str; 2] = ["cos_0", "cos_1"];

fn label(cos: &str, scale: f64) -> String {
    format!("{cos}@{scale}")
}

fn cosine(ctx: &Ctx, robot: &str, plant: PlantConfig) -> Result<Cosine> {
    let p = &ctx.profile;
    let test: Vec<String> = COSINES
        .iter()
        .flat_map(|c| p.velocity_scales.iter().map(move |s| label(c, *s)))
        .collect();
    let mut jobs: Vec<(&str, u64)> = vec![("pd", 0), ("rne", 0)];
    for seed in 0..p.seeds as u64 {
        jobs.push(("delan", seed));
        jobs.push(("ffnn", seed));
    }
    let base = OnlineConfig::default();
    let runs = ctx.par_map(
        &format!("online runs on {robot} cosines"),
        &jobs,
        |&(model, seed)| {
            let cfg = OnlineConfig {
                robot: robot.into(),
                trajectories: TrajectoryKind::Cosine,
                train: COSINES.map(String::from).to_vec(),
                test: test.clone(),
                model: kind(model),
                iterations: p.cosine_iterations,
                seed,
                clock: Clock::Lockstep,
                data: ctx.data_path.clone(),
                learner: learner(p, robot),
                plant: plant.clone(),
                ..base.clone()
            };
            let (report, _, _) = online(&cfg, |_| false, None)?;
            Ok(CosineRun {
                model: model.into(),
                seed,
                errors: report.test.per_trajectory.clone(),
                train_history: report.train_history.clone(),
                wall_seconds: report.wall_seconds,
            })
        },
    )?;
    Ok(Cosine {
        robot: robot.into(),
        plant,
        scales: p.velocity_scales.clone(),
        seeds: p.seeds,
        iterations: p.cosine_iterations,
        steps_per_trajectory: p.online_steps,
        beta: base.cosine_beta,
        duration: base.cosine_duration,
        runs,
    })
}

/// `cosine-extrapolation` on the nominal 2-dof arm.
pub fn cosine_two_link(ctx: &Ctx) -> Result<Cosine> {
    cosine(ctx, "two-link", PlantConfig::default())
}

/// `wam-cosine` on the WAM's `wam-like` plant ([`delan_control::robots::wam7::wam_like`]).
pub fn cosine_wam(ctx: &Ctx) -> Result<Cosine> {
    let plant = delan_control::robots::get("wam7")?.plant("wam-like")?;
    cosine(ctx, "wam7", plant)
}

/// Per scale: (median, p5, p95) over runs of `model` of the error on `cos` (or the mean of
/// both cosines when `cos` is None).
fn curve(c: &Cosine, model: &str, cos: Option<&str>) -> Vec<(f64, f64, f64, f64)> {
    c.scales
        .iter()
        .map(|&s| {
            let v: Vec<f64> = c
                .runs
                .iter()
                .filter(|r| r.model == model)
                .filter_map(|r| match cos {
                    Some(k) => r.errors.get(&label(k, s)).copied(),
                    None => {
                        let e: Vec<f64> = COSINES
                            .iter()
                            .filter_map(|k| r.errors.get(&label(k, s)).copied())
                            .collect();
                        (e.len() == COSINES.len()).then(|| mean(&e))
                    }
                })
                .collect();
            band_point(s, &v)
        })
        .collect()
}

/// Fig. 4.5: tracking error over velocity scale per cosine and model.
pub fn plot_cosine(c: &Cosine, path: &Path) -> Result<()> {
    let panels: Vec<Panel> = COSINES
        .iter()
        .map(|k| Panel {
            title: k.to_string(),
            x_label: "velocity scale (trained at 1x)".into(),
            y_label: "tracking error, rad^2".into(),
            log_y: true,
            shade: vec![(1.0 + 1e-9, c.scales.iter().cloned().fold(1.0, f64::max))],
            series: MODELS
                .iter()
                .map(|m| {
                    let pts = curve(c, m, Some(k));
                    let s = Series::line(
                        plot::model_label(m),
                        colors::model(m),
                        pts.iter().map(|x| (x.0, x.1)).collect(),
                    )
                    .with_markers();
                    if kind(m).is_learned() {
                        s.with_band(pts.iter().map(|x| (x.0, x.2, x.3)).collect())
                    } else {
                        s.dashed()
                    }
                })
                .collect(),
            ..Panel::default()
        })
        .collect();
    let (robot, fig) = if c.robot == "wam7" {
        (
            "WAM plant (friction, perturbed inertias; RNE nominal)",
            "4.5 c-d",
        )
    } else {
        ("2-dof arm", "4.5 a-b")
    };
    plot::line_figure(
        path,
        &format!(
            "Cosines, {robot}: median, 5-95 % of {} runs; grey: extrapolation (fig. {fig})",
            c.seeds
        ),
        &panels,
        2,
        (820, 540),
    )
}

/// err(max scale) / err(1x) of the medians, the growth with velocity.
fn growth(c: &Cosine, model: &str) -> (f64, f64, f64) {
    let v = curve(c, model, None);
    let first = v.first().map_or(f64::NAN, |x| x.1);
    let last = v.last().map_or(f64::NAN, |x| x.1);
    (first, last, last / first)
}

/// The precondition of the cosine claims: DeLaN and the FF-NN beat PD-only on their own
/// training trajectories, cos_0 and cos_1 at 1x executed after training (the median over
/// runs of their mean; the last training pass where 1x is not among the tested scales).
fn cosine_learners_learned(c: &Cosine) -> Option<String> {
    // The 1x cosines are the training trajectories, executed again after training; their
    // median over runs is fig. 4.5's curve at 1x.
    let at_1x = c.scales.iter().position(|&s| s == 1.0);
    let train_error = |m: &str| match at_1x {
        Some(i) => curve(c, m, None)[i].1,
        None => median(
            &c.runs
                .iter()
                .filter(|r| r.model == m)
                .filter_map(|r| r.train_history.last().copied())
                .collect::<Vec<_>>(),
        ),
    };
    let learned =
        [("DeLaN", "delan"), ("FF-NN", "ffnn")].map(|(n, m)| (n.to_string(), train_error(m)));
    learners_learned(train_error("pd"), &learned, "on the same trajectories")
}

/// DeLaN's error grows less than the FF-NN's from 1x to the largest scale.
pub fn claims_cosine_two_link(c: &Cosine) -> Vec<Claim> {
    Claim::gated(
        claims_cosine_two_link_ungated(c),
        cosine_learners_learned(c),
    )
}

fn claims_cosine_two_link_ungated(c: &Cosine) -> Vec<Claim> {
    let (d1, d3, dg) = growth(c, "delan");
    let (f1, f3, fg) = growth(c, "ffnn");
    let top = c.scales.last().copied().unwrap_or(1.0);
    vec![Claim::new(
        "cosine-extrapolation",
        "DeLaN's tracking error grows more slowly with the velocity scale than the FF-NN's (4.2.3, fig. 4.5 a-b)",
        format!(
            "median over {} runs, mean of cos_0 and cos_1: DeLaN {} at 1x -> {} at {top}x ({dg:.1}x growth); FF-NN {} -> {} ({fg:.1}x) (held if DeLaN's growth is smaller)",
            c.seeds,
            sig(d1),
            sig(d3),
            sig(f1),
            sig(f3)
        ),
        dg < fg,
    )]
}

/// The FF-NN best at 1x; DeLaN below the FF-NN at every scale >= 2.
pub fn claims_cosine_wam(c: &Cosine) -> Vec<Claim> {
    Claim::gated(claims_cosine_wam_ungated(c), cosine_learners_learned(c))
}

fn claims_cosine_wam_ungated(c: &Cosine) -> Vec<Claim> {
    let at = |m: &str| curve(c, m, None);
    let (d, f, r) = (at("delan"), at("ffnn"), at("rne"));
    let train_best = f[0].1 < d[0].1 && f[0].1 < r[0].1;
    let high: Vec<usize> = (0..c.scales.len())
        .filter(|&i| c.scales[i] >= 2.0)
        .collect();
    let detail = high
        .iter()
        .map(|&i| {
            format!(
                "{}x: DeLaN {} vs FF-NN {}",
                c.scales[i],
                sig(d[i].1),
                sig(f[i].1)
            )
        })
        .collect::<Vec<_>>()
        .join("; ");
    vec![
        Claim::new(
            "wam-cosine",
            "On the WAM plant the FF-NN tracks the training trajectories best (better than DeLaN and the imperfect RNE model) (4.3.1)",
            format!(
                "median at 1x over {} runs: FF-NN {}, DeLaN {}, RNE {} (held if the FF-NN is lowest)",
                c.seeds,
                sig(f[0].1),
                sig(d[0].1),
                sig(r[0].1)
            ),
            train_best,
        ),
        Claim::new(
            "wam-cosine",
            "On the WAM plant DeLaN is better than the FF-NN at higher velocity scales (4.3.1, fig. 4.5 c-d)",
            format!("{detail} (held if DeLaN is lower at every scale >= 2)"),
            !high.is_empty() && high.iter().all(|&i| d[i].1 < f[i].1),
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cosine experiment whose runs have these mean errors per model at every scale
    /// (scale 1: 1x, growing linearly).
    fn cosine(errors: &[(&str, f64)]) -> Cosine {
        let scales = vec![1.0, 2.0];
        let runs = errors
            .iter()
            .flat_map(|&(model, e)| {
                let scales = scales.clone();
                (0..3).map(move |seed| CosineRun {
                    model: model.into(),
                    seed,
                    errors: COSINES
                        .iter()
                        .flat_map(|k| scales.iter().map(move |&s| (label(k, s), e * s)))
                        .collect(),
                    train_history: vec![e],
                    wall_seconds: 0.0,
                })
            })
            .collect();
        Cosine {
            robot: "wam7".into(),
            plant: PlantConfig::default(),
            scales,
            seeds: 3,
            iterations: 1,
            steps_per_trajectory: 1,
            beta: 0.1,
            duration: 1.0,
            runs,
        }
    }

    #[test]
    fn a_learner_that_does_not_beat_pd_on_its_training_trajectories_is_a_failed_set_up() {
        // Both learners beat PD-only on their training cosines: the claims get verdicts
        // (the FF-NN is lowest at 1x, so the first one holds).
        let ok = cosine(&[
            ("pd", 100.0),
            ("rne", 50.0),
            ("delan", 20.0),
            ("ffnn", 10.0),
        ]);
        let claims = claims_cosine_wam(&ok);
        assert!(claims.iter().all(|c| c.set_up_failed.is_none()));
        assert!(claims[0].held, "{}", claims[0].measured);
        // DeLaN worse than PD-only on its own training cosines: no verdict, the numbers said.
        let bad = cosine(&[
            ("pd", 100.0),
            ("rne", 50.0),
            ("delan", 150.0),
            ("ffnn", 10.0),
        ]);
        for c in claims_cosine_wam(&bad)
            .into_iter()
            .chain(claims_cosine_two_link(&bad))
        {
            assert!(!c.held);
            let why = c.set_up_failed.expect("set-up failed");
            assert!(
                why.contains("DeLaN 150") && why.contains("PD-only 100"),
                "{why}"
            );
            assert!(!why.contains("FF-NN"), "{why}");
        }
    }

    #[test]
    fn the_character_claims_are_gated_on_the_training_characters() {
        let run = |model: &str, n: usize, seed: u64, train: f64| CharacterRun {
            model: model.into(),
            n,
            seed,
            train: vec![],
            test: BTreeMap::new(),
            test_mean: train * 2.0,
            train_mean: train,
            wall_seconds: 0.0,
        };
        let mut c = Characters {
            sizes: vec![1],
            seeds: 1,
            test: vec![],
            iterations: 1,
            steps_per_trajectory: 1,
            character_duration: 1.0,
            runs: vec![
                run("pd", 0, 0, 100.0),
                run("rne", 0, 0, 1.0),
                run("delan", 1, 0, 2.0),
                run("ffnn", 1, 0, 3.0),
            ],
            paths: vec![],
        };
        let claims = claims_characters(&c);
        assert!(claims.iter().all(|c| c.set_up_failed.is_none()));
        assert!(claims.iter().all(|c| c.held), "{claims:?}");
        // PD-only's reference is its test error (200): PD executes no training characters.
        c.runs[3].train_mean = 200.0; // the FF-NN ties PD-only: it did not learn
        for cl in claims_characters(&c) {
            assert!(!cl.held);
            let why = cl.set_up_failed.unwrap();
            assert!(why.contains("FF-NN (n=1) 200 >= PD-only 200"), "{why}");
            assert!(!why.contains("DeLaN"), "{why}");
        }
    }
}
