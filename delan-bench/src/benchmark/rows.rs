//! The scorecard's rows: what each one is, the training request it makes for a task, its
//! learning rate chosen on validation data, and the scores of one trained model.
use super::data::{FitData, TestSet};
use super::profile::BenchProfile;
use anyhow::{bail, Context, Result};
use delan_control::rigid_step::RigidStep;
use delan_control::robots::Robot;
use delan_control::Catalog;
use delan_core::request::{self, DefaultTest, TrainRequest};
use delan_core::rollout::{rollout, Integrator, ModelStep};
use delan_core::train::metrics::{mse_per_joint, predict};
use delan_core::{InverseDynamics, Model, ModelName, Samples};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Seeds of the tuning runs are `TUNE_SEED + k`: never a scored seed (those are
/// `0..seeds`), so no scored model is the one whose validation error picked its rate.
pub const TUNE_SEED: u64 = 1_000_000;

/// Validation evaluations per training run (early stopping and the restored best weights).
pub const EVALUATIONS: usize = 20;

/// One row of the scorecard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The row's label (the prior's, the kind's, or `ffnn`).
    pub name: String,
    pub kind: RowKind,
    /// A reference row of the profile (false: a prior under test, `--prior`).
    pub reference: bool,
}

/// What a row trains.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "type")]
pub enum RowKind {
    /// The feed-forward network of the same width and depth.
    Ffnn,
    /// DeLaN with a prior of the catalog and settings merged over its defaults (and the
    /// robot's mass-matrix parametrisation).
    Delan {
        prior: String,
        config: Option<serde_json::Value>,
    },
    /// A registered model kind with the profile's `[kinds.<kind>]` settings.
    Kind { kind: String },
}

impl Row {
    /// A reference row by name: `ffnn`, a model kind, or a prior.
    pub fn reference(catalog: &Catalog, name: &str) -> Result<Self> {
        let reg = &catalog.registry;
        let kind = if name == "ffnn" {
            RowKind::Ffnn
        } else if reg.model_entry(name).is_ok() {
            RowKind::Kind { kind: name.into() }
        } else if reg.entry(name).is_ok() {
            RowKind::Delan {
                prior: name.into(),
                config: None,
            }
        } else {
            bail!(
                "reference row '{name}': neither ffnn, a model kind ({}) nor a prior ({})",
                reg.model_names().join(", "),
                reg.names().join(", ")
            );
        };
        Ok(Self {
            name: name.into(),
            kind,
            reference: true,
        })
    }

    /// A prior under test (`--prior NAME [--prior-config JSON]`), checked against the
    /// catalog now: its settings must resolve.
    pub fn prior(catalog: &Catalog, name: &str, config: Option<serde_json::Value>) -> Result<Self> {
        catalog
            .registry
            .resolve(name, config.as_ref())
            .with_context(|| format!("--prior {name}"))?;
        Ok(Self {
            name: name.into(),
            kind: RowKind::Delan {
                prior: name.into(),
                config,
            },
            reference: false,
        })
    }

    /// Whether the row has a learning rate to tune (the network rows; a model kind fits its
    /// own hyperparameters, GPR by its marginal likelihood).
    pub fn tunes_lr(&self) -> bool {
        !matches!(self.kind, RowKind::Kind { .. })
    }
}

/// How one task trains: its robot (whose mass-matrix settings the DeLaN rows get), budget
/// and network.
pub struct Budget<'a> {
    pub robot: &'a Robot,
    /// The task's model-kind settings, merged over the profile's.
    pub kinds: Option<&'a BTreeMap<String, serde_json::Value>>,
    pub steps: usize,
    pub width: usize,
    pub depth: usize,
}

/// The training request of `row` on a task: the profile's shared settings, the task's
/// budget, `lr` and `seed`; validation trajectories are the first `val_count` of the data.
pub fn request(
    p: &BenchProfile,
    catalog: &Catalog,
    row: &Row,
    budget: &Budget,
    fit: &FitData,
    lr: f64,
    seed: u64,
) -> Result<TrainRequest> {
    let train_len: usize = fit.dataset().trajectories[fit.validation_count()..]
        .iter()
        .map(|t| t.len())
        .sum();
    let epochs = crate::reproduce::common::epochs_for_steps(budget.steps, train_len, p.batch);
    let mut req = TrainRequest {
        width: budget.width,
        depth: budget.depth,
        epochs,
        // The same number of validation checks in every run, whatever the set size.
        eval_every: epochs.div_ceil(EVALUATIONS).max(1),
        batch: p.batch,
        lr,
        seed,
        loss: p.loss,
        val_count: fit.validation_count(),
        patience: p.patience,
        ..TrainRequest::default()
    };
    match &row.kind {
        RowKind::Ffnn => {
            req.model = ModelName::Ffnn;
            req.activation = p.ffnn_activation()?;
        }
        RowKind::Delan { prior, config } => {
            req.model = ModelName::Delan;
            req.activation = p.delan_activation()?;
            let pc = budget
                .robot
                .prior(&catalog.registry, prior, config.as_ref())?;
            req.prior = pc.name;
            req.prior_config = Some(pc.config);
        }
        RowKind::Kind { kind } => {
            req.model = ModelName::Kind(kind.clone());
            let mut config = p.kinds.get(kind).cloned();
            if let Some(over) = budget.kinds.and_then(|k| k.get(kind)) {
                let base = config.get_or_insert_with(|| serde_json::json!({}));
                delan_core::prior::registry::merge(base, over);
            }
            req.model_config = config;
        }
    }
    Ok(req)
}

/// A model trained for the scorecard, with its cost.
pub struct Fitted {
    pub model: Model,
    pub validation_error: f64,
    pub train_seconds: f64,
    pub predict_us: Option<f64>,
}

/// Trains `req` on `fit` (the only data it sees) and scores it on the validation
/// trajectories.
pub fn fit_row(catalog: &Catalog, req: &TrainRequest, fit: &FitData) -> Result<Fitted> {
    let trained = request::train(
        req,
        fit.dataset(),
        &catalog.registry,
        DefaultTest::Nothing,
        &mut |_| true,
    )?;
    let validation = fit.validation()?;
    let validation_error = nmse(
        &predict(&trained.model, &validation)?.torque,
        &validation.tau,
        validation.n_dof,
    );
    Ok(Fitted {
        validation_error,
        train_seconds: trained.result["train_seconds"].as_f64().unwrap_or(f64::NAN),
        predict_us: trained.result["predict_us_per_sample"].as_f64(),
        model: trained.model,
    })
}

/// The normalised MSE, `1/n sum_j mean_s (pred_sj - tau_sj)^2 / var_s(tau_j)`: each joint's
/// error over the variance of its torque on the same samples (1 is as good as predicting the
/// mean; joints of different torque scale weigh the same).
pub fn nmse(pred: &[f64], tau: &[f64], n: usize) -> f64 {
    let mse = mse_per_joint(pred, tau, n);
    let var = torque_variance(tau, n);
    mse.iter().zip(&var).map(|(m, v)| m / v).sum::<f64>() / n as f64
}

/// Each joint's torque variance, held at least 1e-12 of the largest joint's, so a joint
/// whose torque hardly moves cannot turn a rounding error into an nMSE of 1e20.
fn torque_variance(tau: &[f64], n: usize) -> Vec<f64> {
    let var = delan_core::dataset::column_variance(tau, n);
    let floor = 1e-12 * var.iter().copied().fold(0.0, f64::max);
    var.iter()
        .map(|v| v.max(floor).max(f64::MIN_POSITIVE))
        .collect()
}

/// What one learning rate scored on the validation trajectories, per tuning seed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TunePoint {
    pub lr: f64,
    /// Validation nMSE of each tuning seed (NaN: the run failed, `errors` says why).
    #[serde(with = "super::num::many")]
    pub validation_error: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<String>,
}

/// Every rate of the profile's grid at every tuning seed (`TUNE_SEED + k`), each scored by
/// `validation(lr, seed)` (a run's validation error); a failed run is a NaN point with its
/// error, never chosen.
pub fn tune_grid(p: &BenchProfile, validation: impl Fn(f64, u64) -> Result<f64>) -> Vec<TunePoint> {
    p.tune
        .lrs
        .iter()
        .map(|&lr| {
            let mut point = TunePoint {
                lr,
                validation_error: Vec::new(),
                errors: Vec::new(),
            };
            for k in 0..p.tune.seeds as u64 {
                let seed = TUNE_SEED + k;
                match validation(lr, seed) {
                    Ok(e) => point.validation_error.push(e),
                    Err(e) => {
                        point.validation_error.push(f64::NAN);
                        point.errors.push(format!("seed {seed}: {e:#}"));
                    }
                }
            }
            point
        })
        .collect()
}

/// The geometric mean of positive values; NaN if any is not a positive finite number.
pub fn geomean(v: &[f64]) -> f64 {
    if v.is_empty() || v.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
        return f64::NAN;
    }
    (v.iter().map(|x| x.ln()).sum::<f64>() / v.len() as f64).exp()
}

/// The grid point with the lowest geometric-mean validation nMSE; a rate whose runs failed
/// is never chosen, and none left is an error.
pub fn choose_lr(points: &[TunePoint]) -> Result<f64> {
    points
        .iter()
        .map(|p| (p.lr, geomean(&p.validation_error)))
        .filter(|(_, s)| s.is_finite())
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(lr, _)| lr)
        .context("every learning rate of the grid failed on the validation trajectories")
}

/// The scores of one model on one test set.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Score {
    /// The task's error: torque nMSE ([`nmse`]) offline, the tracking error of the
    /// held-out executions online.
    #[serde(with = "super::num::one")]
    pub error: f64,
    #[serde(with = "super::num::many")]
    pub nmse_per_joint: Vec<f64>,
    /// The inertial, Coriolis and gravity torques' errors against the plant's rigid body,
    /// each joint's MSE over the variance of its *total* torque (a component that is zero at
    /// a joint, gravity about a vertical axis, has no variance of its own to divide by),
    /// averaged over joints; DeLaN rows on data with ground truth.
    #[serde(default, with = "super::num::maybe_many")]
    pub components: Option<Vec<f64>>,
    /// Share of samples whose learned H has a positive smallest eigenvalue; `Some(1)` with
    /// `by_construction` where the prior's H is positive definite by construction.
    pub h_positive: Option<f64>,
    pub h_by_construction: bool,
    /// Share of samples with qd . tau_friction >= 0, where the row reports a friction part.
    pub dissipative: Option<f64>,
    /// Passive rollouts: median over the starts of |E(x_K) - E(x_0)| / max_k T_true(k), the
    /// true energy at the learned model's final state (E = T + V of the plant) against the
    /// kinetic energy the true passive motion reaches (inf: a diverged rollout).
    #[serde(default, with = "super::num::maybe")]
    pub energy_drift: Option<f64>,
}

/// Scores `model` on `set`; `physical`: the row is a DeLaN, whose decomposition is its
/// Lagrangian's (an FF-NN's "components", its output at qdd = 0 and such, are not physical
/// and are not scored); `plant` is the true rigid body for the passive rollouts.
pub fn score(
    model: &Model,
    physical: bool,
    set: &TestSet,
    plant: Option<&delan_sim::Model>,
    dt: f64,
    rollout_steps: usize,
) -> Result<Score> {
    let s: &Samples = &set.samples;
    let n = s.n_dof;
    let pred = predict(model, s)?;
    let var = torque_variance(&s.tau, n);
    let relative = |pred: &[f64], truth: &[f64]| -> Vec<f64> {
        let mse = mse_per_joint(pred, truth, n);
        mse.iter().zip(&var).map(|(m, v)| m / v).collect()
    };
    let mean = |v: Vec<f64>| v.iter().sum::<f64>() / n as f64;
    let per_joint = relative(&pred.torque, &s.tau);
    let physical = physical && pred.decomposed;
    let components = match (&s.truth, physical) {
        (Some((m, c, g)), true) => Some(vec![
            mean(relative(&pred.inertial, m)),
            mean(relative(&pred.coriolis, c)),
            mean(relative(&pred.gravity, g)),
        ]),
        _ => None,
    };
    let (h_positive, h_by_construction) = match (&pred.mass_matrix_eigenvalues, physical) {
        (Some(e), _) => (
            Some(e.iter().filter(|x| **x > 0.0).count() as f64 / e.len().max(1) as f64),
            false,
        ),
        (None, true) => (Some(1.0), true),
        (None, false) => (None, false),
    };
    let dissipative = pred
        .non_conservative
        .iter()
        .find(|(name, _)| *name == "friction")
        .map(|(_, f)| {
            let ok = (0..s.len())
                .filter(|&i| {
                    let r = i * n..(i + 1) * n;
                    s.qd[r.clone()]
                        .iter()
                        .zip(&f[r])
                        .map(|(a, b)| a * b)
                        .sum::<f64>()
                        >= 0.0
                })
                .count();
            ok as f64 / s.len().max(1) as f64
        });
    let energy_drift = match plant {
        Some(p) if !set.rollout_starts.is_empty() && model.has_forward() && rollout_steps > 0 => {
            Some(passive_drift(
                model,
                p,
                &set.rollout_starts,
                dt,
                rollout_steps,
            )?)
        }
        _ => None,
    };
    Ok(Score {
        error: per_joint.iter().sum::<f64>() / n as f64,
        nmse_per_joint: per_joint,
        components,
        h_positive,
        h_by_construction,
        dissipative,
        energy_drift,
    })
}

/// [`Score::energy_drift`]: RK4 rollouts under zero torque of the learned forward model and
/// of the true rigid body from each start.
fn passive_drift(
    model: &Model,
    plant: &delan_sim::Model,
    starts: &[(Vec<f64>, Vec<f64>)],
    dt: f64,
    steps: usize,
) -> Result<f64> {
    let n = plant.nv();
    let mut data = delan_sim::Data::new(plant);
    let mut drifts = Vec::with_capacity(starts.len());
    for (q0, qd0) in starts {
        let zero = vec![0.0; steps * n];
        let truth = rollout(
            &mut RigidStep::new(plant.clone()),
            Integrator::Rk4,
            dt,
            q0,
            qd0,
            &zero,
        )?;
        let scale = (0..=steps)
            .map(|k| delan_sim::kinetic_energy(plant, &mut data, truth.q_at(k), truth.qd_at(k)))
            .fold(0.0, f64::max);
        let learned = ModelStep::new(model)
            .and_then(|mut m| rollout(&mut m, Integrator::Rk4, dt, q0, qd0, &zero));
        let drift = match learned {
            Ok(r) => {
                let e0 = delan_sim::total_energy(plant, &mut data, q0, qd0);
                let e1 = delan_sim::total_energy(plant, &mut data, r.q_at(steps), r.qd_at(steps));
                (e1 - e0).abs() / scale.max(1e-12)
            }
            // A rollout that stops being finite has not conserved anything.
            Err(_) => f64::INFINITY,
        };
        drifts.push(drift);
    }
    drifts.sort_by(f64::total_cmp);
    Ok(drifts[drifts.len() / 2])
}

impl SeedRun {
    /// A run of `seed` on the `train` trajectories at `lr`, before it has a result.
    pub fn new(seed: u64, train: Vec<String>, lr: Option<f64>) -> Self {
        Self {
            seed,
            train,
            lr,
            validation_error: f64::NAN,
            train_seconds: f64::NAN,
            predict_us: None,
            scores: BTreeMap::new(),
            error: None,
        }
    }
}

/// One scored run of a row on a task.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SeedRun {
    pub seed: u64,
    pub train: Vec<String>,
    pub lr: Option<f64>,
    #[serde(with = "super::num::one")]
    pub validation_error: f64,
    #[serde(with = "super::num::one")]
    pub train_seconds: f64,
    pub predict_us: Option<f64>,
    /// Test set name -> scores.
    pub scores: BTreeMap<String, Score>,
    /// Why the run failed (then `scores` is empty).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}
