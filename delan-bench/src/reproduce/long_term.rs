//! `long-term` (thesis 5.5): online learning for ten times the passes, the test error over
//! time, with and without early stopping on a validation set.
//!
//! The 2-dof arm executes cos_0, cos_1 and cos_2 in every pass. cos_2 (a cosine of the
//! robot's own with other frequencies) is the validation trajectory: its samples never
//! reach the training set ("split a small amount of samples from the training data for
//! validation", 5.5). After each pass the learner's current model is scored on the newest
//! validation samples and on fixed test samples: cos_4 at 1x and cos_0, cos_1 at twice the
//! velocity, as the plant measured them under PD + the exact RNE model (a controller's
//! choice changes only which states are visited; the torques are the plant's). With early
//! stopping, training stops once the validation error has not improved for `patience`
//! passes and the best validated model is kept; the robot keeps executing its passes. At
//! the end each model executes the test trajectories: the tracking error after 10x the
//! passes. Every run uses the same lockstep budget per executed trajectory.
use super::common::{concat, online};
use super::plot::{self, colors, Panel, Series};
use super::report::{Claim, Test};
use super::row::Row;
use super::splits::{LONG_TERM_TEST, LONG_TERM_TRAIN, LONG_TERM_VALIDATION};
use super::stats::{
    by_seed, fitted_growth, median, median_at as stat, paired_bootstrap, sig, Criterion,
};
use super::Ctx;
use anyhow::{bail, Context, Result};
use delan_control::online::{EpochOutput, Learner, NetworkLearner};
use delan_control::{Clock, Hooks, LearnerConfig, ModelKind, OnlineConfig, TrajectoryKind};
use delan_core::predictor::Predictor;
use delan_core::Samples;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// The profile's `[long_term]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// The ordinary number of passes; the runs do `factor` times as many.
    pub passes: usize,
    pub factor: usize,
    /// Lockstep gradient steps after each executed trajectory (fewer than the other online
    /// experiments': ten times the passes must fit the profile's time).
    pub steps_per_trajectory: usize,
    /// Early stopping: passes without a new best validation error before training stops.
    pub patience: usize,
    /// "Early stopping guards against overfitting": with it, each learner's final test
    /// tracking error is at most this factor times its error without.
    pub es_tolerance: f64,
}

impl Settings {
    /// Rejects settings the experiment cannot run or judge with, naming the field.
    pub fn validate(&self) -> Result<()> {
        for (f, v) in [
            ("passes", self.passes),
            ("factor", self.factor),
            ("steps_per_trajectory", self.steps_per_trajectory),
            ("patience", self.patience),
        ] {
            if v == 0 {
                bail!("long_term.{f} must be at least 1");
            }
        }
        if !(self.es_tolerance.is_finite() && self.es_tolerance >= 1.0) {
            bail!(
                "long_term.es_tolerance must be >= 1, got {}",
                self.es_tolerance
            );
        }
        Ok(())
    }
}

/// Every 5th control step of the test executions (100 Hz), as the learners sample.
const STRIDE: usize = 5;

/// The rows that learn here, the primary DeLaN and the FF-NN (PD-only is the gate's
/// reference, `pd_train`).
const LEARNED: [Row; 2] = [Row::Delan, Row::Ffnn];

/// mean_s sum_j (tau_hat - tau)^2 of `p` on `s` (delan-core's torque MSE).
fn torque_mse(p: &mut Predictor<f64>, s: &Samples) -> Result<f64> {
    let n = s.n_dof;
    let mut tau = vec![0.0; n];
    let mut sum = 0.0;
    for i in 0..s.len() {
        let r = i * n..(i + 1) * n;
        p.inverse(
            &s.q[r.clone()],
            &s.qd[r.clone()],
            &s.qdd[r.clone()],
            &mut tau,
        )?;
        sum += tau
            .iter()
            .zip(&s.tau[r])
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>();
    }
    Ok(sum / s.len().max(1) as f64)
}

/// One pass's scores of the model in use when the validation trajectory was executed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PassScore {
    pub validation_mse: f64,
    pub test_mse: f64,
    /// Training had stopped (early stopping) before this pass's validation.
    pub stopped: bool,
}

/// The learner of the experiment: every `LONG_TERM_TRAIN.len()`-th sample batch (the
/// validation trajectory's) is held out and scores the current model; with `patience`,
/// training stops after that many passes without a new best validation error and the best
/// model is published from then on.
pub(crate) struct Validated {
    inner: Box<dyn Learner>,
    batches: usize,
    test: Samples,
    patience: Option<usize>,
    current: Option<Predictor<f64>>,
    best: Option<(f64, Predictor<f64>)>,
    since_best: usize,
    stopped: bool,
    log: Arc<Mutex<Vec<PassScore>>>,
}

impl Validated {
    fn new(
        inner: Box<dyn Learner>,
        test: Samples,
        patience: Option<usize>,
        log: Arc<Mutex<Vec<PassScore>>>,
    ) -> Self {
        Self {
            inner,
            batches: 0,
            test,
            patience,
            current: None,
            best: None,
            since_best: 0,
            stopped: false,
            log,
        }
    }

    /// Scores the current model on `validation` and the test samples, and decides whether
    /// to stop. Before any model exists (PD only) nothing is scored.
    fn validate(&mut self, validation: &Samples) -> delan_control::Result<()> {
        let err = |e: anyhow::Error| delan_control::Error::Trainer(e.to_string());
        let stopped = self.stopped;
        let Some(p) = self.current.as_mut() else {
            return Ok(());
        };
        let v = torque_mse(p, validation).map_err(err)?;
        let t = torque_mse(p, &self.test).map_err(err)?;
        self.log.lock().expect("not poisoned").push(PassScore {
            validation_mse: v,
            test_mse: t,
            stopped,
        });
        if let (Some(patience), false) = (self.patience, stopped) {
            if self.best.as_ref().is_none_or(|(b, _)| v < *b) {
                self.best = Some((v, p.clone()));
                self.since_best = 0;
            } else {
                self.since_best += 1;
                if self.since_best >= patience {
                    self.stopped = true;
                    // The best validated model is the one in use from now on.
                    self.current = self.best.as_ref().map(|(_, p)| p.clone());
                }
            }
        }
        Ok(())
    }
}

impl Learner for Validated {
    fn add_samples(&mut self, samples: &Samples) -> delan_control::Result<()> {
        let k = self.batches % LONG_TERM_TRAIN.len();
        self.batches += 1;
        if k == LONG_TERM_VALIDATION {
            self.validate(samples)
        } else if self.stopped {
            Ok(())
        } else {
            self.inner.add_samples(samples)
        }
    }
    fn epoch(&mut self) -> delan_control::Result<EpochOutput> {
        if self.stopped {
            let (loss, p) = self.best.as_ref().expect("stopped only with a best model");
            return Ok(EpochOutput {
                loss: *loss,
                predictor: p.clone(),
            });
        }
        let out = self.inner.epoch()?;
        self.current = Some(out.predictor.clone());
        Ok(out)
    }
    fn has_news(&self) -> bool {
        !self.stopped && self.inner.has_news()
    }
}

/// One long run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LongRun {
    pub model: String,
    pub early_stopping: bool,
    pub seed: u64,
    /// Per pass (from the first with a model): validation and test torque MSE.
    pub scores: Vec<PassScore>,
    /// The pass whose validation stopped training (None: never).
    pub stopped_after: Option<usize>,
    /// Tracking error of each training pass (mean over the three executed cosines).
    pub train_history: Vec<f64>,
    /// Label -> tracking error after all passes.
    pub test: BTreeMap<String, f64>,
    pub test_mean: f64,
    pub wall_seconds: f64,
}

/// The `long-term` experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LongTerm {
    pub settings: Settings,
    pub seeds: usize,
    pub test_samples: usize,
    /// PD-only's tracking error on the three training cosines (the set-up check's reference).
    pub pd_train: f64,
    pub runs: Vec<LongRun>,
}

/// PD-only's mean tracking error over the training cosines.
fn pd_train(ctx: &Ctx) -> Result<f64> {
    let cfg = OnlineConfig {
        robot: "two-link".into(),
        trajectories: TrajectoryKind::Cosine,
        train: LONG_TERM_TRAIN.map(String::from).to_vec(),
        test: Vec::new(),
        model: ModelKind::Pd,
        iterations: 1,
        clock: Clock::Lockstep,
        data: ctx.data_path.clone(),
        ..OnlineConfig::default()
    };
    let (report, _, _) = online(&ctx.catalog, &cfg, |_| false, None)?;
    Ok(report.train.tracking_error)
}

/// The test trajectories as the nominal plant measured them under PD + exact RNE.
fn test_samples(ctx: &Ctx) -> Result<Samples> {
    let cfg = OnlineConfig {
        robot: "two-link".into(),
        trajectories: TrajectoryKind::Cosine,
        train: Vec::new(),
        test: LONG_TERM_TEST.map(String::from).to_vec(),
        model: ModelKind::Rne,
        iterations: 1,
        clock: Clock::Lockstep,
        data: ctx.data_path.clone(),
        ..OnlineConfig::default()
    };
    let (_, _, samples) = online(&ctx.catalog, &cfg, |_| false, Some(STRIDE))?;
    concat(&samples)
}

/// DeLaN and the FF-NN per seed, with and without early stopping.
pub fn run(ctx: &Ctx) -> Result<LongTerm> {
    let s = ctx.profile.long_term.clone();
    s.validate()?;
    let test = test_samples(ctx)?;
    let pd = pd_train(ctx)?;
    // The primary row's learners (the thesis prior, ReLU; the profile's tuned rates), with
    // this experiment's budget per trajectory.
    let learners = LEARNED
        .into_iter()
        .map(|m| {
            let l = super::common::learner(&ctx.catalog, &ctx.profile, "two-link", &m)?;
            Ok((
                m,
                LearnerConfig {
                    steps_per_trajectory: Some(s.steps_per_trajectory),
                    ..l
                },
            ))
        })
        .collect::<Result<BTreeMap<Row, LearnerConfig>>>()?;
    let mut jobs = Vec::new();
    for seed in 0..ctx.profile.seeds as u64 {
        for model in &LEARNED {
            for es in [false, true] {
                jobs.push((model.clone(), es, seed));
            }
        }
    }
    let runs = ctx.par_map("long online runs", &jobs, |(model, es, seed)| {
        let (es, seed) = (*es, *seed);
        let kind: ModelKind = model.kind()?;
        let log = Arc::new(Mutex::new(Vec::new()));
        let lc = learners[model].clone();
        let (l, t, lc2, k) = (log.clone(), test.clone(), lc.clone(), kind.clone());
        let patience = es.then_some(s.patience);
        // The trainer thread owns its copy of the priors and kinds.
        let registry = ctx.catalog.registry.clone();
        let hooks = Hooks {
            learner: Some(Box::new(move || {
                let inner = NetworkLearner::new(k, 2, &lc2, seed, &registry)?;
                Ok(Box::new(Validated::new(Box::new(inner), t, patience, l)) as Box<dyn Learner>)
            })),
            ..Hooks::default()
        };
        let cfg = OnlineConfig {
            robot: "two-link".into(),
            trajectories: TrajectoryKind::Cosine,
            train: LONG_TERM_TRAIN.map(String::from).to_vec(),
            test: LONG_TERM_TEST.map(String::from).to_vec(),
            model: kind,
            iterations: s.passes * s.factor,
            seed,
            clock: Clock::Lockstep,
            data: ctx.data_path.clone(),
            learner: lc,
            ..OnlineConfig::default()
        };
        let report = delan_control::run_online_with(&cfg, &ctx.catalog, hooks)
            .with_context(|| format!("long run of {model}"))?;
        let scores = std::mem::take(&mut *log.lock().expect("not poisoned"));
        let stopped_after = scores.iter().position(|p| p.stopped).map(|i| i.max(1) - 1);
        Ok(LongRun {
            model: model.to_string(),
            early_stopping: es,
            seed,
            scores,
            stopped_after,
            train_history: report.train_history.clone(),
            test_mean: report.test.tracking_error,
            test: report.test.per_trajectory,
            wall_seconds: report.wall_seconds,
        })
    })?;
    Ok(LongTerm {
        seeds: ctx.profile.seeds,
        test_samples: test.len(),
        pd_train: pd,
        settings: s,
        runs,
    })
}

fn runs_of<'a>(l: &'a LongTerm, model: &'a Row, es: bool) -> impl Iterator<Item = &'a LongRun> {
    l.runs
        .iter()
        .filter(move |r| r.model == *model && r.early_stopping == es)
}

/// Median over runs of `f(run)[i]` for every i the shortest run has.
fn median_curve(
    l: &LongTerm,
    model: &Row,
    es: bool,
    f: fn(&LongRun) -> Vec<f64>,
) -> Vec<(f64, f64)> {
    let curves: Vec<Vec<f64>> = runs_of(l, model, es).map(f).collect();
    let len = curves.iter().map(Vec::len).min().unwrap_or(0);
    (0..len)
        .map(|i| {
            (
                (i + 1) as f64,
                median(&curves.iter().map(|c| c[i]).collect::<Vec<_>>()),
            )
        })
        .collect()
}

/// Test MSE over passes (with and without early stopping), validation MSE, and the
/// training passes' tracking error.
pub fn plot(l: &LongTerm, path: &Path) -> Result<()> {
    let series = |f: fn(&LongRun) -> Vec<f64>| -> Vec<Series> {
        LEARNED
            .iter()
            .flat_map(|m| {
                [false, true].map(|es| {
                    let s = Series::line(
                        format!(
                            "{}{}",
                            plot::row_label(m),
                            if es { ", early stopping" } else { "" }
                        ),
                        colors::row(m),
                        median_curve(l, m, es, f),
                    );
                    if es {
                        s.dashed()
                    } else {
                        s
                    }
                })
            })
            .collect()
    };
    let base = l.settings.passes as f64;
    let mark = vec![(base, format!("{base}"))];
    plot::line_figure(
        path,
        &format!(
            "Long-term online learning, 2-dof cosines: {}x {} passes, median of {} runs",
            l.settings.factor, l.settings.passes, l.seeds
        ),
        &[
            Panel {
                title: "test torque MSE (cos_4, cos_0@2, cos_1@2)".into(),
                x_label: "pass".into(),
                y_label: "(N m)^2".into(),
                log_y: true,
                series: series(|r| r.scores.iter().map(|p| p.test_mse).collect()),
                marks: mark.clone(),
                ..Panel::default()
            },
            Panel {
                title: "validation torque MSE (cos_2, held out)".into(),
                x_label: "pass".into(),
                y_label: "(N m)^2".into(),
                log_y: true,
                series: series(|r| r.scores.iter().map(|p| p.validation_mse).collect()),
                marks: mark.clone(),
                ..Panel::default()
            },
            Panel {
                title: "training passes: tracking error".into(),
                x_label: "pass".into(),
                y_label: "rad^2".into(),
                log_y: true,
                series: series(|r| r.train_history.clone()),
                marks: mark,
                ..Panel::default()
            },
        ],
        3,
        (640, 480),
    )
}

/// The passes of the long tail, beyond the ordinary budget, with a run's test MSE and its
/// training tracking error on each (both series aligned at the last pass).
fn tail(r: &LongRun, passes: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let test: Vec<f64> = r.scores.iter().map(|p| p.test_mse).collect();
    let n = test.len().min(r.train_history.len());
    let (test, train) = (
        &test[test.len() - n..],
        &r.train_history[r.train_history.len() - n..],
    );
    let from = n.saturating_sub(n.saturating_sub(passes).max(2));
    let x: Vec<f64> = (from..n).map(|i| (i + 1) as f64).collect();
    (x, test[from..].to_vec(), train[from..].to_vec())
}

/// Drift: the fitted growth of a run's training tracking error over the long tail (the
/// model getting worse on what it trains on).
fn drift(r: &LongRun, passes: usize) -> f64 {
    let (x, _, train) = tail(r, passes);
    fitted_growth(&x, &train)
}

/// The fitted growth of a run's test MSE over the long tail.
fn test_growth(r: &LongRun, passes: usize) -> f64 {
    let (x, test, _) = tail(r, passes);
    fitted_growth(&x, &test)
}

/// Overfitting apart from drift: the test MSE's growth over the long tail relative to the
/// training error's (above 1: the test error worsens against the training error, the gap
/// of overfitting; a model that drifts on both alike reads 1).
fn overfitting(r: &LongRun, passes: usize) -> f64 {
    test_growth(r, passes) / drift(r, passes)
}

/// DeLaN overfits less than the FF-NN over the long run; early stopping does not lose
/// (within the tolerance) against training on. Gated on every run's last training pass
/// beating PD-only on the same cosines (median over seeds).
pub fn claims(l: &LongTerm) -> Vec<Claim> {
    let med = |m: &Row, es: bool, f: fn(&LongRun) -> f64| {
        median(&runs_of(l, m, es).map(f).collect::<Vec<_>>())
    };
    let last = |r: &LongRun| r.train_history.last().copied().unwrap_or(f64::NAN);
    let learned: Vec<(String, f64)> = LEARNED
        .iter()
        .flat_map(|m| {
            [false, true].map(|es| {
                (
                    format!(
                        "{}{} (last pass)",
                        plot::row_label(m),
                        if es { " with early stopping" } else { "" }
                    ),
                    med(m, es, last),
                )
            })
        })
        .collect();
    let gate = super::online::learners_learned(l.pd_train, &learned, "on the same cosines");
    let n = l.settings.passes;
    let on = |m: &Row, f: fn(&LongRun, usize) -> f64| {
        median(&runs_of(l, m, false).map(|r| f(r, n)).collect::<Vec<_>>())
    };
    let trends = LEARNED
        .iter()
        .map(|m| {
            format!(
                "{} training error {:.2}x, test MSE {:.2}x (overfitting index {:.2})",
                plot::row_label(m),
                on(m, drift),
                on(m, test_growth),
                on(m, overfitting)
            )
        })
        .collect::<Vec<_>>()
        .join("; ");
    let tol = l.settings.es_tolerance;
    let es_rows: Vec<(&Row, f64, f64)> = LEARNED
        .iter()
        .map(|m| {
            (
                m,
                med(m, true, |r| r.test_mean),
                med(m, false, |r| r.test_mean),
            )
        })
        .collect();
    let passes = l.settings.passes * l.settings.factor;
    // Per-seed values for the intervals, the rows paired by seed.
    let per_seed = |m: &Row, es: bool, f: fn(&LongRun) -> f64| -> Vec<f64> {
        by_seed(l.seeds, |seed| {
            runs_of(l, m, es).find(|r| r.seed == seed).map(f)
        })
    };
    let index = |m: &Row| -> Vec<f64> {
        by_seed(l.seeds, |seed| {
            runs_of(l, m, false)
                .find(|r| r.seed == seed)
                .map(|r| overfitting(r, n))
        })
    };
    let (ovd, ovf) = (index(&Row::Delan), index(&Row::Ffnn));
    let es_tests = LEARNED
        .iter()
        .map(|m| {
            let (w, wo) = (
                per_seed(m, true, |r| r.test_mean),
                per_seed(m, false, |r| r.test_mean),
            );
            Test::new(
                format!(
                    "{} test error with / without early stopping",
                    plot::row_label(m)
                ),
                paired_bootstrap(l.seeds, |pick| stat(&w, pick) / stat(&wo, pick)),
                Criterion::AtMost(tol),
            )
        })
        .collect();
    Claim::gated(
        vec![
            Claim::judged(
                "long-term",
                "DeLaN is less susceptible to overfitting than the FF-NN in long-term online learning (5.5)",
                format!(
                    "fitted growth over the passes beyond the ordinary {n} (of {passes}), median over {} runs without early stopping: {trends}. The overfitting index is the test MSE's growth over the training error's, so drift (both worsening alike) is told apart from overfitting (the test error worsening against the training error) (held if DeLaN's index is below the FF-NN's)",
                    l.seeds
                ),
                vec![Test::new(
                    "DeLaN / FF-NN median overfitting index",
                    paired_bootstrap(l.seeds, |pick| stat(&ovd, pick) / stat(&ovf, pick)),
                    Criterion::Below(1.0),
                )],
            ),
            Claim::judged(
                "long-term",
                "Early stopping on a validation set deals with overfitting: the test tracking error after 10x the passes is no worse with it (5.5)",
                format!(
                    "median test tracking error after {passes} passes, with / without early stopping (patience {}): {} (held if with <= {tol} x without for both)",
                    l.settings.patience,
                    es_rows
                        .iter()
                        .map(|(m, w, wo)| format!("{} {} / {}", plot::row_label(m), sig(*w), sig(*wo)))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                es_tests,
            ),
        ],
        gate,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reproduce::report::{assert_measured, assert_verdicts};

    fn run(model: Row, es: bool, test_mse: &[f64], train: &[f64], final_test: f64) -> LongRun {
        LongRun {
            model: model.to_string(),
            early_stopping: es,
            seed: 0,
            scores: test_mse
                .iter()
                .map(|&t| PassScore {
                    validation_mse: t,
                    test_mse: t,
                    stopped: false,
                })
                .collect(),
            stopped_after: None,
            train_history: train.to_vec(),
            test: BTreeMap::new(),
            test_mean: final_test,
            wall_seconds: 0.0,
        }
    }

    fn result(runs: Vec<LongRun>) -> LongTerm {
        LongTerm {
            settings: Settings {
                passes: 1,
                factor: 10,
                steps_per_trajectory: 1,
                patience: 2,
                es_tolerance: 1.1,
            },
            seeds: 1,
            test_samples: 0,
            pd_train: 10.0,
            runs,
        }
    }

    #[test]
    fn delan_overfitting_less_and_early_stopping_not_losing_holds() {
        // DeLaN drifts: training and test error both double over the tail (index 1). The
        // FF-NN's training error falls while its test MSE rises (index 4 / 0.5 = 8 on the
        // fitted lines: a growing gap, overfitting).
        let l = result(vec![
            run(Row::Delan, false, &[4.0, 2.0, 4.0], &[9.0, 1.0, 2.0], 5.0),
            run(Row::Delan, true, &[4.0, 2.0, 2.0], &[9.0, 1.0, 1.0], 5.2),
            run(Row::Ffnn, false, &[4.0, 1.0, 4.0], &[9.0, 1.0, 0.5], 9.0),
            run(Row::Ffnn, true, &[4.0, 1.0, 1.0], &[9.0, 1.0, 1.0], 6.0),
        ]);
        let c = claims(&l);
        assert_verdicts(&c, true);
        assert_measured(
            &c[0],
            "DeLaN training error 2.00x, test MSE 2.00x (overfitting index 1.00)",
        );
        assert_measured(
            &c[0],
            "FF-NN training error 0.50x, test MSE 4.00x (overfitting index 8.00)",
        );
    }

    #[test]
    fn delan_overfitting_more_or_early_stopping_losing_is_not_held() {
        let l = result(vec![
            run(Row::Delan, false, &[4.0, 1.0, 4.0], &[9.0, 1.0, 1.0], 5.0),
            run(Row::Delan, true, &[4.0, 1.0, 1.0], &[9.0, 1.0, 1.0], 6.0),
            run(Row::Ffnn, false, &[4.0, 1.0, 1.5], &[9.0, 1.0, 1.5], 9.0),
            run(Row::Ffnn, true, &[4.0, 1.0, 1.0], &[9.0, 1.0, 1.0], 6.0),
        ]);
        let c = claims(&l);
        // DeLaN's index 4 > the FF-NN's 1 (it drifts, it does not overfit); DeLaN's early
        // stopping 6 > 1.1 x 5.
        assert_verdicts(&c, false);
    }

    #[test]
    fn a_learner_that_did_not_beat_pd_on_its_training_cosines_fails_the_set_up() {
        let l = result(vec![
            run(Row::Delan, false, &[4.0, 2.0, 2.2], &[10.0, 1.0], 5.0),
            run(Row::Delan, true, &[4.0, 2.0, 2.0], &[10.0, 1.0], 5.2),
            run(Row::Ffnn, false, &[4.0, 1.0, 3.0], &[10.0, 12.0], 9.0),
            run(Row::Ffnn, true, &[4.0, 1.0, 1.0], &[10.0, 1.0], 6.0),
        ]);
        for c in claims(&l) {
            assert!(!c.held);
            let why = c.set_up_failed.expect("set-up failed");
            assert!(
                why.contains("FF-NN (last pass) 12.0 >= PD-only 10.0"),
                "{why}"
            );
            assert!(!why.contains("DeLaN"), "{why}");
        }
    }
}
