//! `friction-prior` (thesis 5.3 after 4.3.1 and 4.3.3): the WAM cosine experiment with the
//! priors that model what the rigid-body prior cannot, beside the energy and thesis priors,
//! the FF-NN, the RNE model and PD only.
//!
//! The thesis found DeLaN's error on the WAM growing with |qd| (friction is not in the
//! Euler-Lagrange prior) and the FF-NN tracking the training cosines best, and expected
//! that a prior with friction (or a FF-NN residual beside the prior, sec. 5.3) "closes most
//! of the gap to the FF-NN while keeping its extrapolation". Each model learns online on
//! cos_0 and cos_1 at 1x and is tested up to the largest velocity scale, on each plant of
//! the profile: `wam-like` (the robot's preset: cable-drive friction and 10 % perturbed
//! inertias), `friction-only` (the same friction, nominal inertias, so the nominal RNE
//! model misses only the friction) and `stribeck` (the preset with Stribeck friction added:
//! static friction twice the Coulomb level near rest, decaying over 0.1 rad/s, which the
//! friction prior's default viscous + Coulomb form cannot represent: a misspecified
//! friction model).
use super::common::learner;
use super::common::online;
use super::online::{cosine_table, curve, label, learners_learned, Cosine, CosineRun, COSINES};
use super::plot::RGBColor;
use super::plot::{self, colors, Panel, Series};
use super::report::{Claim, Test};
use super::row::Row;
use super::stats::{median_at as med, paired_bootstrap, sig, Criterion};
use super::Ctx;
use anyhow::{bail, Context, Result};
use delan_control::{Clock, LearnerConfig, ModelKind, OnlineConfig, PlantConfig, TrajectoryKind};
use delan_core::PriorConfig;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The plants a profile can name.
pub const PLANTS: [&str; 4] = ["wam-like", "friction-only", "stribeck", "nominal"];

/// The `stribeck` plant's Stribeck term, fixed before its first run: an excess static level
/// equal to each joint's Coulomb level (static friction 2x Coulomb, within the 1.2-2x
/// static-to-Coulomb ratios usual for geared and cable drives) and a Stribeck velocity of
/// 0.1 rad/s, so the excess is under 2 % of itself (e^-4) above 0.2 rad/s: it acts around
/// each reversal of a joint, where the joint's velocity passes through zero.
pub const STRIBECK: (f64, f64) = (1.0, 0.1);

/// The profile's `[friction_prior]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// WAM plants: `wam-like` (the robot's preset), `friction-only` (its friction on the
    /// nominal inertias), `stribeck` (the preset plus Stribeck friction, [`STRIBECK`]) or
    /// `nominal`.
    pub plants: Vec<String>,
    /// DeLaN priors, one row each (registry names, with the WAM's mass-matrix settings);
    /// must include `energy`, the base the `friction` and `residual` priors wrap.
    pub priors: Vec<String>,
    /// Passes over cos_0 and cos_1.
    pub iterations: usize,
    /// Velocity scales tested (1 must be among them: the training trajectories).
    pub scales: Vec<f64>,
    /// "Closes most of the gap to the FF-NN": at 1x a non-conservative prior's error is at
    /// most e_ffnn + (1 - closure) max(e_energy - e_ffnn, 0).
    pub closure: f64,
    /// "Keeping its extrapolation": at the largest scale its error is below the FF-NN's and
    /// at most this factor times the energy prior's.
    pub extrapolation_factor: f64,
}

impl Settings {
    /// Rejects settings the experiment cannot run or judge with, naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.plants.is_empty() {
            bail!("friction_prior.plants must name at least one plant");
        }
        for p in &self.plants {
            if !PLANTS.contains(&p.as_str()) {
                bail!(
                    "friction_prior.plants: unknown plant '{p}' ({})",
                    PLANTS.join(", ")
                );
            }
        }
        if !self.priors.iter().any(|p| p == "energy") {
            bail!(
                "friction_prior.priors must include 'energy' (the base of friction and residual)"
            );
        }
        if self.iterations == 0 {
            bail!("friction_prior.iterations must be at least 1");
        }
        check_scales("friction_prior.scales", &self.scales)?;
        if !(self.closure > 0.0 && self.closure <= 1.0) {
            bail!(
                "friction_prior.closure must be in (0, 1], got {}",
                self.closure
            );
        }
        if !(self.extrapolation_factor.is_finite() && self.extrapolation_factor >= 1.0) {
            bail!(
                "friction_prior.extrapolation_factor must be >= 1, got {}",
                self.extrapolation_factor
            );
        }
        Ok(())
    }
}

/// Positive, finite, increasing velocity scales that include 1 (the training cosines).
pub(crate) fn check_scales(field: &str, scales: &[f64]) -> Result<()> {
    if scales.is_empty() || scales.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        bail!("{field} must list positive, finite velocity scales");
    }
    if scales.first() != Some(&1.0) || scales.windows(2).any(|w| w[0] >= w[1]) {
        bail!("{field} must start at 1 (the training cosines) and increase, got {scales:?}");
    }
    Ok(())
}

/// One online cosine run to do: its key in the results, model, learner, plant and seed.
#[derive(Clone, Debug)]
pub(crate) struct CosineJob {
    pub key: String,
    pub model: ModelKind,
    pub learner: LearnerConfig,
    pub plant: PlantConfig,
    pub seed: u64,
}

/// cos_0 and cos_1 at each of `scales` (`cos_k@s`).
pub(crate) fn scaled_cosines(scales: &[f64]) -> Vec<String> {
    COSINES
        .iter()
        .flat_map(|c| scales.iter().map(move |s| label(c, *s)))
        .collect()
}

/// Runs `jobs` on `robot`'s cosines: trained on cos_0 and cos_1 at 1x for `iterations`
/// passes, then tested on `test`. The results keep the order of `jobs`, each with its
/// online report.
pub(crate) fn cosine_runs(
    ctx: &Ctx,
    what: &str,
    robot: &str,
    iterations: usize,
    test: &[String],
    jobs: &[CosineJob],
) -> Result<Vec<(CosineRun, delan_control::OnlineReport)>> {
    ctx.par_map(what, jobs, |j| {
        let cfg = OnlineConfig {
            robot: robot.into(),
            trajectories: TrajectoryKind::Cosine,
            train: COSINES.map(String::from).to_vec(),
            test: test.to_vec(),
            model: j.model.clone(),
            iterations,
            seed: j.seed,
            clock: Clock::Lockstep,
            data: ctx.data_path.clone(),
            learner: j.learner.clone(),
            plant: j.plant.clone(),
            ..OnlineConfig::default()
        };
        let (report, _, _) = online(&ctx.catalog, &cfg, |_| false, None)?;
        Ok((
            CosineRun {
                model: j.key.clone(),
                seed: j.seed,
                errors: report.test.per_trajectory.clone(),
                train_history: report.train_history.clone(),
                wall_seconds: report.wall_seconds,
            },
            report,
        ))
    })
}

/// The `friction-prior` experiment: one cosine experiment per plant.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FrictionPrior {
    pub settings: Settings,
    /// Each DeLaN row's prior as resolved (the key of its runs is `delan-<name>`).
    pub priors: Vec<PriorConfig>,
    /// Names of the plants, in the order of `plants`.
    pub plant_names: Vec<String>,
    /// Per plant: every run's error per trajectory and scale (the `wam-cosine` format).
    pub plants: Vec<Cosine>,
}

fn plant_of(ctx: &Ctx, name: &str) -> Result<PlantConfig> {
    let wam = ctx.catalog.robot("wam7")?;
    Ok(match name {
        "wam-like" => wam.plant("wam-like")?,
        "friction-only" => PlantConfig {
            inertia_perturbation: 0.0,
            ..wam.plant("wam-like")?
        },
        "stribeck" => {
            let mut p = wam.plant("wam-like")?;
            let f = p
                .friction
                .as_mut()
                .context("the wam-like preset has friction")?;
            f.stribeck = Some(delan_control::StribeckSpec {
                levels: f.coulomb.iter().map(|c| STRIBECK.0 * c).collect(),
                velocity: STRIBECK.1,
            });
            p
        }
        "nominal" => PlantConfig::default(),
        other => bail!("unknown plant '{other}'"),
    })
}

/// PD and RNE once, the FF-NN and DeLaN with every prior per seed, on every plant.
pub fn run(ctx: &Ctx) -> Result<FrictionPrior> {
    let s = ctx.profile.friction_prior.clone();
    s.validate()?;
    let wam = ctx.catalog.robot("wam7")?;
    let registry = &ctx.catalog.registry;
    let priors: Vec<PriorConfig> = s
        .priors
        .iter()
        .map(|name| Ok(wam.prior(registry, name, None)?))
        .collect::<Result<_>>()?;
    // Every row at its own learner and rate: the FF-NN's, and each DeLaN row's network and
    // rate with its prior as resolved for the WAM (PD and RNE learn nothing).
    let ffnn = learner(&ctx.catalog, &ctx.profile, "wam7", &Row::Ffnn)?;
    let rows: Vec<LearnerConfig> = s
        .priors
        .iter()
        .zip(&priors)
        .map(|(name, prior)| {
            Ok(LearnerConfig {
                prior: prior.clone(),
                ..learner(&ctx.catalog, &ctx.profile, "wam7", &Row::delan(name))?
            })
        })
        .collect::<Result<_>>()?;
    let mut jobs = Vec::new();
    for name in &s.plants {
        let plant = plant_of(ctx, name)?;
        let job = |key: Row, model: ModelKind, lc: LearnerConfig, seed: u64| CosineJob {
            key: key.to_string(),
            model,
            learner: lc,
            plant: plant.clone(),
            seed,
        };
        jobs.push(job(Row::Pd, ModelKind::Pd, ffnn.clone(), 0));
        jobs.push(job(Row::Rne, ModelKind::Rne, ffnn.clone(), 0));
        for seed in 0..ctx.profile.seeds as u64 {
            jobs.push(job(Row::Ffnn, ModelKind::Ffnn, ffnn.clone(), seed));
            for (name, lc) in s.priors.iter().zip(&rows) {
                jobs.push(job(Row::delan(name), ModelKind::Delan, lc.clone(), seed));
            }
        }
    }
    let mut runs = cosine_runs(
        ctx,
        "online runs, WAM priors",
        "wam7",
        s.iterations,
        &scaled_cosines(&s.scales),
        &jobs,
    )?
    .into_iter()
    .map(|(run, _)| run);
    let per_plant = jobs.len() / s.plants.len();
    let defaults = OnlineConfig::default();
    let plants = s
        .plants
        .iter()
        .map(|name| {
            let runs: Vec<_> = runs.by_ref().take(per_plant).collect();
            Ok(Cosine {
                robot: "wam7".into(),
                models: super::online::models_of(&runs),
                plant: plant_of(ctx, name)?,
                scales: s.scales.clone(),
                seeds: ctx.profile.seeds,
                iterations: s.iterations,
                steps_per_trajectory: ctx.profile.online_steps,
                beta: defaults.cosine_beta,
                duration: defaults.cosine_duration,
                runs,
            })
        })
        .collect::<Result<_>>()?;
    Ok(FrictionPrior {
        plant_names: s.plants.clone(),
        settings: s,
        priors,
        plants,
    })
}

/// The models of the figure and claims in drawing order: key, label, colour, learned.
fn models(s: &Settings) -> Vec<(Row, String, RGBColor, bool)> {
    let mut v = vec![
        (Row::Pd, "PD only".to_string(), colors::PD, false),
        (Row::Rne, "RNE (nominal)".into(), colors::RNE, false),
        (Row::Ffnn, "FF-NN".into(), colors::FFNN, true),
    ];
    for p in &s.priors {
        v.push((
            Row::delan(p),
            format!("DeLaN, {p} prior"),
            prior_color(p),
            true,
        ));
    }
    v
}

fn prior_color(prior: &str) -> RGBColor {
    match prior {
        "thesis" => colors::DELAN,
        "energy" => colors::ORANGE,
        "friction" => RGBColor(140, 86, 75),
        "residual" => RGBColor(227, 119, 194),
        _ => colors::GREY,
    }
}

/// Tracking error over the velocity scale, one panel per plant (mean of cos_0 and cos_1,
/// median and 5-95 % over seeds).
pub fn plot(f: &FrictionPrior, path: &Path) -> Result<()> {
    let panels: Vec<Panel> = f
        .plants
        .iter()
        .zip(&f.plant_names)
        .map(|(c, name)| Panel {
            title: format!("plant {name}"),
            x_label: "velocity scale (trained at 1x)".into(),
            y_label: "tracking error, rad^2 (mean of cos_0, cos_1)".into(),
            log_y: true,
            shade: vec![(1.0 + 1e-9, c.scales.iter().cloned().fold(1.0, f64::max))],
            series: models(&f.settings)
                .into_iter()
                .map(|(key, name, color, learned)| {
                    let pts = curve(c, &key, None);
                    let s = Series::line(name, color, pts.iter().map(|x| (x.0, x.1)).collect())
                        .with_markers();
                    if learned {
                        s.with_band(pts.iter().map(|x| (x.0, x.2, x.3)).collect())
                    } else {
                        s.dashed()
                    }
                })
                .collect(),
            ..Panel::default()
        })
        .collect();
    plot::line_figure(
        path,
        &format!(
            "WAM cosines with friction-aware priors: median, 5-95 % of {} runs; grey: extrapolation",
            f.plants.first().map_or(0, |c| c.seeds)
        ),
        &panels,
        2,
        (820, 560),
    )
}

/// Per plant and non-conservative prior (every prior but `energy` and `thesis`): closes
/// most of the gap to the FF-NN at 1x, and keeps DeLaN's extrapolation at the largest
/// scale; gated on every learner beating PD-only on its training cosines.
pub fn claims(f: &FrictionPrior) -> Vec<Claim> {
    let s = &f.settings;
    let mut out = Vec::new();
    for (c, plant) in f.plants.iter().zip(&f.plant_names) {
        let at = |key: &Row, i: usize| curve(c, key, None).get(i).map_or(f64::NAN, |x| x.1);
        let top = c.scales.len().saturating_sub(1);
        let top_scale = c.scales.last().copied().unwrap_or(1.0);
        let learned: Vec<(String, f64)> = models(s)
            .into_iter()
            .filter(|m| m.3)
            .map(|(key, name, _, _)| (name, at(&key, 0)))
            .collect();
        let energy_row = Row::delan("energy");
        let gate = learners_learned(at(&Row::Pd, 0), &learned, "on the same trajectories");
        let (ff1, en1) = (at(&Row::Ffnn, 0), at(&energy_row, 0));
        let (ff_top, en_top) = (at(&Row::Ffnn, top), at(&energy_row, top));
        // Per-seed tables for the intervals, every row paired by seed.
        let (ffnn, energy) = (cosine_table(c, &Row::Ffnn), cosine_table(c, &energy_row));
        let t: BTreeMap<Row, Vec<Vec<f64>>> = s
            .priors
            .iter()
            .map(|p| (Row::delan(p), cosine_table(c, &Row::delan(p))))
            .collect();
        let mut claims = Vec::new();
        for p in s.priors.iter().filter(|p| *p != "energy" && *p != "thesis") {
            let key = Row::delan(p);
            let (e1, e_top) = (at(&key, 0), at(&key, top));
            let target = ff1 + (1.0 - s.closure) * (en1 - ff1).max(0.0);
            let closed = if en1 > ff1 {
                format!("{:.0} %", 100.0 * (en1 - e1) / (en1 - ff1))
            } else {
                "- (the energy prior is not behind the FF-NN)".into()
            };
            claims.push(Claim::judged(
                "friction-prior",
                &format!(
                    "Plant {plant}: DeLaN with the {p} prior closes most of the energy prior's gap to the FF-NN on the training cosines (5.3)"
                ),
                format!(
                    "median over {} runs at 1x, mean of cos_0 and cos_1: {p} {}, energy {}, FF-NN {}; gap closed {closed} (held if {p} <= FF-NN + {} x max(energy - FF-NN, 0) = {})",
                    c.seeds,
                    sig(e1),
                    sig(en1),
                    sig(ff1),
                    1.0 - s.closure,
                    sig(target)
                ),
                vec![Test::new(
                    format!("{p} minus the target {p} <= FF-NN + {} x max(energy - FF-NN, 0), at 1x", 1.0 - s.closure),
                    paired_bootstrap(c.seeds, |pick| {
                        let (e, en, ff) = (med(&t[&key][0], pick), med(&energy[0], pick), med(&ffnn[0], pick));
                        e - (ff + (1.0 - s.closure) * (en - ff).max(0.0))
                    }),
                    Criterion::AtMost(0.0),
                )],
            ));
            claims.push(Claim::judged(
                "friction-prior",
                &format!(
                    "Plant {plant}: DeLaN with the {p} prior keeps DeLaN's extrapolation: better than the FF-NN at the largest velocity scale (5.3, 4.3.1)"
                ),
                format!(
                    "median at {top_scale}x: {p} {}, FF-NN {}, energy {} (held if {p} < FF-NN and <= {} x energy)",
                    sig(e_top),
                    sig(ff_top),
                    sig(en_top),
                    s.extrapolation_factor
                ),
                vec![
                    Test::new(
                        format!("FF-NN / {p} median error at {top_scale}x"),
                        paired_bootstrap(c.seeds, |pick| {
                            med(&ffnn[top], pick) / med(&t[&key][top], pick)
                        }),
                        Criterion::Above(1.0),
                    ),
                    Test::new(
                        format!("{p} / energy median error at {top_scale}x"),
                        paired_bootstrap(c.seeds, |pick| {
                            med(&t[&key][top], pick) / med(&energy[top], pick)
                        }),
                        Criterion::AtMost(s.extrapolation_factor),
                    ),
                ],
            ));
        }
        out.extend(Claim::gated(claims, gate));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reproduce::report::{assert_measured, assert_verdicts};
    use std::collections::BTreeMap;

    fn settings() -> Settings {
        Settings {
            plants: vec!["wam-like".into()],
            priors: vec!["energy".into(), "friction".into()],
            iterations: 1,
            scales: vec![1.0, 3.0],
            closure: 0.5,
            extrapolation_factor: 2.0,
        }
    }

    /// One plant whose models have these errors at (1x, 3x), on both cosines, every seed.
    fn result(errors: &[(Row, f64, f64)]) -> FrictionPrior {
        let s = settings();
        let runs: Vec<_> = errors
            .iter()
            .flat_map(|&(ref model, e1, e3)| {
                (0..3).map(move |seed| CosineRun {
                    model: model.to_string(),
                    seed,
                    errors: COSINES
                        .iter()
                        .flat_map(|k| [(label(k, 1.0), e1), (label(k, 3.0), e3)])
                        .collect::<BTreeMap<_, _>>(),
                    train_history: vec![e1],
                    wall_seconds: 0.0,
                })
            })
            .collect();
        FrictionPrior {
            priors: vec![],
            plant_names: s.plants.clone(),
            plants: vec![Cosine {
                robot: "wam7".into(),
                models: super::super::online::models_of(&runs),
                plant: PlantConfig::default(),
                scales: s.scales.clone(),
                seeds: 3,
                iterations: 1,
                steps_per_trajectory: 1,
                beta: 0.1,
                duration: 1.0,
                runs,
            }],
            settings: s,
        }
    }

    #[test]
    fn a_friction_prior_that_closes_the_gap_and_extrapolates_holds() {
        // Gap energy 20 - FF-NN 10; friction 14 closed 60 % (target 15); at 3x 50 < 100.
        let f = result(&[
            (Row::Pd, 100.0, 1000.0),
            (Row::Rne, 30.0, 60.0),
            (Row::Ffnn, 10.0, 100.0),
            (Row::delan("energy"), 20.0, 40.0),
            (Row::delan("friction"), 14.0, 50.0),
        ]);
        let c = claims(&f);
        assert_eq!(c.len(), 2);
        assert_verdicts(&c, true);
        assert_measured(&c[0], "gap closed 60 %");
    }

    #[test]
    fn a_friction_prior_that_closes_too_little_or_loses_extrapolation_is_not_held() {
        // 16 closes only 40 % of the gap; at 3x 90 is below the FF-NN but over 2x energy.
        let f = result(&[
            (Row::Pd, 100.0, 1000.0),
            (Row::Rne, 30.0, 60.0),
            (Row::Ffnn, 10.0, 100.0),
            (Row::delan("energy"), 20.0, 40.0),
            (Row::delan("friction"), 16.0, 90.0),
        ]);
        let c = claims(&f);
        assert_verdicts(&c, false);
        // Worse than the FF-NN at 3x is not held either.
        let f = result(&[
            (Row::Pd, 100.0, 1000.0),
            (Row::Rne, 30.0, 60.0),
            (Row::Ffnn, 10.0, 100.0),
            (Row::delan("energy"), 20.0, 60.0),
            (Row::delan("friction"), 12.0, 110.0),
        ]);
        let c = claims(&f);
        assert!(c[0].held && !c[1].held, "{c:?}");
    }

    #[test]
    fn a_learner_that_did_not_beat_pd_fails_the_set_up() {
        let f = result(&[
            (Row::Pd, 100.0, 1000.0),
            (Row::Rne, 30.0, 60.0),
            (Row::Ffnn, 10.0, 100.0),
            (Row::delan("energy"), 20.0, 40.0),
            (Row::delan("friction"), 120.0, 50.0),
        ]);
        for c in claims(&f) {
            assert!(!c.held);
            let why = c.set_up_failed.expect("set-up failed");
            assert!(why.contains("friction prior 120 >= PD-only 100"), "{why}");
        }
    }

    #[test]
    fn settings_are_checked() {
        assert!(settings().validate().is_ok());
        for bad in [
            Settings {
                priors: vec!["friction".into()],
                ..settings()
            },
            Settings {
                scales: vec![2.0, 3.0],
                ..settings()
            },
            Settings {
                closure: 0.0,
                ..settings()
            },
            Settings {
                plants: vec!["moon".into()],
                ..settings()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
