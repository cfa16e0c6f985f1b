//! `baselines` (thesis 5.4): Gaussian process regression, SVR and LWPR (the registered model
//! kinds `gpr`, `svr`, `lwpr`, with their default settings, which `delan priors` lists)
//! beside DeLaN, the FF-NN, RNE and PD, on the character and cosine experiments:
//!
//! - offline on the characters: trained on `characters` characters drawn per seed from the
//!   non-test pool, one more drawn character validates (SVR's grid search looks at it and at
//!   nothing else), tested on the profile's test characters (torque MSE);
//! - online on the characters (as `online-characters` at one training-set size);
//! - online on the 2-dof cosines, trained at 1x, tested up to the largest scale (as
//!   `cosine-extrapolation`).
//!
//! The thesis expects GPR to "extrapolate worse than DeLaN" (a statistical model is
//! uncertain in unseen regions of the input space) and asks whether DeLaN outperforms
//! these online learners.
use super::common::learner;
use super::common::{choose, online, train_offline, two_link_model, OFFLINE_LR};
use super::friction_prior::{check_scales, cosine_runs, scaled_cosines, CosineJob};
use super::online::{cosine_table, curve, learners_learned, Cosine, CosineRun};
use super::plot::RGBColor;
use super::plot::{self, colors, Panel, Series};
use super::report::{Claim, Test};
use super::row::Row;
use super::stats::{
    band_point, by_seed, fitted_growth, median, median_at as med, paired_bootstrap, sig, Criterion,
};
use super::Ctx;
use anyhow::{bail, Context, Result};
use delan_control::{Clock, LearnerConfig, ModelKind, OnlineConfig, TrajectoryKind};
use delan_core::learners::kinds::FitInput;
use delan_core::learners::FitControl;
use delan_core::train::metrics::evaluate;
use delan_core::train::LossKind;
use delan_core::{Registry, Samples, Trajectory};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The profile's `[baselines]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// Model kinds compared (registered names).
    pub kinds: Vec<String>,
    /// Training characters of the offline and online character runs.
    pub characters: usize,
    /// Passes over the training characters online.
    pub character_iterations: usize,
    /// Passes over cos_0 and cos_1.
    pub cosine_iterations: usize,
    /// Velocity scales of the cosine runs (starting at 1).
    pub scales: Vec<f64>,
    /// Per kind, settings merged over its registry defaults (for the budget of GPR's
    /// marginal-likelihood search, whose default takes tens of seconds per fit); the JSON
    /// records every kind's settings as run.
    pub overrides: BTreeMap<String, serde_json::Value>,
}

impl Settings {
    /// Rejects settings the experiment cannot run with, naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.kinds.is_empty() {
            bail!("baselines.kinds must name at least one model kind");
        }
        if self.characters == 0 || self.character_iterations == 0 || self.cosine_iterations == 0 {
            bail!("baselines.characters, character_iterations and cosine_iterations must be at least 1");
        }
        check_scales("baselines.scales", &self.scales)
    }

    /// Rejects kinds the run's catalog lacks and settings their kinds refuse, naming them.
    pub fn check_names(&self, registry: &Registry) -> Result<()> {
        for k in &self.kinds {
            registry
                .model_entry(k)
                .with_context(|| format!("baselines.kinds: '{k}'"))?;
        }
        for (k, v) in &self.overrides {
            if !self.kinds.contains(k) {
                bail!("baselines.overrides.{k}: '{k}' is not among baselines.kinds");
            }
            let full = registry
                .resolve_model(k, Some(v))
                .with_context(|| format!("baselines.overrides.{k}"))?;
            let entry = registry.model_entry(k)?;
            (entry.validate)(&full).with_context(|| format!("baselines.overrides.{k}"))?;
        }
        Ok(())
    }
}

/// One offline fit: torque MSE on the test characters.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct OfflineRun {
    pub model: String,
    pub seed: u64,
    pub train: Vec<String>,
    pub validation: String,
    pub train_mse: f64,
    pub test_mse: f64,
    pub fit_seconds: f64,
}

/// One online run on the characters.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CharacterRun {
    pub model: String,
    pub seed: u64,
    pub train: Vec<String>,
    pub test: BTreeMap<String, f64>,
    pub test_mean: f64,
    pub train_mean: f64,
    pub wall_seconds: f64,
}

/// The `baselines` experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Baselines {
    pub settings: Settings,
    pub seeds: usize,
    pub test_characters: Vec<String>,
    /// Each kind's settings as run (its registry defaults).
    pub kind_settings: BTreeMap<String, serde_json::Value>,
    pub offline: Vec<OfflineRun>,
    pub online_characters: Vec<CharacterRun>,
    /// The 2-dof cosine runs (the `cosine-extrapolation` format).
    pub cosine: Cosine,
}

fn samples(ctx: &Ctx, labels: &[String]) -> Result<Samples> {
    let t: Vec<&Trajectory> = labels
        .iter()
        .map(|l| {
            ctx.data
                .get(l)
                .with_context(|| format!("no character '{l}' in the dataset"))
        })
        .collect::<Result<_>>()?;
    Ok(Samples::from_trajectories(&t)?)
}

fn learned_models(s: &Settings) -> Vec<Row> {
    let mut v = vec![Row::Delan, Row::Ffnn];
    v.extend(kinds(s));
    v
}

/// The baseline kinds' rows, in the settings' order.
fn kinds(s: &Settings) -> Vec<Row> {
    s.kinds.iter().map(|k| Row::named(k)).collect()
}

/// What the experiment's three parts share: the settings, the model kinds' resolved
/// settings, the characters runs may train on, the test characters' samples, and the
/// (model, seed) of every learned run.
struct Setup {
    s: Settings,
    registry: delan_core::Registry,
    kind_settings: BTreeMap<String, serde_json::Value>,
    pool: Vec<String>,
    test: Samples,
    learned: Vec<(Row, u64)>,
}

fn setup(ctx: &Ctx) -> Result<Setup> {
    let p = &ctx.profile;
    let s = p.baselines.clone();
    s.validate()?;
    let registry = &ctx.catalog.registry;
    s.check_names(registry)?;
    let kind_settings: BTreeMap<String, serde_json::Value> = s
        .kinds
        .iter()
        .map(|k| Ok((k.clone(), registry.resolve_model(k, s.overrides.get(k))?)))
        .collect::<Result<_>>()?;
    let all: Vec<String> = ctx.data.labels().into_iter().map(String::from).collect();
    let pool: Vec<String> = all
        .iter()
        .filter(|l| !p.online_test.contains(l))
        .cloned()
        .collect();
    if s.characters + 1 > pool.len() {
        bail!(
            "baselines.characters = {}: only {} characters are not test characters (one more validates)",
            s.characters,
            pool.len()
        );
    }
    let models = learned_models(&s);
    let learned = (0..p.seeds as u64)
        .flat_map(|seed| models.iter().map(move |m| (m.clone(), seed)))
        .collect();
    Ok(Setup {
        test: samples(ctx, &p.online_test)?,
        s,
        registry: registry.clone(),
        kind_settings,
        pool,
        learned,
    })
}

/// Offline: n + 1 drawn characters, the last of the draw validates.
fn offline_fits(ctx: &Ctx, u: &Setup) -> Result<Vec<OfflineRun>> {
    let p = &ctx.profile;
    ctx.par_map("offline fits on characters", &u.learned, |(model, seed)| {
        let drawn = choose(&u.pool, u.s.characters + 1, *seed);
        let (train_l, val_l) = drawn.split_at(u.s.characters);
        let train = samples(ctx, train_l)?;
        let val = samples(ctx, val_l)?;
        let t0 = std::time::Instant::now();
        let fitted = match model {
            row @ (Row::Delan | Row::Ffnn) => {
                train_offline(
                    &ctx.catalog,
                    &two_link_model(&ctx.catalog, row)?,
                    &train,
                    p.offline_steps,
                    OFFLINE_LR,
                    LossKind::Mse,
                    *seed,
                )?
                .0
            }
            _ => delan_core::model::fit_kind(
                &u.registry,
                &model.to_string(),
                &u.kind_settings[&model.to_string()],
                &FitInput {
                    train: &train,
                    validation: Some(&val),
                    seed: *seed,
                    control: &FitControl::new(),
                },
            )?,
        };
        let fit_seconds = t0.elapsed().as_secs_f64();
        Ok(OfflineRun {
            model: model.to_string(),
            seed: *seed,
            train: train_l.to_vec(),
            validation: val_l[0].clone(),
            train_mse: evaluate(&fitted, &train)?.torque_mse,
            test_mse: evaluate(&fitted, &u.test)?.torque_mse,
            fit_seconds,
        })
    })
}

/// The online learner of `model`: DeLaN's and the FF-NN's their own (each row at its own
/// tuned rate), a baseline kind the primary row's with the settings recorded in
/// `kind_settings` (a kind's fit reads those, not the network's rate).
fn learner_of(ctx: &Ctx, u: &Setup, model: &Row) -> Result<LearnerConfig> {
    let row = match model.kind()? {
        ModelKind::Delan | ModelKind::Ffnn => model.clone(),
        _ => Row::Delan,
    };
    Ok(LearnerConfig {
        baseline: u
            .kind_settings
            .get(&model.to_string())
            .cloned()
            .unwrap_or(serde_json::Value::Null),
        ..learner(&ctx.catalog, &ctx.profile, "two-link", &row)?
    })
}

/// Online on the characters: the fixed models once, the learned ones per seed.
fn online_on_characters(ctx: &Ctx, u: &Setup, jobs: &[(Row, u64)]) -> Result<Vec<CharacterRun>> {
    let p = &ctx.profile;
    ctx.par_map("online runs on characters", jobs, |(model, seed)| {
        let kind: ModelKind = model.kind()?;
        let train = if kind.is_learned() {
            choose(&u.pool, u.s.characters, *seed)
        } else {
            Vec::new()
        };
        let cfg = OnlineConfig {
            robot: "two-link".into(),
            trajectories: TrajectoryKind::Characters,
            train: train.clone(),
            test: p.online_test.clone(),
            model: kind,
            iterations: u.s.character_iterations,
            seed: *seed,
            clock: Clock::Lockstep,
            data: ctx.data_path.clone(),
            learner: learner_of(ctx, u, model)?,
            ..OnlineConfig::default()
        };
        let (report, _, _) = online(&ctx.catalog, &cfg, |_| false, None)?;
        Ok(CharacterRun {
            model: model.to_string(),
            seed: *seed,
            train,
            test_mean: report.test.tracking_error,
            test: report.test.per_trajectory.clone(),
            train_mean: report.train.tracking_error,
            wall_seconds: report.wall_seconds,
        })
    })
}

/// Online on the 2-dof cosines, at the experiment's scales.
fn online_on_cosines(ctx: &Ctx, u: &Setup, jobs: &[(Row, u64)]) -> Result<Cosine> {
    let p = &ctx.profile;
    let cos_jobs: Vec<CosineJob> = jobs
        .iter()
        .map(|(model, seed)| {
            Ok(CosineJob {
                key: model.to_string(),
                model: model.kind()?,
                learner: learner_of(ctx, u, model)?,
                plant: Default::default(),
                seed: *seed,
            })
        })
        .collect::<Result<_>>()?;
    let runs: Vec<CosineRun> = cosine_runs(
        ctx,
        "online runs on 2-dof cosines",
        "two-link",
        u.s.cosine_iterations,
        &scaled_cosines(&u.s.scales),
        &cos_jobs,
    )?
    .into_iter()
    .map(|(r, _)| r)
    .collect();
    let defaults = OnlineConfig::default();
    Ok(Cosine {
        robot: "two-link".into(),
        models: super::online::models_of(&runs),
        plant: Default::default(),
        scales: u.s.scales.clone(),
        seeds: p.seeds,
        iterations: u.s.cosine_iterations,
        steps_per_trajectory: p.online_steps,
        beta: defaults.cosine_beta,
        duration: defaults.cosine_duration,
        runs,
    })
}

/// Every model offline on characters, online on characters and online on the cosines (in
/// this order: the shards number the runs by it).
pub fn run(ctx: &Ctx) -> Result<Baselines> {
    let p = &ctx.profile;
    let u = setup(ctx)?;
    let offline = offline_fits(ctx, &u)?;
    let mut jobs: Vec<(Row, u64)> = vec![(Row::Pd, 0), (Row::Rne, 0)];
    jobs.extend(u.learned.iter().cloned());
    let online_characters = online_on_characters(ctx, &u, &jobs)?;
    let cosine = online_on_cosines(ctx, &u, &jobs)?;
    Ok(Baselines {
        seeds: p.seeds,
        test_characters: p.online_test.clone(),
        kind_settings: u.kind_settings,
        offline,
        online_characters,
        cosine,
        settings: u.s,
    })
}

fn color(model: &Row) -> RGBColor {
    match model {
        Row::Kind(k) if k == "gpr" => colors::ORANGE,
        Row::Kind(k) if k == "svr" => RGBColor(140, 86, 75),
        Row::Kind(k) if k == "lwpr" => RGBColor(227, 119, 194),
        m => colors::row(m),
    }
}

fn label(model: &Row) -> String {
    match model {
        Row::Kind(k) if k == "gpr" => "GPR".into(),
        Row::Kind(k) if k == "svr" => "SVR".into(),
        Row::Kind(k) if k == "lwpr" => "LWPR".into(),
        m => plot::row_label(m),
    }
}

fn med_offline(b: &Baselines, model: &Row) -> f64 {
    median(
        &b.offline
            .iter()
            .filter(|r| r.model == *model)
            .map(|r| r.test_mse)
            .collect::<Vec<_>>(),
    )
}

fn chars_of(b: &Baselines, model: &Row, field: fn(&CharacterRun) -> f64) -> Vec<f64> {
    b.online_characters
        .iter()
        .filter(|r| r.model == *model)
        .map(field)
        .collect()
}

/// Three panels: offline test MSE per model, online character error per model (x: the
/// model's index), online cosine error over the velocity scale.
pub fn plot(b: &Baselines, path: &Path) -> Result<()> {
    let learned = learned_models(&b.settings);
    let mut all = vec![Row::Pd, Row::Rne];
    all.extend(learned.iter().cloned());
    let per_model = |values: &dyn Fn(&Row) -> Vec<f64>, models: &[Row]| -> Vec<Series> {
        models
            .iter()
            .enumerate()
            .map(|(i, m)| {
                let p = band_point(i as f64, &values(m));
                Series::line(label(m), color(m), vec![(p.0, p.1)])
                    .unjoined()
                    .with_band(vec![(p.0, p.2, p.3)])
            })
            .collect()
    };
    let offline = per_model(
        &|m: &Row| {
            b.offline
                .iter()
                .filter(|r| r.model == *m)
                .map(|r| r.test_mse)
                .collect()
        },
        &learned,
    );
    let chars = per_model(&|m: &Row| chars_of(b, m, |r| r.test_mean), &all);
    let cos = all
        .iter()
        .map(|m| {
            let pts = curve(&b.cosine, m, None);
            let s = Series::line(label(m), color(m), pts.iter().map(|x| (x.0, x.1)).collect())
                .with_markers();
            if !m.learns() {
                s.dashed()
            } else {
                s.with_band(pts.iter().map(|x| (x.0, x.2, x.3)).collect())
            }
        })
        .collect();
    let names = |v: &[Row]| v.iter().map(label).collect::<Vec<_>>();
    plot::line_figure(
        path,
        &format!(
            "Baselines (5.4): median and 5-95 % of {} runs; test characters {}",
            b.seeds,
            b.test_characters.join(", ")
        ),
        &[
            Panel {
                title: format!("offline, {} training characters", b.settings.characters),
                x_label: "model".into(),
                y_label: "test torque MSE, (N m)^2".into(),
                log_y: true,
                categories: names(&learned),
                series: offline,
                ..Panel::default()
            },
            Panel {
                title: "online on characters".into(),
                x_label: "model".into(),
                y_label: "test tracking error, rad^2".into(),
                log_y: true,
                categories: names(&all),
                series: chars,
                ..Panel::default()
            },
            Panel {
                title: "online on 2-dof cosines (mean of cos_0, cos_1)".into(),
                x_label: "velocity scale (trained at 1x)".into(),
                y_label: "tracking error, rad^2".into(),
                log_y: true,
                shade: vec![(
                    1.0 + 1e-9,
                    b.cosine.scales.iter().cloned().fold(1.0, f64::max),
                )],
                series: cos,
                ..Panel::default()
            },
        ],
        3,
        (700, 540),
    )
}

/// GPR extrapolates worse than DeLaN (growth over the cosine scales); DeLaN below every
/// baseline at the largest scale; DeLaN online on characters below every baseline. The
/// cosine claims are gated on the cosine learners beating PD-only at 1x, the character
/// claim on the character learners beating PD-only's test error on their training
/// characters.
pub fn claims(b: &Baselines) -> Vec<Claim> {
    let s = &b.settings;
    let c = &b.cosine;
    let at = |m: &Row, i: usize| curve(c, m, None).get(i).map_or(f64::NAN, |x| x.1);
    let top = c.scales.len().saturating_sub(1);
    let top_scale = c.scales.last().copied().unwrap_or(1.0);
    let learned = learned_models(s);
    let cos_gate = learners_learned(
        at(&Row::Pd, 0),
        &learned
            .iter()
            .map(|m| (label(m), at(m, 0)))
            .collect::<Vec<_>>(),
        "on the same trajectories",
    );
    let growth = |m: &Row| at(m, top) / at(m, 0);
    // The same statistics over resampled seeds, every row's runs paired by seed.
    let table = |m: &Row| cosine_table(c, m);
    // The trend over every scale (a log-log line), not the two end points.
    let grows = |v: &[Vec<f64>], pick: &[usize]| {
        let y: Vec<f64> = v.iter().map(|at| med(at, pick)).collect();
        fitted_growth(&c.scales, &y)
    };
    let at_top = |a: &[Vec<f64>], b: &[Vec<f64>], what: String| {
        Test::new(
            what,
            paired_bootstrap(c.seeds, |pick| med(&a[top], pick) / med(&b[top], pick)),
            Criterion::Above(1.0),
        )
    };
    let delan = table(&Row::Delan);
    let kinds = kinds(s);
    let mut cos_claims = Vec::new();
    let gpr_row = Row::Kind("gpr".into());
    if kinds.contains(&gpr_row) {
        let gpr = table(&gpr_row);
        cos_claims.push(Claim::judged(
            "baselines",
            "GPR extrapolates worse than DeLaN: its error grows more with the velocity scale (5.4)",
            format!(
                "median over {} runs, mean of cos_0 and cos_1, 1x -> {top_scale}x: GPR {} -> {} ({:.1}x), DeLaN {} -> {} ({:.1}x) (held if GPR's growth is larger)",
                c.seeds,
                sig(at(&gpr_row, 0)),
                sig(at(&gpr_row, top)),
                growth(&gpr_row),
                sig(at(&Row::Delan, 0)),
                sig(at(&Row::Delan, top)),
                growth(&Row::Delan)
            ),
            vec![Test::new(
                format!("GPR's fitted growth over DeLaN's, 1x to {top_scale}x"),
                paired_bootstrap(c.seeds, |pick| grows(&gpr, pick) / grows(&delan, pick)),
                Criterion::Above(1.0),
            )],
        ));
    }
    let detail = kinds
        .iter()
        .map(|k| format!("{} {}", label(k), sig(at(k, top))))
        .collect::<Vec<_>>()
        .join(", ");
    let best_claim = "DeLaN extrapolates better than every baseline: lowest error of the learned models at the largest velocity scale (5.4)";
    let best_measured = format!(
        "median at {top_scale}x: DeLaN {}, FF-NN {}, {detail} (held if DeLaN is below every baseline)",
        sig(at(&Row::Delan, top)),
        sig(at(&Row::Ffnn, top)),
    );
    cos_claims.push(if s.kinds.is_empty() {
        Claim::new("baselines", best_claim, best_measured, true)
    } else {
        Claim::judged(
            "baselines",
            best_claim,
            best_measured,
            kinds
                .iter()
                .map(|k| {
                    at_top(
                        &table(k),
                        &delan,
                        format!("{} / DeLaN median error at {top_scale}x", label(k)),
                    )
                })
                .collect(),
        )
    });
    let mut out = Claim::gated(cos_claims, cos_gate);

    let chars_med = |m: &Row, f: fn(&CharacterRun) -> f64| median(&chars_of(b, m, f));
    let char_gate = learners_learned(
        chars_med(&Row::Pd, |r| r.test_mean),
        &learned
            .iter()
            .map(|m| (label(m), chars_med(m, |r| r.train_mean)))
            .collect::<Vec<_>>(),
        "on the test characters",
    );
    let d = chars_med(&Row::Delan, |r| r.test_mean);
    let detail = kinds
        .iter()
        .map(|k| format!("{} {}", label(k), sig(chars_med(k, |r| r.test_mean))))
        .collect::<Vec<_>>()
        .join(", ");
    let offline_detail = learned
        .iter()
        .map(|m| format!("{} {}", label(m), sig(med_offline(b, m))))
        .collect::<Vec<_>>()
        .join(", ");
    let chars_delan = chars_per_seed(b, &Row::Delan);
    let online_claim = "DeLaN learned online outperforms the online baselines on the characters (5.4: 'whether it outperforms current online learning approaches')";
    let online_measured = format!(
        "median over {} runs of the mean over the test characters, {} training characters: DeLaN {}, FF-NN {}, {detail}; offline test torque MSE for reference: {offline_detail} (held if DeLaN is below every baseline)",
        b.seeds,
        s.characters,
        sig(d),
        sig(chars_med(&Row::Ffnn, |r| r.test_mean)),
    );
    out.extend(Claim::gated(
        vec![if s.kinds.is_empty() {
            Claim::new("baselines", online_claim, online_measured, true)
        } else {
            Claim::judged(
                "baselines",
                online_claim,
                online_measured,
                kinds
                    .iter()
                    .map(|k| {
                        let other = chars_per_seed(b, k);
                        Test::new(
                            format!("{} / DeLaN median character error", label(k)),
                            paired_bootstrap(b.seeds, |pick| {
                                med(&other, pick) / med(&chars_delan, pick)
                            }),
                            Criterion::Above(1.0),
                        )
                    })
                    .collect(),
            )
        }],
        char_gate,
    ));
    out
}

/// `model`'s mean test-character error per seed, in seed order (NaN for a missing run), so
/// the bootstrap can pair rows by seed.
fn chars_per_seed(b: &Baselines, model: &Row) -> Vec<f64> {
    by_seed(b.seeds, |seed| {
        b.online_characters
            .iter()
            .find(|r| r.model == *model && r.seed == seed)
            .map(|r| r.test_mean)
    })
}

#[cfg(test)]
mod tests {
    use super::super::online::{label as cos_label, COSINES};
    use super::*;
    use crate::reproduce::report::{assert_measured, assert_verdicts};

    /// Cosine errors (1x, 3x) and character (train, test) errors per model, three seeds.
    fn result(cos: &[(Row, f64, f64)], chars: &[(Row, f64, f64)]) -> Baselines {
        let settings = Settings {
            kinds: vec!["gpr".into(), "svr".into(), "lwpr".into()],
            characters: 6,
            character_iterations: 1,
            cosine_iterations: 1,
            scales: vec![1.0, 3.0],
            overrides: BTreeMap::new(),
        };
        let runs: Vec<_> = cos
            .iter()
            .flat_map(|&(ref m, e1, e3)| {
                (0..3).map(move |seed| CosineRun {
                    model: m.to_string(),
                    seed,
                    errors: COSINES
                        .iter()
                        .flat_map(|k| [(cos_label(k, 1.0), e1), (cos_label(k, 3.0), e3)])
                        .collect(),
                    train_history: vec![],
                    wall_seconds: 0.0,
                })
            })
            .collect();
        let online_characters = chars
            .iter()
            .flat_map(|&(ref m, train, test)| {
                (0..3).map(move |seed| CharacterRun {
                    model: m.to_string(),
                    seed,
                    train: vec![],
                    test: BTreeMap::new(),
                    test_mean: test,
                    train_mean: train,
                    wall_seconds: 0.0,
                })
            })
            .collect();
        Baselines {
            seeds: 3,
            test_characters: vec![],
            kind_settings: BTreeMap::new(),
            offline: vec![],
            online_characters,
            cosine: Cosine {
                robot: "two-link".into(),
                models: super::super::online::models_of(&runs),
                plant: Default::default(),
                scales: settings.scales.clone(),
                seeds: 3,
                iterations: 1,
                steps_per_trajectory: 1,
                beta: 0.1,
                duration: 1.0,
                runs,
            },
            settings,
        }
    }

    /// A baseline kind's row.
    fn kind(name: &str) -> Row {
        Row::Kind(name.into())
    }

    fn cos_ok() -> [(Row, f64, f64); 7] {
        [
            (Row::Pd, 100.0, 1000.0),
            (Row::Rne, 1.0, 2.0),
            (Row::Delan, 2.0, 6.0),
            (Row::Ffnn, 1.5, 30.0),
            (kind("gpr"), 1.0, 40.0),
            (kind("svr"), 3.0, 20.0),
            (kind("lwpr"), 4.0, 50.0),
        ]
    }

    fn chars_ok() -> [(Row, f64, f64); 7] {
        [
            (Row::Pd, 0.0, 100.0),
            (Row::Rne, 0.0, 1.0),
            (Row::Delan, 1.0, 2.0),
            (Row::Ffnn, 1.0, 3.0),
            (kind("gpr"), 2.0, 5.0),
            (kind("svr"), 2.0, 6.0),
            (kind("lwpr"), 3.0, 9.0),
        ]
    }

    #[test]
    fn delan_ahead_of_every_baseline_holds() {
        let c = claims(&result(&cos_ok(), &chars_ok()));
        assert_eq!(c.len(), 3);
        assert_verdicts(&c, true);
        assert_measured(&c[0], "GPR 1.00 -> 40.0 (40.0x)");
    }

    #[test]
    fn a_baseline_ahead_of_delan_is_not_held() {
        let mut cos = cos_ok();
        cos[4] = (kind("gpr"), 1.0, 2.5); // GPR grows 2.5x < DeLaN's 3x, and is below DeLaN at 3x
        let mut chars = chars_ok();
        chars[6] = (kind("lwpr"), 1.0, 1.5); // LWPR beats DeLaN online
        let c = claims(&result(&cos, &chars));
        assert_verdicts(&c, false);
    }

    #[test]
    fn a_baseline_that_did_not_learn_fails_the_set_up() {
        let mut cos = cos_ok();
        cos[5] = (kind("svr"), 120.0, 200.0);
        let mut chars = chars_ok();
        chars[4] = (kind("gpr"), 100.0, 5.0);
        let c = claims(&result(&cos, &chars));
        for cl in &c[..2] {
            let why = cl.set_up_failed.as_ref().expect("set-up failed");
            assert!(why.contains("SVR 120 >= PD-only 100"), "{why}");
        }
        let why = c[2].set_up_failed.as_ref().expect("set-up failed");
        assert!(why.contains("GPR 100 >= PD-only 100"), "{why}");
        assert!(c.iter().all(|c| !c.held));
    }
}
