//! `friction-residual` (thesis 4.3.3, fig. 4.7): DeLaN trained offline on data of the WAM
//! plant with joint friction; its per-sample error binned over |qd| per joint.
//!
//! The data are what the robot measured while executing the cosines at several velocity
//! scales under PD + the nominal RNE feed-forward, as the thesis recorded its real-robot
//! data. Whole trajectories split the data: cos_0 at every scale trains, cos_1 at every
//! scale is evaluated (a random split over the samples of a 100 Hz time series would put
//! neighbouring, nearly identical samples on both sides). The same pipeline on the
//! frictionless (but equally perturbed) plant is the control: if friction is what DeLaN
//! misses, the error's correlation with |qd| should be much weaker there.
use super::common::{concat, online, train_offline};
use super::plot::{self, colors, Panel, Series};
use super::report::{Claim, Test};
use super::row::Row;
use super::stats::{median, median_at, paired_bootstrap, quantile, sig, spearman, Criterion};
use super::{Criteria, Ctx};
use anyhow::Result;
use delan_control::{Clock, ModelKind, OnlineConfig, PlantConfig, TrajectoryKind};
use delan_core::train::metrics::predict;
use delan_core::Samples;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The thesis' bin width, rad/s.
const BIN: f64 = 0.1;
/// Training samples per second of trajectory (every 5th 500 Hz step).
pub(super) const STRIDE: usize = 5;

/// One |qd| bin: its centre, sample count and share, and the error's median and 5-95 %.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Bin {
    /// Bin centre, rad/s.
    pub qd: f64,
    pub count: usize,
    /// Share of the evaluated samples in this bin.
    pub share: f64,
    pub median: f64,
    pub p5: f64,
    pub p95: f64,
}

/// The error binned over one joint's |qd|, with the rank correlation of the two.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JointBins {
    pub joint: usize,
    /// Whether the desired trajectories move the joint; the WAM cosines hold the last three
    /// joints still, so whatever they do is the controller's doing and says nothing about
    /// the model class.
    pub moving: bool,
    /// Spearman's rho between |qd_j| and the per-sample error.
    pub spearman: f64,
    pub bins: Vec<Bin>,
}

/// DeLaN trained offline on one plant's samples: test MSE and per-joint bins.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PlantResult {
    pub plant: String,
    /// The run's seed: the plant's inertia perturbation and DeLaN's initialisation (absent,
    /// 0, in results of the one-seed first edition).
    #[serde(default)]
    pub seed: u64,
    pub train_samples: usize,
    pub test_samples: usize,
    pub test_mse: f64,
    pub test_mse_per_joint: Vec<f64>,
    pub joints: Vec<JointBins>,
    pub train_seconds: f64,
}

/// The `friction-residual` experiment: the friction plant and its frictionless control.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Friction {
    pub robot: String,
    pub scales: Vec<f64>,
    pub steps: usize,
    pub friction_plant: PlantConfig,
    /// Per seed: each friction plant, then the frictionless control ([`PLANTS`] order).
    pub results: Vec<PlantResult>,
    /// Seeds per plant (1 in the first edition's results).
    #[serde(default = "one")]
    pub seeds: usize,
}

fn one() -> usize {
    1
}

/// The plants, by name: the WAM's `wam-like` friction (Coulomb-dominated at these speeds);
/// a viscous-dominated one (its viscous coefficients 3x, its Coulomb levels 0.1x, fixed
/// before its first run), whose friction grows with speed; and the frictionless control,
/// equally perturbed.
pub const PLANTS: [&str; 3] = ["friction", "viscous-dominated", "frictionless control"];

/// The plant named `name` of [`PLANTS`], from the WAM's `wam-like` preset.
pub(super) fn plant(ctx: &Ctx, name: &str) -> Result<PlantConfig> {
    let with = ctx.catalog.robot("wam7")?.plant("wam-like")?;
    Ok(match name {
        "friction" => with,
        "viscous-dominated" => PlantConfig {
            friction: with.friction.as_ref().map(|f| delan_control::FrictionSpec {
                viscous: f.viscous.iter().map(|v| 3.0 * v).collect(),
                coulomb: f.coulomb.iter().map(|c| 0.1 * c).collect(),
                stribeck: None,
            }),
            ..with
        },
        "frictionless control" => PlantConfig {
            friction: None,
            ..with
        },
        other => anyhow::bail!("unknown friction-residual plant '{other}'"),
    })
}

/// Labelled executions' samples, and per joint whether the desired trajectories move it.
pub(super) type Executions = (Vec<(String, Samples)>, Vec<bool>);

/// The executions of cos_0 and cos_1 at the profile's scales on `plant` under PD + nominal
/// RNE, in that order (cos_0 at each scale, then cos_1), each with its label and samples at
/// [`STRIDE`], and per joint whether the desired trajectories move it.
pub(super) fn executions(ctx: &Ctx, plant: &PlantConfig, seed: u64) -> Result<Executions> {
    let test: Vec<String> = ["cos_0", "cos_1"]
        .iter()
        .flat_map(|c| {
            ctx.profile
                .friction_scales
                .iter()
                .map(move |s| format!("{c}@{s}"))
        })
        .collect();
    let cfg = OnlineConfig {
        robot: "wam7".into(),
        trajectories: TrajectoryKind::Cosine,
        train: Vec::new(),
        test,
        model: ModelKind::Rne,
        iterations: 1,
        seed,
        clock: Clock::Lockstep,
        data: ctx.data_path.clone(),
        plant: plant.clone(),
        ..OnlineConfig::default()
    };
    let (_, kept, samples) = online(&ctx.catalog, &cfg, |_| true, Some(STRIDE))?;
    let n = kept.first().map_or(0, |k| k.n_dof);
    let moving = (0..n)
        .map(|j| {
            kept.iter().any(|k| {
                let q = k.q_des.iter().skip(j).step_by(n);
                let (lo, hi) = q.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                    (a.min(*v), b.max(*v))
                });
                hi - lo > 1e-6
            })
        })
        .collect();
    // The hook sees the executions in the order of `test`: cos_0 at each scale, then cos_1.
    if samples.len() != kept.len() || kept.iter().any(|k| !k.label.starts_with("cos_")) {
        anyhow::bail!("friction-residual: executions and their samples do not pair up");
    }
    let runs = kept.iter().map(|k| k.label.clone()).zip(samples).collect();
    Ok((runs, moving))
}

/// [`executions`] split by whole trajectories: cos_0's samples at every scale train, cos_1's
/// are evaluated.
fn collect(ctx: &Ctx, plant: &PlantConfig, seed: u64) -> Result<(Samples, Samples, Vec<bool>)> {
    let (runs, moving) = executions(ctx, plant, seed)?;
    let (train, test) = split_by_cosine(runs);
    Ok((concat(&train)?, concat(&test)?, moving))
}

/// The samples of the cos_0 executions and those of the others (cos_1), in order.
pub(super) fn split_by_cosine(runs: Vec<(String, Samples)>) -> (Vec<Samples>, Vec<Samples>) {
    let (train, test): (Vec<_>, Vec<_>) =
        runs.into_iter().partition(|(l, _)| l.starts_with("cos_0"));
    let strip = |v: Vec<(String, Samples)>| v.into_iter().map(|(_, s)| s).collect::<Vec<_>>();
    (strip(train), strip(test))
}

fn bins(qd: &[f64], err: &[f64]) -> Vec<Bin> {
    let top = qd.iter().cloned().fold(0.0, f64::max);
    let k = (top / BIN).floor() as usize + 1;
    let mut buckets: Vec<Vec<f64>> = vec![Vec::new(); k];
    for (v, e) in qd.iter().zip(err) {
        buckets[((v / BIN).floor() as usize).min(k - 1)].push(*e);
    }
    let total = err.len().max(1) as f64;
    buckets
        .iter()
        .enumerate()
        .filter(|(_, b)| !b.is_empty())
        .map(|(i, b)| Bin {
            qd: (i as f64 + 0.5) * BIN,
            count: b.len(),
            share: b.len() as f64 / total,
            median: median(b),
            p5: quantile(b, 0.05),
            p95: quantile(b, 0.95),
        })
        .collect()
}

fn evaluate_plant(ctx: &Ctx, name: &str, seed: u64) -> Result<PlantResult> {
    let (train, test, moving) = collect(ctx, &plant(ctx, name)?, seed)?;
    // The primary row's learner: the thesis prior on the WAM's default settings.
    let learner = super::common::learner(&ctx.catalog, &ctx.profile, "wam7", &Row::Delan)?;
    let model_cfg =
        delan_control::online::NetworkLearner::model_config(ModelKind::Delan, 7, &learner)?;
    let (model, report) = train_offline(
        &ctx.catalog,
        &model_cfg,
        &train,
        ctx.profile.friction_steps,
        learner.training.lr,
        learner.training.loss,
        seed,
    )?;
    let pred = predict(&model, &test)?;
    let n = test.n_dof;
    // The thesis' per-sample error: the mean over joints of the squared torque error.
    let err: Vec<f64> = pred
        .torque
        .chunks(n)
        .zip(test.tau.chunks(n))
        .map(|(p, t)| p.iter().zip(t).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / n as f64)
        .collect();
    let m = delan_core::train::metrics::metrics(&pred, &test);
    let joints = (0..n)
        .map(|j| {
            let qd: Vec<f64> = test.qd.iter().skip(j).step_by(n).map(|v| v.abs()).collect();
            JointBins {
                joint: j,
                moving: moving[j],
                spearman: spearman(&qd, &err),
                bins: bins(&qd, &err),
            }
        })
        .collect();
    Ok(PlantResult {
        plant: name.into(),
        seed,
        train_samples: train.len(),
        test_samples: test.len(),
        test_mse: m.torque_mse,
        test_mse_per_joint: m.torque_mse_per_joint,
        joints,
        train_seconds: report.train_seconds,
    })
}

/// Per seed, collects every plant's data, trains DeLaN on cos_0 of each, bins the errors on
/// cos_1.
pub fn run(ctx: &Ctx) -> Result<Friction> {
    let seeds = ctx.profile.seeds;
    let jobs: Vec<(&str, u64)> = (0..seeds as u64)
        .flat_map(|seed| PLANTS.iter().map(move |p| (*p, seed)))
        .collect();
    let results = ctx.par_map("DeLaN on WAM plant data", &jobs, |(name, seed)| {
        evaluate_plant(ctx, name, *seed)
    })?;
    Ok(Friction {
        robot: "wam7".into(),
        scales: ctx.profile.friction_scales.clone(),
        steps: ctx.profile.friction_steps,
        friction_plant: plant(ctx, "friction")?,
        results,
        seeds,
    })
}

/// Fig. 4.7: median and 5-95 % error per |qd| bin per moving joint, plus sample shares.
pub fn plot(f: &Friction, path: &Path) -> Result<()> {
    let Some(fr) = f.results.first() else {
        anyhow::bail!("no results to draw");
    };
    // Seed 0's runs: the thesis draws one model per plant.
    let control = f
        .results
        .iter()
        .find(|r| r.plant == "frictionless control" && r.seed == 0);
    // Bins holding under 0.5 % of the samples are too thin for percentiles.
    let keep = |b: &&Bin| b.share >= 0.005;
    let panels: Vec<Panel> = fr
        .joints
        .iter()
        .filter(|j| j.moving)
        .map(|j| {
            let b: Vec<&Bin> = j.bins.iter().filter(keep).collect();
            let mut series = vec![Series::line(
                format!("friction plant, median (rho {:.2})", j.spearman),
                colors::FFNN,
                b.iter().map(|x| (x.qd, x.median)).collect(),
            )
            .with_band(b.iter().map(|x| (x.qd, x.p5.max(1e-12), x.p95)).collect())];
            if let Some(c) = control.and_then(|c| c.joints.get(j.joint)) {
                let cb: Vec<&Bin> = c.bins.iter().filter(keep).collect();
                series.push(
                    Series::line(
                        format!("frictionless control, median (rho {:.2})", c.spearman),
                        colors::GREY,
                        cb.iter().map(|x| (x.qd, x.median)).collect(),
                    )
                    .dashed(),
                );
            }
            Panel {
                title: format!("joint {}", j.joint + 1),
                x_label: "|qd|, rad/s (bins of 0.1)".into(),
                y_label: "per-sample torque MSE, (N m)^2".into(),
                log_y: true,
                series,
                ..Panel::default()
            }
        })
        .collect();
    plot::line_figure(
        path,
        "DeLaN's offline error on the WAM friction plant over joint speed, 5-95 % band (fig. 4.7)",
        &panels,
        4,
        (560, 420),
    )?;
    // Sample shares (the thesis' green dashed line) in a companion figure.
    let shares: Vec<Panel> = fr
        .joints
        .iter()
        .filter(|j| j.moving)
        .map(|j| Panel {
            title: format!("joint {}", j.joint + 1),
            x_label: "|qd|, rad/s".into(),
            y_label: "samples in bin, %".into(),
            series: vec![Series::line(
                "share of samples",
                colors::PD,
                j.bins.iter().map(|b| (b.qd, 100.0 * b.share)).collect(),
            )
            .dashed()],
            ..Panel::default()
        })
        .collect();
    let mut s = path.with_extension("").into_os_string();
    s.push("-samples.png");
    plot::line_figure(
        Path::new(&s),
        "Samples per |qd| bin, friction plant",
        &shares,
        4,
        (560, 360),
    )
}

/// The error-versus-|qd| claim per friction plant, against the frictionless control of the
/// same seed: rho above `friction_rho_min` on a majority of the moving joints, and a mean rho
/// above the control's; each the median over seeds with its paired seed interval.
pub fn claims(f: &Friction, cr: &Criteria) -> Vec<Claim> {
    let rho_min = cr.friction_rho_min;
    let of = |plant: &str, seed: u64| {
        f.results
            .iter()
            .find(|r| r.plant == plant && r.seed == seed)
    };
    let rho = |r: Option<&PlantResult>| -> Vec<f64> {
        r.map(|r| {
            r.joints
                .iter()
                .filter(|j| j.moving)
                .map(|j| j.spearman)
                .collect()
        })
        .unwrap_or_default()
    };
    let mean = |v: &[f64]| super::stats::mean(v);
    let list = |v: &[f64]| {
        v.iter()
            .map(|r| format!("{r:.2}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let seeds = f.seeds.max(1);
    let control: Vec<f64> = (0..seeds as u64)
        .map(|s| mean(&rho(of("frictionless control", s))))
        .collect();
    let mut out = Vec::new();
    for plant in PLANTS.iter().filter(|p| **p != "frictionless control") {
        // Results of the first edition have the one friction plant only.
        if !f.results.iter().any(|r| r.plant == *plant) {
            continue;
        }
        let share: Vec<f64> = (0..seeds as u64)
            .map(|s| {
                let r = rho(of(plant, s));
                if r.is_empty() {
                    f64::NAN
                } else {
                    r.iter().filter(|x| **x > rho_min).count() as f64 / r.len() as f64
                }
            })
            .collect();
        let means: Vec<f64> = (0..seeds as u64)
            .map(|s| mean(&rho(of(plant, s))))
            .collect();
        let (fr, ctl) = (rho(of(plant, 0)), rho(of("frictionless control", 0)));
        let claim = if *plant == "friction" {
            "On the friction plant DeLaN's error is correlated with |qd|: friction is missing from the Euler-Lagrange prior (4.3.3, fig. 4.7)".to_string()
        } else {
            format!("On the {plant} friction plant DeLaN's error is correlated with |qd|: friction is missing from the Euler-Lagrange prior (4.3.3)")
        };
        out.push(Claim::judged(
            "friction-residual",
            &claim,
            format!(
                "{seeds} seeds; seed 0: test torque MSE {plant} plant {}, frictionless control {}. Spearman rho(|qd_j|, error) per moving joint: {plant} plant {} (mean {:.2}), frictionless control {} (mean {:.2}); median over seeds of the mean rho: {plant} {:.2}, control {:.2} (held if rho > {rho_min} on a majority of the moving joints and the mean exceeds the control's). The still joints, whose motion is only the controller's chatter, were excluded after the first run; over all joints seed 0's rho are {}",
                of(plant, 0).map_or("-".into(), |r| sig(r.test_mse)),
                of("frictionless control", 0).map_or("-".into(), |r| sig(r.test_mse)),
                list(&fr),
                mean(&fr),
                list(&ctl),
                mean(&ctl),
                median(&means),
                median(&control),
                list(
                    &of(plant, 0)
                        .map(|r| r.joints.iter().map(|j| j.spearman).collect::<Vec<_>>())
                        .unwrap_or_default()
                )
            ),
            vec![
                Test::new(
                    format!("median share of moving joints with rho > {rho_min}, {plant}"),
                    paired_bootstrap(seeds, |pick| median_at(&share, pick)),
                    Criterion::Above(0.5),
                ),
                Test::new(
                    format!("median mean rho, {plant} minus control"),
                    paired_bootstrap(seeds, |pick| {
                        median_at(&means, pick) - median_at(&control, pick)
                    }),
                    Criterion::Above(0.0),
                ),
            ],
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::report::Verdict;
    use super::*;

    /// Results with these rho per moving joint (two moving joints, one still) per plant and
    /// seed.
    fn result(rhos: &[(&str, u64, [f64; 2])], seeds: usize) -> Friction {
        let joint = |j: usize, moving: bool, rho: f64| JointBins {
            joint: j,
            moving,
            spearman: rho,
            bins: Vec::new(),
        };
        Friction {
            robot: "wam7".into(),
            scales: vec![1.0],
            steps: 1,
            friction_plant: PlantConfig::default(),
            seeds,
            results: rhos
                .iter()
                .map(|&(plant, seed, [a, b])| PlantResult {
                    plant: plant.into(),
                    seed,
                    train_samples: 1,
                    test_samples: 1,
                    test_mse: 1.0,
                    test_mse_per_joint: vec![1.0; 3],
                    joints: vec![joint(0, true, a), joint(1, true, b), joint(2, false, 0.9)],
                    train_seconds: 0.0,
                })
                .collect(),
        }
    }

    #[test]
    fn each_friction_plant_is_judged_against_the_control_over_seeds() {
        let cr = super::super::Profile::named("quick").unwrap().criteria;
        let hi = cr.friction_rho_min + 0.3;
        let lo = cr.friction_rho_min - 0.3;
        let mut rows = Vec::new();
        for seed in 0..3 {
            rows.push(("friction", seed, [hi, hi]));
            // The viscous plant: correlated on one seed only.
            rows.push((
                "viscous-dominated",
                seed,
                if seed == 0 { [hi, hi] } else { [lo, lo] },
            ));
            rows.push(("frictionless control", seed, [lo, lo]));
        }
        let c = claims(&result(&rows, 3), &cr);
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].verdict(), Verdict::Held, "{:?}", c[0].tests);
        assert!(c[1].claim.contains("viscous-dominated"));
        // One seed in three is no majority of seeds, but a resample can draw it twice.
        assert_eq!(c[1].verdict(), Verdict::Inconclusive, "{:?}", c[1].tests);
        // The first edition's one-seed result (no viscous plant): one claim, as before.
        let old = result(
            &[
                ("friction", 0, [hi, lo]),
                ("frictionless control", 0, [lo, lo]),
            ],
            1,
        );
        let c = claims(&old, &cr);
        assert_eq!(c.len(), 1);
        // One of two moving joints above the threshold is not a majority.
        assert_eq!(c[0].verdict(), Verdict::NotHeld, "{:?}", c[0].tests);
    }

    #[test]
    fn bins_of_width_0_1() {
        let qd = [0.05, 0.15, 0.16, 0.31, 0.0];
        let err = [1.0, 2.0, 4.0, 8.0, 3.0];
        let b = bins(&qd, &err);
        // Bins [0, 0.1), [0.1, 0.2), [0.3, 0.4); the empty [0.2, 0.3) is left out.
        assert_eq!(b.iter().map(|b| b.count).collect::<Vec<_>>(), [2, 2, 1]);
        assert!((b[0].qd - 0.05).abs() < 1e-12 && (b[2].qd - 0.35).abs() < 1e-12);
        assert_eq!(b[0].median, 2.0);
        assert_eq!(b[1].median, 3.0);
        assert!((b.iter().map(|b| b.share).sum::<f64>() - 1.0).abs() < 1e-12);
    }
}
