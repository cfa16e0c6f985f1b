//! `task-space` (thesis 5.5): extrapolation to another region of the workspace instead of
//! to higher velocities. On the two-link arm and the WAM (nominal plants, so the RNE model
//! is exact), each learner trains online on cosines whose first joint stays in one half of
//! its swing and is then tested, frozen, on the mirror images of those cosines in the other
//! half.
//!
//! The split: with the robot's cosine centre q0 and amplitude A of the first joint, the
//! training cosines swing it over [q0, q0 + 2A] (centre q0 + A, amplitude A) and the test
//! cosines are their mirror images q0 - (q - q0), over [q0 - 2A, q0] (centre q0 - A,
//! amplitude -A); the other joints move as in the robot's cosines. Velocities and
//! accelerations are those of the training cosines, so only the region differs. On the
//! two-link arm (q0 = -0.3 rad, A = 0.3 pi) gravity acts on the first joint, so the two
//! halves need different torques; the WAM's first joint turns about the vertical, so its
//! dynamics do not depend on it and a model that captured the physics pays nothing for the
//! mirror — any error it gains there is the learner's.
//!
//! Each half is a robot file of its own (the bundled URDF and a profile with the shifted
//! cosine family) written to `<store>/task-space-robots/` (`--store`, default `--out`). The learner trained on the first
//! half is captured after its last epoch and executed as a fixed feed-forward on the
//! second.
use super::common::learner;
use super::plot::{self, colors, Panel, Series};
use super::report::{Claim, Test};
use super::row::Row;
use super::stats::{
    band_point, by_seed, median, median_at as stat, paired_bootstrap, sig, Criterion,
};
use super::Ctx;
use anyhow::{bail, Context, Result};
use delan_control::feedforward::{FeedForward, JointSelect, Learned};
use delan_control::online::{EpochOutput, Learner, NetworkLearner, Snapshot};
use delan_control::robots::{CosineCentre, CosineFamily, RobotFile, RobotProfile};
use delan_control::{
    Catalog, Clock, Hooks, LearnerConfig, ModelKind, OnlineConfig, TrajectoryKind,
};
use delan_core::predictor::Predictor;
use delan_core::Samples;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// The profile's `[task_space]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// Robots (bundled, with cosines): `two-link`, `wam7`.
    pub robots: Vec<String>,
    /// Passes over the two training cosines.
    pub iterations: usize,
    /// "Maintains usable results": DeLaN's median error on the mirrored half is at most
    /// this factor times its error on its own half, and below PD-only's there.
    pub usable_factor: f64,
}

impl Settings {
    /// Rejects settings the experiment cannot run or judge with, naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.robots.is_empty() {
            bail!("task_space.robots must name at least one robot");
        }
        if self.iterations == 0 {
            bail!("task_space.iterations must be at least 1");
        }
        if !(self.usable_factor.is_finite() && self.usable_factor >= 1.0) {
            bail!(
                "task_space.usable_factor must be >= 1, got {}",
                self.usable_factor
            );
        }
        Ok(())
    }

    /// Rejects robots the run's catalog lacks, or that have no cosines, naming them.
    pub fn check_names(&self, catalog: &Catalog) -> Result<()> {
        for r in &self.robots {
            let robot = catalog
                .robot(r)
                .with_context(|| format!("task_space.robots: '{r}'"))?;
            robot
                .cosines()
                .with_context(|| format!("task_space.robots: '{r}'"))?;
        }
        Ok(())
    }
}

/// The cosines trained on (the first of the robot's table, the thesis' pair).
const TRAIN: [&str; 2] = ["cos_0", "cos_1"];

/// A network learner whose every published model is also handed out through `last`, so a
/// run's final model can drive another run.
pub(crate) struct Capturing {
    pub inner: Box<dyn Learner>,
    pub last: Arc<Mutex<Option<Predictor<f64>>>>,
}

impl Learner for Capturing {
    fn add_samples(&mut self, samples: &Samples) -> delan_control::Result<()> {
        self.inner.add_samples(samples)
    }
    fn epoch(&mut self) -> delan_control::Result<EpochOutput> {
        let out = self.inner.epoch()?;
        if out.loss.is_finite() {
            *self.last.lock().expect("not poisoned") = Some(out.predictor.clone());
        }
        Ok(out)
    }
    fn has_news(&self) -> bool {
        self.inner.has_news()
    }
}

/// A fixed feed-forward from a captured model of `joints` (all when `None`).
pub(crate) fn frozen(
    predictor: Predictor<f64>,
    joints: Option<Vec<usize>>,
) -> Box<dyn FeedForward> {
    Box::new(Learned {
        snapshot: Some(Box::new(Snapshot {
            version: 1,
            epoch: 0,
            loss: 0.0,
            samples: 0,
            predictor,
        })),
        select: joints.map(JointSelect::new),
    })
}

/// The first joint's centre and amplitude in the robot's cosines, and the robot's family
/// with that joint centred at `q0 + sign A` with amplitude `sign A` (sign +1: the training
/// half, -1: its mirror image).
fn half_family(catalog: &Catalog, robot: &str, sign: f64) -> Result<(f64, f64, CosineFamily)> {
    let r = catalog.robot(robot)?;
    let model = r.model()?;
    let spec = r.cosine(TRAIN[0], 1.0, &model)?;
    let (mut q0, mut amp) = (spec.q0.clone(), spec.amplitude.clone());
    let (c, a) = (q0[0], amp[0]);
    q0[0] = c + sign * a;
    amp[0] = sign * a;
    let family = CosineFamily {
        centre: CosineCentre::Fixed { q0, amplitude: amp },
        frequencies: r.cosines()?.frequencies.clone(),
    };
    Ok((c, a, family))
}

/// Writes the robot file of one half: the bundled URDF and a profile with its gains,
/// learner and the shifted cosines.
fn robot_file(
    catalog: &Catalog,
    dir: &Path,
    robot: &str,
    half: &str,
    sign: f64,
) -> Result<RobotFile> {
    let r = catalog.robot(robot)?;
    let (_, _, family) = half_family(catalog, robot, sign)?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let urdf = dir.join(format!("{robot}.urdf"));
    // Atomically: the runs of a robot write the same file in parallel, and one run must
    // never read another's half-written file.
    super::write_atomic(&urdf, r.urdf.text.as_bytes())?;
    let profile = RobotProfile {
        name: Some(format!("{robot}-{half}")),
        about: Some(format!("{robot}, first joint in its {half} half")),
        gains: r.gains.clone(),
        learner: Some(r.learner.clone()),
        cosines: Some(family),
        ..RobotProfile::default()
    };
    let path = dir.join(format!("{robot}-{half}.json"));
    super::write_atomic(&path, serde_json::to_string_pretty(&profile)?.as_bytes())?;
    Ok(RobotFile {
        urdf,
        profile: Some(path),
    })
}

/// One model on one robot: its error on its own half (the training cosines, executed again
/// after training) and on the mirrored half.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HalfRun {
    pub robot: String,
    pub model: String,
    pub seed: u64,
    /// Label -> tracking error on the training half.
    pub own: BTreeMap<String, f64>,
    /// Label -> tracking error on the mirrored half.
    pub mirrored: BTreeMap<String, f64>,
    pub own_mean: f64,
    pub mirrored_mean: f64,
    pub wall_seconds: f64,
}

/// The split of one robot.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Split {
    pub robot: String,
    /// The first joint's cosine centre q0 and amplitude A (rad).
    pub q0: f64,
    pub amplitude: f64,
    /// The training half [q0, q0 + 2A] and the mirrored half [q0 - 2A, q0] (rad).
    pub train_range: [f64; 2],
    pub test_range: [f64; 2],
}

/// The `task-space` experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskSpace {
    pub settings: Settings,
    pub seeds: usize,
    pub steps_per_trajectory: usize,
    pub splits: Vec<Split>,
    pub runs: Vec<HalfRun>,
}

fn base_config(
    file: RobotFile,
    robot: &str,
    model: ModelKind,
    seed: u64,
    ctx: &Ctx,
) -> OnlineConfig {
    OnlineConfig {
        robot: robot.into(),
        robot_file: Some(file),
        trajectories: TrajectoryKind::Cosine,
        model,
        seed,
        clock: Clock::Lockstep,
        data: ctx.data_path.clone(),
        ..OnlineConfig::default()
    }
}

fn one(
    ctx: &Ctx,
    robot: &str,
    files: &(RobotFile, RobotFile),
    model: &Row,
    seed: u64,
) -> Result<HalfRun> {
    let s = &ctx.profile.task_space;
    let kind: ModelKind = model.kind()?;
    // The row's own learner and rate (PD and RNE learn nothing; theirs is unused).
    let lc: LearnerConfig = learner(&ctx.catalog, &ctx.profile, robot, model)?;
    let train: Vec<String> = TRAIN.map(String::from).to_vec();
    let last = Arc::new(Mutex::new(None));
    let mut hooks = Hooks::default();
    if kind.is_learned() {
        let (k, l, lc2) = (kind.clone(), last.clone(), lc.clone());
        let n = ctx.catalog.robot(robot)?.model()?.nv();
        let m = lc.learned_joints(n).len();
        // The trainer thread owns its copy of the priors and kinds.
        let registry = ctx.catalog.registry.clone();
        hooks.learner = Some(Box::new(move || {
            let inner = NetworkLearner::new(k, m, &lc2, seed, &registry)?;
            Ok(Box::new(Capturing {
                inner: Box::new(inner),
                last: l,
            }) as Box<dyn Learner>)
        }));
    }
    let cfg = OnlineConfig {
        train: train.clone(),
        test: Vec::new(),
        iterations: s.iterations,
        learner: lc.clone(),
        ..base_config(files.0.clone(), robot, kind.clone(), seed, ctx)
    };
    let own = delan_control::run_online_with(&cfg, &ctx.catalog, hooks)
        .with_context(|| format!("{model} on {robot}'s training half"))?;
    let mut hooks = Hooks::default();
    let fixed = if kind.is_learned() {
        let p = last
            .lock()
            .expect("not poisoned")
            .take()
            .with_context(|| format!("{model} on {robot} published no model"))?;
        hooks.feedforward = Some(frozen(p, lc.joints.clone()));
        ModelKind::Pd
    } else {
        kind
    };
    let cfg = OnlineConfig {
        train: Vec::new(),
        test: train.clone(),
        iterations: 1,
        learner: lc,
        ..base_config(files.1.clone(), robot, fixed, seed, ctx)
    };
    let mirrored = delan_control::run_online_with(&cfg, &ctx.catalog, hooks)
        .with_context(|| format!("{model} on {robot}'s mirrored half"))?;
    Ok(HalfRun {
        robot: robot.into(),
        model: model.to_string(),
        seed,
        own_mean: own.train.tracking_error,
        mirrored_mean: mirrored.test.tracking_error,
        own: own.train.per_trajectory,
        mirrored: mirrored.test.per_trajectory,
        wall_seconds: own.wall_seconds + mirrored.wall_seconds,
    })
}

/// PD and RNE once, DeLaN and the FF-NN per seed, on every robot's two halves.
pub fn run(ctx: &Ctx) -> Result<TaskSpace> {
    let s = ctx.profile.task_space.clone();
    s.validate()?;
    s.check_names(&ctx.catalog)?;
    let dir: PathBuf = ctx.store.join("task-space-robots");
    let mut files = BTreeMap::new();
    let mut splits = Vec::new();
    let mut jobs: Vec<(String, Row, u64)> = Vec::new();
    for robot in &s.robots {
        files.insert(
            robot.clone(),
            (
                robot_file(&ctx.catalog, &dir, robot, "train", 1.0)?,
                robot_file(&ctx.catalog, &dir, robot, "mirrored", -1.0)?,
            ),
        );
        let (q0, a, _) = half_family(&ctx.catalog, robot, 1.0)?;
        splits.push(Split {
            robot: robot.clone(),
            q0,
            amplitude: a,
            train_range: [q0, q0 + 2.0 * a],
            test_range: [q0 - 2.0 * a, q0],
        });
        jobs.push((robot.clone(), Row::Pd, 0));
        jobs.push((robot.clone(), Row::Rne, 0));
        for seed in 0..ctx.profile.seeds as u64 {
            jobs.push((robot.clone(), Row::Ffnn, seed));
            jobs.push((robot.clone(), Row::Delan, seed));
        }
    }
    let runs = ctx.par_map(
        "online runs on two halves",
        &jobs,
        |(robot, model, seed)| one(ctx, robot, &files[robot], model, *seed),
    )?;
    Ok(TaskSpace {
        seeds: ctx.profile.seeds,
        steps_per_trajectory: ctx.profile.online_steps,
        settings: s,
        splits,
        runs,
    })
}

const MODELS: [Row; 4] = [Row::Pd, Row::Rne, Row::Ffnn, Row::Delan];

fn values(t: &TaskSpace, robot: &str, model: &Row, mirrored: bool) -> Vec<f64> {
    t.runs
        .iter()
        .filter(|r| r.robot == robot && r.model == *model)
        .map(|r| {
            if mirrored {
                r.mirrored_mean
            } else {
                r.own_mean
            }
        })
        .collect()
}

fn med(t: &TaskSpace, robot: &str, model: &Row, mirrored: bool) -> f64 {
    median(&values(t, robot, model, mirrored))
}

/// Per robot: each model's error on its own half (x = 0) and on the mirrored half (x = 1).
pub fn plot(t: &TaskSpace, path: &Path) -> Result<()> {
    let panels: Vec<Panel> = t
        .splits
        .iter()
        .map(|sp| Panel {
            title: format!(
                "{}: joint 1 trained on [{:.2}, {:.2}] rad, tested mirrored on [{:.2}, {:.2}]",
                sp.robot, sp.train_range[0], sp.train_range[1], sp.test_range[0], sp.test_range[1]
            ),
            x_label: "workspace half".into(),
            y_label: "tracking error, rad^2 (mean of cos_0, cos_1)".into(),
            log_y: true,
            categories: vec!["own (trained)".into(), "mirrored".into()],
            shade: vec![(0.5, 1.5)],
            series: MODELS
                .iter()
                .enumerate()
                .map(|(k, m)| {
                    // Side by side within each half: two conditions, not a curve.
                    let dx = 0.12 * (k as f64 - (MODELS.len() - 1) as f64 / 2.0);
                    let pts: Vec<_> = [false, true]
                        .iter()
                        .map(|&mir| {
                            band_point(f64::from(u8::from(mir)) + dx, &values(t, &sp.robot, m, mir))
                        })
                        .collect();
                    let s = Series::line(
                        plot::row_label(m),
                        colors::row(m),
                        pts.iter().map(|p| (p.0, p.1)).collect(),
                    )
                    .unjoined();
                    if super::online::kind(m).is_learned() {
                        s.with_band(pts.iter().map(|p| (p.0, p.2, p.3)).collect())
                    } else {
                        s
                    }
                })
                .collect(),
            ..Panel::default()
        })
        .collect();
    plot::line_figure(
        path,
        &format!(
            "Extrapolation to the mirrored half of the workspace: median, 5-95 % of {} runs",
            t.seeds
        ),
        &panels,
        2,
        (820, 540),
    )
}

/// Per robot: DeLaN better than the FF-NN on the mirrored half, and still usable there;
/// gated on both learners beating PD-only on their own half.
pub fn claims(t: &TaskSpace) -> Vec<Claim> {
    let f = t.settings.usable_factor;
    let mut out = Vec::new();
    for sp in &t.splits {
        let r = sp.robot.as_str();
        let learned = [("DeLaN", Row::Delan), ("FF-NN", Row::Ffnn)]
            .map(|(n, m)| (n.to_string(), med(t, r, &m, false)));
        let gate = super::online::learners_learned(
            med(t, r, &Row::Pd, false),
            &learned,
            "on the same half",
        );
        let (d_own, d_mir) = (med(t, r, &Row::Delan, false), med(t, r, &Row::Delan, true));
        let (f_own, f_mir) = (med(t, r, &Row::Ffnn, false), med(t, r, &Row::Ffnn, true));
        let (pd_mir, rne_mir) = (med(t, r, &Row::Pd, true), med(t, r, &Row::Rne, true));
        // Per-seed values for the intervals, the rows paired by seed; PD and RNE, run
        // once, repeat their one run.
        let per_seed = |m: &Row, mirrored: bool| -> Vec<f64> {
            let fixed = !super::online::kind(m).is_learned();
            by_seed(t.seeds, |seed| {
                t.runs
                    .iter()
                    .find(|x| x.robot == r && x.model == *m && (fixed || x.seed == seed))
                    .map(|x| {
                        if mirrored {
                            x.mirrored_mean
                        } else {
                            x.own_mean
                        }
                    })
            })
        };
        let (dm, fm, dow, pdm) = (
            per_seed(&Row::Delan, true),
            per_seed(&Row::Ffnn, true),
            per_seed(&Row::Delan, false),
            per_seed(&Row::Pd, true),
        );
        let ratio = |a: &[f64], b: &[f64], what: String, c: Criterion| {
            Test::new(
                what,
                paired_bootstrap(t.seeds, |pick| stat(a, pick) / stat(b, pick)),
                c,
            )
        };
        let claims = vec![
            Claim::judged(
                "task-space",
                &format!("{r}: DeLaN extrapolates to the mirrored half of the workspace better than the FF-NN (5.5)"),
                format!(
                    "median over {} runs, mean of the two cosines: mirrored half DeLaN {} vs FF-NN {} (own half {} vs {}; RNE {}, PD {}) (held if DeLaN is lower on the mirrored half)",
                    t.seeds,
                    sig(d_mir),
                    sig(f_mir),
                    sig(d_own),
                    sig(f_own),
                    sig(rne_mir),
                    sig(pd_mir)
                ),
                vec![ratio(&fm, &dm, "FF-NN / DeLaN median error, mirrored half".into(), Criterion::Above(1.0))],
            ),
            Claim::judged(
                "task-space",
                &format!("{r}: DeLaN maintains usable results in the region it was not trained in (5.5)"),
                format!(
                    "DeLaN mirrored {} = {:.1}x its own half {}; PD-only mirrored {} (held if <= {f}x its own half and below PD-only)",
                    sig(d_mir),
                    d_mir / d_own,
                    sig(d_own),
                    sig(pd_mir)
                ),
                vec![
                    ratio(&dm, &dow, "DeLaN mirrored / own half".into(), Criterion::AtMost(f)),
                    ratio(&pdm, &dm, "PD / DeLaN median error, mirrored half".into(), Criterion::Above(1.0)),
                ],
            ),
        ];
        out.extend(Claim::gated(claims, gate));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reproduce::report::assert_verdicts;

    fn result(errors: &[(Row, f64, f64)]) -> TaskSpace {
        let runs = errors
            .iter()
            .flat_map(|&(ref m, own, mir)| {
                (0..3).map(move |seed| HalfRun {
                    robot: "two-link".into(),
                    model: m.to_string(),
                    seed,
                    own: BTreeMap::new(),
                    mirrored: BTreeMap::new(),
                    own_mean: own,
                    mirrored_mean: mir,
                    wall_seconds: 0.0,
                })
            })
            .collect();
        TaskSpace {
            settings: Settings {
                robots: vec!["two-link".into()],
                iterations: 1,
                usable_factor: 10.0,
            },
            seeds: 3,
            steps_per_trajectory: 1,
            splits: vec![Split {
                robot: "two-link".into(),
                q0: 0.0,
                amplitude: 1.0,
                train_range: [0.0, 2.0],
                test_range: [-2.0, 0.0],
            }],
            runs,
        }
    }

    #[test]
    fn delan_extrapolating_better_and_usably_holds() {
        let t = result(&[
            (Row::Pd, 100.0, 150.0),
            (Row::Rne, 1.0, 1.0),
            (Row::Ffnn, 2.0, 80.0),
            (Row::Delan, 3.0, 20.0),
        ]);
        let c = claims(&t);
        assert_eq!(c.len(), 2);
        assert_verdicts(&c, true);
    }

    #[test]
    fn delan_worse_than_the_ffnn_or_unusable_is_not_held() {
        // Better than the FF-NN but 40x its own half (> 10x).
        let t = result(&[
            (Row::Pd, 100.0, 150.0),
            (Row::Rne, 1.0, 1.0),
            (Row::Ffnn, 2.0, 200.0),
            (Row::Delan, 3.0, 120.0),
        ]);
        let c = claims(&t);
        assert!(c[0].held && !c[1].held, "{c:?}");
        // Worse than the FF-NN, within 10x, but not below PD-only... below here: only the
        // first fails.
        let t = result(&[
            (Row::Pd, 100.0, 150.0),
            (Row::Rne, 1.0, 1.0),
            (Row::Ffnn, 2.0, 10.0),
            (Row::Delan, 3.0, 20.0),
        ]);
        let c = claims(&t);
        assert!(!c[0].held && c[1].held, "{c:?}");
        // Within 10x but above PD-only on the mirrored half.
        let t = result(&[
            (Row::Pd, 100.0, 25.0),
            (Row::Rne, 1.0, 1.0),
            (Row::Ffnn, 5.0, 80.0),
            (Row::Delan, 3.0, 28.0),
        ]);
        assert!(!claims(&t)[1].held);
    }

    #[test]
    fn a_learner_worse_than_pd_on_its_own_half_fails_the_set_up() {
        let t = result(&[
            (Row::Pd, 100.0, 150.0),
            (Row::Rne, 1.0, 1.0),
            (Row::Ffnn, 130.0, 80.0),
            (Row::Delan, 3.0, 20.0),
        ]);
        for c in claims(&t) {
            assert!(!c.held);
            let why = c.set_up_failed.expect("set-up failed");
            assert!(why.contains("FF-NN 130 >= PD-only 100"), "{why}");
        }
    }

    #[test]
    fn the_halves_mirror_the_first_joint_about_the_cosine_centre() {
        // The two-link cosines: q0 = -0.3, A = 0.3 pi on the first joint.
        let (c, a, train) = half_family(&Catalog::builtin(), "two-link", 1.0).unwrap();
        let (_, _, mirror) = half_family(&Catalog::builtin(), "two-link", -1.0).unwrap();
        assert_eq!(c, -0.3);
        assert!((a - 0.3 * std::f64::consts::PI).abs() < 1e-15);
        let arm = Catalog::builtin()
            .robot("two-link")
            .unwrap()
            .model()
            .unwrap();
        let lim = (arm.lower_limits(), arm.upper_limits());
        let st = train.spec("cos_0", 0.1, &lim.0, &lim.1).unwrap();
        let sm = mirror.spec("cos_0", 0.1, &lim.0, &lim.1).unwrap();
        for k in 0..200 {
            let t = k as f64 * 0.04;
            let (qt, qdt, _) = st.analytic(t);
            let (qm, qdm, _) = sm.analytic(t);
            // Joint 0 mirrored about q0 and inside its half; joint 1 unchanged.
            assert!((qm[0] - (2.0 * c - qt[0])).abs() < 1e-12);
            assert!((qdm[0] + qdt[0]).abs() < 1e-12);
            assert!(qt[0] >= c - 1e-12 && qt[0] <= c + 2.0 * a + 1e-12);
            assert!(qm[0] <= c + 1e-12 && qm[0] >= c - 2.0 * a - 1e-12);
            assert_eq!(qm[1], qt[1]);
        }
    }
}
