//! The online experiments: `online-characters` (thesis 4.2.2, figs. 4.3, 4.4 a, 4.8),
//! `cosine-extrapolation` (4.2.3, fig. 4.5 a-b) and `wam-cosine` (4.3.1, fig. 4.5 c-d).
//!
//! All runs use the lockstep clock, so every number is reproducible from its seed; the
//! learner trains a fixed number of gradient steps after each executed training trajectory,
//! the lockstep stand-in for a trainer that runs while the robot moves.
use super::common::{delan_rows, learner, online, two_link_task_space, KeptExecution};
use super::plot::{self, colors, BoxGroup, BoxPanel, Panel, PathPanel, Series};
use super::report::{Claim, Test};
use super::row::Row;
use super::stats::{
    band_point, by_seed, fitted_growth, mean, median, median_at as med, paired_bootstrap, sig,
    Criterion,
};
use super::{common::choose, Criteria, Ctx, Profile};
use anyhow::Result;
use delan_control::{Catalog, Clock, ModelKind, OnlineConfig, PlantConfig, TrajectoryKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The rows of results written before the additional DeLaN rows existed.
const MODELS: [Row; 4] = [Row::Pd, Row::Rne, Row::Ffnn, Row::Delan];

fn first_edition_models() -> Vec<String> {
    MODELS.map(|r| r.to_string()).to_vec()
}

/// The learned rows of an experiment: the DeLaN rows, then the FF-NN.
pub(crate) fn learned_rows(p: &Profile) -> Vec<Row> {
    delan_rows(p).into_iter().chain([Row::Ffnn]).collect()
}
/// Path samples kept per figure trajectory: every 10th control step (50 Hz).
const PATH_STRIDE: usize = 10;

pub(crate) fn kind(row: &Row) -> ModelKind {
    row.kind().expect("model names are fixed")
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
    /// The rows: PD, RNE, the FF-NN, `delan` (the thesis' architecture), `delan-<prior>`.
    #[serde(default = "first_edition_models")]
    pub models: Vec<String>,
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

fn paths_of(
    catalog: &Catalog,
    model: &Row,
    n: usize,
    kept: &[KeptExecution],
) -> Result<Vec<TaskPath>> {
    let arm = catalog.robot("two-link")?.model()?;
    kept.iter()
        .map(|k| {
            Ok(TaskPath {
                model: model.to_string(),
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
    let learned = learned_rows(p);
    let mut jobs: Vec<(Row, usize, u64)> = vec![(Row::Pd, 0, 0), (Row::Rne, 0, 0)];
    for &n in &p.online_sizes {
        anyhow::ensure!(
            (1..=pool.len()).contains(&n),
            "{n} training characters: only {} are not test characters",
            pool.len()
        );
        for seed in 0..p.seeds as u64 {
            for m in &learned {
                jobs.push((m.clone(), n, seed));
            }
        }
    }
    let base = OnlineConfig::default();
    let out = ctx.par_map("online runs on characters", &jobs, |(model, n, seed)| {
        let (n, seed) = (*n, *seed);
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
            learner: learner(&ctx.catalog, p, "two-link", model)?,
            ..base.clone()
        };
        let (report, kept, _) = online(&ctx.catalog, &cfg, move |_| seed == 0, None)?;
        let paths = paths_of(&ctx.catalog, model, n, &kept)?;
        Ok((
            CharacterRun {
                model: model.to_string(),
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
        models: [Row::Pd, Row::Rne]
            .iter()
            .chain(&learned)
            .map(Row::to_string)
            .collect(),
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
    model: &'a Row,
    n: usize,
) -> impl Iterator<Item = &'a CharacterRun> {
    c.runs
        .iter()
        .filter(move |r| r.model == *model && (r.n == n || !kind(model).is_learned()))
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
            groups: c
                .models
                .iter()
                .map(|m| BoxGroup {
                    name: plot::model_label(m).into(),
                    color: colors::model(m),
                    values: c
                        .test
                        .iter()
                        .map(|l| {
                            runs_of(c, &Row::named(m), n)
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
    let series = c
        .models
        .iter()
        .map(|m| {
            let row = Row::named(m);
            let pts: Vec<(f64, f64, f64, f64)> = c
                .sizes
                .iter()
                .map(|&n| {
                    let v: Vec<f64> = runs_of(c, &row, n).map(|r| r.test_mean).collect();
                    band_point(n as f64, &v)
                })
                .collect();
            let mut s = Series::line(
                plot::model_label(m),
                colors::model(m),
                pts.iter().map(|x| (x.0, x.1)).collect(),
            )
            .with_markers();
            if kind(&row).is_learned() {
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
    let mut row = |label: String, model: &Row, n: usize| {
        let panels: Vec<PathPanel> = c
            .test
            .iter()
            .filter_map(|l| {
                c.paths
                    .iter()
                    .find(|p| p.model == *model && p.n == n && &p.label == l)
            })
            .map(|p| PathPanel {
                title: format!("'{}'", p.label),
                desired: p.desired.iter().map(|x| (x[0], x[1])).collect(),
                executed: p.executed.iter().map(|x| (x[0], x[1])).collect(),
            })
            .collect();
        rows.push((label, panels));
    };
    row("RNE".into(), &Row::Rne, 0);
    row("PD only".into(), &Row::Pd, 0);
    for m in &c.models {
        let learned = Row::named(m);
        if !kind(&learned).is_learned() {
            continue;
        }
        for &n in &c.sizes {
            row(format!("{}, n = {n}", plot::model_label(m)), &learned, n);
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
fn median_of(c: &Characters, model: &Row, n: usize, field: fn(&CharacterRun) -> f64) -> f64 {
    median(&runs_of(c, model, n).map(field).collect::<Vec<_>>())
}

fn median_test(c: &Characters, model: &Row, n: usize) -> f64 {
    median_of(c, model, n, |r| r.test_mean)
}

/// The online claims' precondition: a learner that did not learn is a failed set-up, not
/// a verdict. Every learned model's median error on its own training trajectories must be
/// below PD-only's; otherwise the reason, naming each model that is not.
pub(crate) fn learners_learned(
    pd: f64,
    learned: &[(String, f64)],
    reference: &str,
) -> Option<String> {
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

/// DeLaN below the FF-NN at every n on the mean and on every test character, and PD at
/// least `pd_factor_min` times worse than both; no verdict if a learned model does not beat
/// PD-only on its training characters.
pub fn claims_characters(c: &Characters, cr: &Criteria) -> Vec<Claim> {
    // PD-only learns nothing and executes no training characters, so its reference is its
    // error on the test characters, which come from the same dataset.
    let pd_train = median_test(c, &Row::Pd, 0);
    let learned: Vec<(String, f64)> = c
        .sizes
        .iter()
        .flat_map(|&n| {
            [("DeLaN", Row::Delan), ("FF-NN", Row::Ffnn)].map(|(name, m)| {
                (
                    format!("{name} (n={n})"),
                    median_of(c, &m, n, |r| r.train_mean),
                )
            })
        })
        .collect();
    Claim::gated(
        claims_characters_ungated(c, cr),
        learners_learned(pd_train, &learned, "on the test characters"),
    )
}

/// Per (n, test character): the medians over runs of DeLaN's and the FF-NN's error on it.
fn per_character(c: &Characters) -> Vec<(usize, String, f64, f64)> {
    let on = |m: &Row, n: usize, l: &str| {
        median(
            &runs_of(c, m, n)
                .filter_map(|r| r.test.get(l).copied())
                .collect::<Vec<_>>(),
        )
    };
    c.sizes
        .iter()
        .flat_map(|&n| {
            c.test
                .iter()
                .map(move |l| (n, l.clone(), on(&Row::Delan, n, l), on(&Row::Ffnn, n, l)))
        })
        .collect()
}

fn claims_characters_ungated(c: &Characters, cr: &Criteria) -> Vec<Claim> {
    let pd_factor = cr.pd_factor_min;
    let pd = median_test(c, &Row::Pd, 0);
    let rne = median_test(c, &Row::Rne, 0);
    let per_n: Vec<(usize, f64, f64)> = c
        .sizes
        .iter()
        .map(|&n| {
            (
                n,
                median_test(c, &Row::Delan, n),
                median_test(c, &Row::Ffnn, n),
            )
        })
        .collect();
    let fmt = |v: &[(usize, f64, f64)]| {
        v.iter()
            .map(|(n, d, f)| format!("n={n}: DeLaN {} vs FF-NN {}", sig(*d), sig(*f)))
            .collect::<Vec<_>>()
            .join("; ")
    };
    let worst_learned: Vec<(usize, f64)> =
        per_n.iter().map(|(n, d, f)| (*n, pd / d.max(*f))).collect();
    let chars = per_character(c);
    // NaN (a character no run has) is a loss, not a win.
    let lost: Vec<&(usize, String, f64, f64)> = chars
        .iter()
        .filter(|(_, _, d, f)| d.partial_cmp(f) != Some(std::cmp::Ordering::Less))
        .collect();
    let shown = lost
        .iter()
        .take(8)
        .map(|(n, l, d, f)| format!("n={n} '{l}': DeLaN {} vs FF-NN {}", sig(*d), sig(*f)))
        .collect::<Vec<_>>()
        .join("; ");
    // The same statistics over resampled seeds, DeLaN's and the FF-NN's runs paired by seed.
    let seeds = c.seeds;
    let mean_of = |m: &Row, n: usize| per_seed(c, m, n, |r| r.test_mean);
    let (d, f): (Vec<_>, Vec<_>) = c
        .sizes
        .iter()
        .map(|&n| (mean_of(&Row::Delan, n), mean_of(&Row::Ffnn, n)))
        .unzip();
    let below = c
        .sizes
        .iter()
        .enumerate()
        .map(|(i, n)| {
            Test::new(
                format!("FF-NN / DeLaN median error at n={n}"),
                paired_bootstrap(seeds, |pick| med(&f[i], pick) / med(&d[i], pick)),
                Criterion::Above(1.0),
            )
        })
        .collect();
    let on =
        |m: &Row, n: usize, l: &str| per_seed(c, m, n, |r| r.test.get(l).map_or(f64::NAN, |x| *x));
    let pairs: Vec<(Vec<f64>, Vec<f64>)> = chars
        .iter()
        .map(|(n, l, _, _)| (on(&Row::Delan, *n, l), on(&Row::Ffnn, *n, l)))
        .collect();
    let every = Test::new(
        "smallest FF-NN / DeLaN ratio of per-character medians",
        paired_bootstrap(seeds, |pick| {
            pairs
                .iter()
                .map(|(d, f)| {
                    // A character no run has is a loss, not a win.
                    let r = med(f, pick) / med(d, pick);
                    if r.is_nan() {
                        0.0
                    } else {
                        r
                    }
                })
                .fold(f64::INFINITY, f64::min)
        }),
        Criterion::Above(1.0),
    );
    let pd_runs = per_seed(c, &Row::Pd, 0, |r| r.test_mean);
    let pd_over = c
        .sizes
        .iter()
        .enumerate()
        .map(|(i, n)| {
            Test::new(
                format!("PD / worse learned median error at n={n}"),
                paired_bootstrap(seeds, |pick| {
                    med(&pd_runs, pick) / med(&d[i], pick).max(med(&f[i], pick))
                }),
                Criterion::AtLeast(pd_factor),
            )
        })
        .collect();
    let judged = |claim: &str, measured: String, tests: Vec<Test>| {
        Claim::judged("online-characters", claim, measured, tests)
    };
    let similar = similar_at_6_and_10(c, cr, &d);
    // The ablation beside the first claim: `delan-softplus` in the primary row's place.
    let sp: Vec<Vec<f64>> = c
        .sizes
        .iter()
        .map(|&n| mean_of(&Row::DelanSoftplus, n))
        .collect();
    let ablation = if c.models.iter().any(|m| *m == Row::DelanSoftplus) {
        format!(
            ". Ablation, not judged: `{}` (the thesis' DeLaN with SoftPlus hidden layers), FF-NN / it: {} (95 % paired seed intervals)",
            Row::DelanSoftplus,
            c.sizes
                .iter()
                .enumerate()
                .map(|(i, n)| {
                    let iv = paired_bootstrap(seeds, |pick| med(&f[i], pick) / med(&sp[i], pick));
                    format!("n={n} {} [{}, {}]", sig(iv.estimate), sig(iv.low), sig(iv.high))
                })
                .collect::<Vec<_>>()
                .join(", ")
        )
    } else {
        String::new()
    };
    vec![
        judged(
            "DeLaN's online test tracking error is below the FF-NN's for n = 1, 6, 8, 10 training characters (4.2.2, figs. 4.3, 4.4 a)",
            format!(
                "median over {} runs of the mean over test characters: {} (held if DeLaN is lower at every n){ablation}",
                c.seeds,
                fmt(&per_n)
            ),
            below,
        ),
        judged(
            "DeLaN outperforms the FF-NN on every test character, for every training set size (4.2.2, fig. 4.3)",
            format!(
                "median over {} runs per character: DeLaN lower on {} of {} (n, character) pairs{} (held if on every one)",
                c.seeds,
                chars.len() - lost.len(),
                chars.len(),
                if lost.is_empty() {
                    String::new()
                } else {
                    format!("; not on {shown}{}", if lost.len() > 8 { "; ..." } else { "" })
                }
            ),
            if chars.is_empty() { Vec::new() } else { vec![every] },
        ),
        judged(
            "PD-only control is at least 10x worse than the learned models (fig. 4.3: one to two orders of magnitude)",
            format!(
                "PD {}, RNE {}; PD / worse learned model: {} (held if >= {pd_factor} at every n)",
                sig(pd),
                sig(rne),
                worst_learned
                    .iter()
                    .map(|(n, r)| format!("n={n}: {r:.1}x"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            pd_over,
        ),
        similar,
    ]
}

/// "DeLaN requires less training samples as the error for n = 6 is similar to the error for
/// n = 10" (4.2.2): the larger of DeLaN's median error ratios 6 / 10 and 10 / 6 at most
/// `online_similar_factor_max`, with its paired seed interval (`d`: DeLaN's per-seed errors
/// per size, in `c.sizes` order). Cannot be judged where the sizes lack 6 or 10.
fn similar_at_6_and_10(c: &Characters, cr: &Criteria, d: &[Vec<f64>]) -> Claim {
    let factor = cr.online_similar_factor_max;
    let claim = "DeLaN needs fewer training characters: its test error for n = 6 is similar to its error for n = 10 (4.2.2, fig. 4.3)";
    let at = |n: usize| c.sizes.iter().position(|&s| s == n);
    let (Some(i6), Some(i10)) = (at(6), at(10)) else {
        let mut out = Claim::new(
            "online-characters",
            claim,
            format!("training set sizes {:?}", c.sizes),
            false,
        );
        out.set_up_failed = Some(format!(
            "the profile's online_sizes {:?} lack 6 or 10",
            c.sizes
        ));
        return out;
    };
    let ratio = |pick: &[usize]| {
        let r = med(&d[i6], pick) / med(&d[i10], pick);
        r.max(1.0 / r)
    };
    let (m6, m10) = (
        median_test(c, &Row::Delan, 6),
        median_test(c, &Row::Delan, 10),
    );
    Claim::judged(
        "online-characters",
        claim,
        format!(
            "median over {} runs of the mean over test characters: n=6 {}, n=10 {} (held if the larger of the ratios 6/10 and 10/6 is at most {factor}, a criterion fixed before the first run: within a factor of two on fig. 4.3's log axis)",
            c.seeds,
            sig(m6),
            sig(m10)
        ),
        vec![Test::new(
            "max(DeLaN n=6 / n=10, n=10 / n=6) median error",
            paired_bootstrap(c.seeds, ratio),
            Criterion::AtMost(factor),
        )],
    )
}

/// `field` of `model`'s runs at `n` per seed, in seed order (NaN for a missing run), so the
/// bootstrap can pair rows by seed; PD and RNE, run once, repeat their one value.
fn per_seed(
    c: &Characters,
    model: &Row,
    n: usize,
    field: impl Fn(&CharacterRun) -> f64,
) -> Vec<f64> {
    let fixed = !kind(model).is_learned();
    by_seed(c.seeds, |seed| {
        runs_of(c, model, n)
            .find(|r| fixed || r.seed == seed)
            .map(&field)
    })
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
    /// The rows: PD, RNE, the FF-NN, `delan` (the thesis' architecture), `delan-<prior>`.
    #[serde(default = "first_edition_models")]
    pub models: Vec<String>,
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

pub(crate) const COSINES: [&str; 2] = ["cos_0", "cos_1"];

/// The models of `runs` in the order they first appear (a [`Cosine`]'s `models`).
pub(crate) fn models_of(runs: &[CosineRun]) -> Vec<String> {
    let mut models: Vec<String> = Vec::new();
    for r in runs {
        if !models.contains(&r.model) {
            models.push(r.model.clone());
        }
    }
    models
}

pub(crate) fn label(cos: &str, scale: f64) -> String {
    format!("{cos}@{scale}")
}

fn cosine(ctx: &Ctx, robot: &str, plant: PlantConfig) -> Result<Cosine> {
    let p = &ctx.profile;
    let test: Vec<String> = COSINES
        .iter()
        .flat_map(|c| p.velocity_scales.iter().map(move |s| label(c, *s)))
        .collect();
    let learned = learned_rows(p);
    let mut jobs: Vec<(Row, u64)> = vec![(Row::Pd, 0), (Row::Rne, 0)];
    for seed in 0..p.seeds as u64 {
        for m in &learned {
            jobs.push((m.clone(), seed));
        }
    }
    let base = OnlineConfig::default();
    let runs = ctx.par_map(
        &format!("online runs on {robot} cosines"),
        &jobs,
        |(model, seed)| {
            let seed = *seed;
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
                learner: learner(&ctx.catalog, p, robot, model)?,
                plant: plant.clone(),
                ..base.clone()
            };
            let (report, _, _) = online(&ctx.catalog, &cfg, |_| false, None)?;
            Ok(CosineRun {
                model: model.to_string(),
                seed,
                errors: report.test.per_trajectory.clone(),
                train_history: report.train_history.clone(),
                wall_seconds: report.wall_seconds,
            })
        },
    )?;
    Ok(Cosine {
        robot: robot.into(),
        models: [Row::Pd, Row::Rne]
            .iter()
            .chain(&learned)
            .map(Row::to_string)
            .collect(),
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

/// The plant of a robot's cosine experiment: the nominal 2-dof arm
/// (`cosine-extrapolation`), the WAM's `wam-like` preset (`wam-cosine`,
/// [`delan_control::robots::wam7::wam_like`]); `--tune` scores on the same.
pub(crate) fn cosine_plant(catalog: &Catalog, robot: &str) -> Result<PlantConfig> {
    Ok(match robot {
        "two-link" => PlantConfig::default(),
        "wam7" => catalog.robot("wam7")?.plant("wam-like")?,
        other => anyhow::bail!("robot '{other}' has no cosine experiment (two-link, wam7)"),
    })
}

/// `cosine-extrapolation` on the nominal 2-dof arm.
pub fn cosine_two_link(ctx: &Ctx) -> Result<Cosine> {
    cosine(ctx, "two-link", cosine_plant(&ctx.catalog, "two-link")?)
}

/// `wam-cosine` on the WAM's `wam-like` plant.
pub fn cosine_wam(ctx: &Ctx) -> Result<Cosine> {
    cosine(ctx, "wam7", cosine_plant(&ctx.catalog, "wam7")?)
}

/// Per scale: (median, p5, p95) over runs of `model` of the error on `cos` (or the mean of
/// both cosines when `cos` is None).
pub(crate) fn curve(c: &Cosine, model: &Row, cos: Option<&str>) -> Vec<(f64, f64, f64, f64)> {
    c.scales
        .iter()
        .map(|&s| {
            let v: Vec<f64> = c
                .runs
                .iter()
                .filter(|r| r.model == *model)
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
            series: c
                .models
                .iter()
                .map(|m| {
                    let row = Row::named(m);
                    let pts = curve(c, &row, Some(k));
                    let s = Series::line(
                        plot::model_label(m),
                        colors::model(m),
                        pts.iter().map(|x| (x.0, x.1)).collect(),
                    )
                    .with_markers();
                    if kind(&row).is_learned() {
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
fn growth(c: &Cosine, model: &Row) -> (f64, f64, f64) {
    let v = curve(c, model, None);
    let first = v.first().map_or(f64::NAN, |x| x.1);
    let last = v.last().map_or(f64::NAN, |x| x.1);
    (first, last, last / first)
}

/// Per seed (in seed order; NaN for a missing run), `model`'s mean error over cos_0 and
/// cos_1 at the `i`th scale, so the bootstrap can pair rows by seed; PD and RNE, run once,
/// repeat their one value.
fn cosine_per_seed(c: &Cosine, model: &Row, i: usize) -> Vec<f64> {
    let s = c.scales[i];
    let fixed = !kind(model).is_learned();
    by_seed(c.seeds, |seed| {
        c.runs
            .iter()
            .find(|r| r.model == *model && (fixed || r.seed == seed))
            .and_then(|r| {
                let e: Vec<f64> = COSINES
                    .iter()
                    .filter_map(|k| r.errors.get(&label(k, s)).copied())
                    .collect();
                (e.len() == COSINES.len()).then(|| mean(&e))
            })
    })
}

/// Per scale, [`cosine_per_seed`] of `model`.
pub(crate) fn cosine_table(c: &Cosine, model: &Row) -> Vec<Vec<f64>> {
    (0..c.scales.len())
        .map(|i| cosine_per_seed(c, model, i))
        .collect()
}

/// The precondition of the cosine claims: DeLaN and the FF-NN beat PD-only on their own
/// training trajectories, cos_0 and cos_1 at 1x executed after training (the median over
/// runs of their mean; the last training pass where 1x is not among the tested scales).
fn cosine_learners_learned(c: &Cosine) -> Option<String> {
    // The 1x cosines are the training trajectories, executed again after training; their
    // median over runs is fig. 4.5's curve at 1x.
    let at_1x = c.scales.iter().position(|&s| s == 1.0);
    let train_error = |m: &Row| match at_1x {
        Some(i) => curve(c, m, None)[i].1,
        None => median(
            &c.runs
                .iter()
                .filter(|r| r.model == *m)
                .filter_map(|r| r.train_history.last().copied())
                .collect::<Vec<_>>(),
        ),
    };
    let learned = [("DeLaN", Row::Delan), ("FF-NN", Row::Ffnn)]
        .map(|(n, m)| (n.to_string(), train_error(&m)));
    learners_learned(train_error(&Row::Pd), &learned, "on the same trajectories")
}

/// DeLaN's error grows less than the FF-NN's from 1x to the largest scale, and stays within
/// `rne_comparable_factor` of RNE's above 1x.
pub fn claims_cosine_two_link(c: &Cosine, cr: &Criteria) -> Vec<Claim> {
    Claim::gated(
        claims_cosine_two_link_ungated(c, cr),
        cosine_learners_learned(c),
    )
}

fn claims_cosine_two_link_ungated(c: &Cosine, cr: &Criteria) -> Vec<Claim> {
    let factor = cr.rne_comparable_factor;
    let (d, r) = (curve(c, &Row::Delan, None), curve(c, &Row::Rne, None));
    let high: Vec<usize> = (0..c.scales.len()).filter(|&i| c.scales[i] > 1.0).collect();
    let ratios = high
        .iter()
        .map(|&i| {
            format!(
                "{}x: DeLaN {} / RNE {} = {:.1}",
                c.scales[i],
                sig(d[i].1),
                sig(r[i].1),
                d[i].1 / r[i].1
            )
        })
        .collect::<Vec<_>>()
        .join("; ");
    let (ds, fs, rs) = (
        cosine_table(c, &Row::Delan),
        cosine_table(c, &Row::Ffnn),
        cosine_table(c, &Row::Rne),
    );
    let comparable_claim = "For higher velocities DeLaN's tracking error is comparable to the analytical model's (4.2.3)";
    let sp = cosine_table(c, &Row::DelanSoftplus);
    let comparable_measured = format!(
        "median over {} runs, mean of cos_0 and cos_1: {ratios} (held if DeLaN is at most {factor}x RNE at every scale above 1x){}",
        c.seeds,
        ablation_note(c, &high, |i, pick| med(&sp[i], pick) / med(&rs[i], pick), "/ RNE")
    );
    let comparable = Claim::judged(
        "cosine-extrapolation",
        comparable_claim,
        comparable_measured,
        high.iter()
            .map(|&i| {
                Test::new(
                    format!("DeLaN / RNE median error at {}x", c.scales[i]),
                    paired_bootstrap(c.seeds, |pick| med(&ds[i], pick) / med(&rs[i], pick)),
                    Criterion::AtMost(factor),
                )
            })
            .collect(),
    );
    let (d1, d3, dg) = growth(c, &Row::Delan);
    let (f1, f3, fg) = growth(c, &Row::Ffnn);
    let top = c.scales.last().copied().unwrap_or(1.0);
    // The trend over every scale (a log-log line), not the two end points.
    let grows = |v: &[Vec<f64>], pick: &[usize]| {
        let y: Vec<f64> = v.iter().map(|at| med(at, pick)).collect();
        fitted_growth(&c.scales, &y)
    };
    vec![Claim::judged(
        "cosine-extrapolation",
        "DeLaN's tracking error grows more slowly with the velocity scale than the FF-NN's (4.2.3, fig. 4.5 a-b)",
        format!(
            "median over {} runs, mean of cos_0 and cos_1: DeLaN {} at 1x -> {} at {top}x ({dg:.1}x growth); FF-NN {} -> {} ({fg:.1}x) (held if DeLaN's growth is smaller){}",
            c.seeds,
            sig(d1),
            sig(d3),
            sig(f1),
            sig(f3),
            ablation_note(c, &[c.scales.len() - 1], |_, pick| grows(&sp, pick) / grows(&fs, pick), "fitted growth / the FF-NN's, 1x to")
        ),
        vec![Test::new(
            format!("DeLaN's fitted growth over the FF-NN's, 1x to {top}x"),
            paired_bootstrap(c.seeds, |pick| grows(&ds, pick) / grows(&fs, pick)),
            Criterion::Below(1.0),
        )],
    ), comparable]
}

/// The activation ablation beside a cosine claim's verdict (labelled, never judged): the
/// claim's statistic with `delan-softplus` in the primary row's place at the scales `at`,
/// each with its paired seed interval; empty when the results have no such row.
fn ablation_note(
    c: &Cosine,
    at: &[usize],
    statistic: impl Fn(usize, &[usize]) -> f64,
    what: &str,
) -> String {
    if !c.runs.iter().any(|r| r.model == Row::DelanSoftplus) {
        return String::new();
    }
    let each = at
        .iter()
        .map(|&i| {
            let iv = paired_bootstrap(c.seeds, |pick| statistic(i, pick));
            format!(
                "{}x {} [{}, {}]",
                c.scales[i],
                sig(iv.estimate),
                sig(iv.low),
                sig(iv.high)
            )
        })
        .collect::<Vec<_>>()
        .join(", ");
    format!(
        ". Ablation, not judged: `{}` (the thesis' DeLaN with SoftPlus hidden layers) {what} {each} (95 % paired seed intervals)",
        Row::DelanSoftplus
    )
}

/// The FF-NN best at 1x; DeLaN below the FF-NN at every scale >= `wam_high_scale_min`.
pub fn claims_cosine_wam(c: &Cosine, cr: &Criteria) -> Vec<Claim> {
    Claim::gated(claims_cosine_wam_ungated(c, cr), cosine_learners_learned(c))
}

fn claims_cosine_wam_ungated(c: &Cosine, cr: &Criteria) -> Vec<Claim> {
    let from = cr.wam_high_scale_min;
    let at = |m: &Row| curve(c, m, None);
    let (d, f, r) = (at(&Row::Delan), at(&Row::Ffnn), at(&Row::Rne));
    let high: Vec<usize> = (0..c.scales.len())
        .filter(|&i| c.scales[i] >= from)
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
    let (ds, fs, rs) = (
        cosine_table(c, &Row::Delan),
        cosine_table(c, &Row::Ffnn),
        cosine_table(c, &Row::Rne),
    );
    let over = |a: &[Vec<f64>], b: &[Vec<f64>], i: usize, what: String| {
        Test::new(
            what,
            paired_bootstrap(c.seeds, |pick| med(&a[i], pick) / med(&b[i], pick)),
            Criterion::Above(1.0),
        )
    };
    let high_claim = "On the WAM plant DeLaN is better than the FF-NN at higher velocity scales (4.3.1, fig. 4.5 c-d)";
    let sp = cosine_table(c, &Row::DelanSoftplus);
    let high_measured = format!(
        "{detail} (held if DeLaN is lower at every scale >= {from}){}",
        ablation_note(
            c,
            &high,
            |i, pick| med(&fs[i], pick) / med(&sp[i], pick),
            "FF-NN /"
        )
    );
    vec![
        Claim::judged(
            "wam-cosine",
            "On the WAM plant the FF-NN tracks the training trajectories best (better than DeLaN and the imperfect RNE model) (4.3.1)",
            format!(
                "median at 1x over {} runs: FF-NN {}, DeLaN {}, RNE {} (held if the FF-NN is lowest)",
                c.seeds,
                sig(f[0].1),
                sig(d[0].1),
                sig(r[0].1)
            ),
            vec![
                over(&ds, &fs, 0, format!("DeLaN / FF-NN median error at {}x", c.scales[0])),
                over(&rs, &fs, 0, format!("RNE / FF-NN median error at {}x", c.scales[0])),
            ],
        ),
        Claim::judged(
            "wam-cosine",
            high_claim,
            high_measured,
            high.iter()
                .map(|&i| over(&fs, &ds, i, format!("FF-NN / DeLaN median error at {}x", c.scales[i])))
                .collect(),
        ),
    ]
}

#[cfg(test)]
mod tests;
