//! Minibatch training with Adam and L2 weight decay (thesis eq. 3.10) of the inverse, the
//! forward or both dynamics ([`Fit`]), an optional power-conservation loss and optional
//! early stopping on a validation set.
pub mod metrics;
pub mod optim;

use crate::dataset::Samples;
use crate::error::{config_err, invalid, Error, Result};
use crate::model::{InverseDynamics, Model};
use crate::train::metrics::{evaluate, evaluate_forward, Metrics};
use crate::train::optim::{Optimizer, OptimizerKind};
use candle_core::{DType, Tensor};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::str::FromStr;
use std::time::Instant;

/// The per-sample torque loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LossKind {
    /// mean_b sum_j (tau_hat - tau)^2 (the public PyTorch code).
    Mse,
    /// mean_b sum_j (tau_hat - tau)^2 / var_train(tau_j) (the public JAX code).
    Normalized,
}

impl std::fmt::Display for LossKind {
    /// The name it is parsed from.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Mse => "mse",
            Self::Normalized => "normalized",
        })
    }
}

impl FromStr for LossKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "mse" => Ok(Self::Mse),
            "normalized" | "normalised" => Ok(Self::Normalized),
            other => Err(Error::UnknownName {
                what: "loss",
                name: other.to_string(),
                known: "mse, normalized".into(),
            }),
        }
    }
}

/// Which dynamics a model is fitted by: its inverse model (torque from the motion, thesis
/// eq. 3.10), its forward model (acceleration from the torque, qdd_hat = H^-1 (tau - c - g),
/// the forward term of the public JAX code's losses) or both terms summed (the public JAX
/// code's `dynamics_model` computes both).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fit {
    /// mean_b sum_j w_j (tau_hat - tau)_j^2.
    #[default]
    Inverse,
    /// mean_b sum_j v_j (qdd_hat - qdd)_j^2, v_j = 1 or 1 / var_train(qdd_j).
    Forward,
    /// The inverse term plus the forward term.
    Combined,
}

impl Fit {
    /// Whether the loss has the torque term.
    pub fn inverse(self) -> bool {
        self != Fit::Forward
    }

    /// Whether the loss has the acceleration term.
    pub fn forward(self) -> bool {
        self != Fit::Inverse
    }

    /// Whether this is the default (kept out of serialised configs so that they read as
    /// before).
    pub fn is_inverse(&self) -> bool {
        *self == Fit::Inverse
    }
}

impl std::fmt::Display for Fit {
    /// The name it is parsed from.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Inverse => "inverse",
            Self::Forward => "forward",
            Self::Combined => "combined",
        })
    }
}

impl FromStr for Fit {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "inverse" => Ok(Self::Inverse),
            "forward" => Ok(Self::Forward),
            "combined" | "both" => Ok(Self::Combined),
            other => Err(Error::UnknownName {
                what: "fit",
                name: other.to_string(),
                known: "inverse, forward, combined".into(),
            }),
        }
    }
}

/// Stop when the validation torque MSE has not improved for `patience` evaluations; the
/// best weights are restored.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EarlyStopping {
    /// Evaluate every this many epochs.
    pub every: usize,
    /// Evaluations without improvement before stopping.
    pub patience: usize,
}

impl EarlyStopping {
    /// Evaluate every 50 epochs, stop after 10 evaluations without improvement.
    pub const DEFAULT: EarlyStopping = EarlyStopping {
        every: 50,
        patience: 10,
    };
}

/// Training hyperparameters; defaults are the public PyTorch code's, except the optimiser:
/// plain Adam with coupled L2 decay (thesis eq. 3.10). The public code's AMSGrad keeps the
/// largest second-moment estimate of the first, very large, gradients and so crawls: on
/// seed 0 it reaches a test torque MSE of 6.7e-3 in 10,000 epochs where Adam reaches 1.3e-4.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub weight_decay: f64,
    pub optimizer: OptimizerKind,
    pub loss: LossKind,
    /// The dynamics the loss scores (`loss` weights its terms: mse or normalised by the
    /// training variance of tau, respectively qdd). Under a forward fit, early stopping
    /// watches the validation acceleration MSE instead of the torque MSE.
    #[serde(default, skip_serializing_if = "Fit::is_inverse")]
    pub fit: Fit,
    /// Weight of the power loss mean_b (qd^T (tau_hat - tau))^2; 0 disables it.
    pub power_weight: f64,
    /// Drop the last partial batch of each epoch (the public code does).
    pub drop_last: bool,
    /// Seed of the per-epoch shuffle.
    pub seed: u64,
    pub early_stopping: Option<EarlyStopping>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 10_000,
            batch_size: 512,
            lr: 5e-4,
            weight_decay: 1e-5,
            optimizer: OptimizerKind::Adam,
            loss: LossKind::Mse,
            fit: Fit::Inverse,
            power_weight: 0.0,
            drop_last: true,
            seed: 0,
            early_stopping: None,
        }
    }
}

impl TrainConfig {
    /// Rejects values out of range before any work is done.
    pub fn validate(&self) -> Result<()> {
        use crate::bounds::{check_count, MAX_BATCH, MAX_STEPS};
        if self.epochs == 0 {
            return invalid("epochs", self.epochs, "must be at least 1");
        }
        check_count("epochs", self.epochs, 1, MAX_STEPS, "a budget of work")?;
        if self.batch_size == 0 {
            return invalid("batch_size", self.batch_size, "must be at least 1");
        }
        check_count(
            "batch_size",
            self.batch_size,
            1,
            MAX_BATCH,
            "more samples than any dataset delan reads",
        )?;
        if !(self.power_weight.is_finite() && self.power_weight >= 0.0) {
            return invalid("power_weight", self.power_weight, "must be >= 0 and finite");
        }
        if let Some(es) = self.early_stopping {
            if es.every == 0 || es.patience == 0 {
                return config_err("early stopping needs every >= 1 and patience >= 1");
            }
            check_count("eval_every", es.every, 1, MAX_STEPS, "a count of epochs")?;
            check_count(
                "patience",
                es.patience,
                1,
                MAX_STEPS,
                "a count of evaluations",
            )?;
        }
        Ok(())
    }
}

/// Progress of one epoch, handed to the caller's callback.
#[derive(Clone, Debug)]
pub struct EpochInfo {
    pub epoch: usize,
    pub epochs: usize,
    pub loss: f64,
    pub validation_mse: Option<f64>,
}

/// What training did.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainReport {
    /// Mean training loss of each epoch.
    pub loss_history: Vec<f64>,
    /// (epoch, validation torque MSE, or acceleration MSE under a forward fit) at each
    /// evaluation.
    pub validation_history: Vec<(usize, f64)>,
    pub epochs: usize,
    pub steps: usize,
    /// Epoch whose weights the model holds (the best one under early stopping).
    pub best_epoch: usize,
    pub train_seconds: f64,
    /// Training samples times epochs over wall time.
    pub samples_per_second: f64,
    /// Per-joint torque variance of the training set (the normalised loss's scale).
    pub tau_variance: Vec<f64>,
    pub validation: Option<Metrics>,
}

/// Host-side minibatch assembly into reusable buffers: no gather op in the graph.
#[derive(Default)]
struct Batcher {
    scratch: [Vec<f64>; 4],
}

impl Batcher {
    fn batch(
        &mut self,
        s: &Samples,
        idx: &[usize],
        (dtype, device): (DType, &candle_core::Device),
    ) -> Result<[Tensor; 4]> {
        let n = s.n_dof;
        let mut out = Vec::with_capacity(4);
        for (src, dst) in [&s.q, &s.qd, &s.qdd, &s.tau]
            .into_iter()
            .zip(self.scratch.iter_mut())
        {
            dst.clear();
            for &i in idx {
                dst.extend_from_slice(&src[i * n..(i + 1) * n]);
            }
            let t = Tensor::from_slice(dst.as_slice(), (idx.len(), n), device)?;
            out.push(if dtype == DType::F64 {
                t
            } else {
                t.to_dtype(dtype)?
            });
        }
        Ok(out.try_into().expect("four tensors"))
    }
}

/// What a batch is scored by.
#[derive(Clone, Debug)]
pub struct Objective {
    pub loss: LossKind,
    /// 1 / var_train(tau_j), (1, n_dof); used by [`LossKind::Normalized`].
    pub inv_var: Tensor,
    /// Weight of the power term; 0 disables it.
    pub power_weight: f64,
    /// The dynamics scored.
    pub fit: Fit,
    /// 1 / var_train(qdd_j), (1, n_dof); used by a normalised forward term.
    pub inv_var_qdd: Tensor,
}

/// The training loss of one batch, with w_j = 1 or 1 / var(tau_j) and v_j = 1 or
/// 1 / var(qdd_j) ([`LossKind`]); for [`Fit::Inverse`]
/// mean_b sum_j w_j (tau_hat - tau)_j^2 + power_weight mean_b (qd^T (tau_hat - tau))^2
/// plus the prior's penalty lambda mean_b sum_j w_j x_j^2, where it has one; for
/// [`Fit::Forward`] mean_b sum_j v_j (qdd_hat - qdd)_j^2 with qdd_hat = f(q, qd, tau)
/// ([`InverseDynamics::forward`]); for [`Fit::Combined`] the sum of both.
pub fn batch_loss(
    model: &dyn InverseDynamics,
    [q, qd, qdd, tau]: &[Tensor; 4],
    objective: &Objective,
) -> Result<Tensor> {
    let weighted = |x: &Tensor, inv_var: &Tensor| -> Result<Tensor> {
        let sq = x.sqr()?;
        let sq = match objective.loss {
            LossKind::Mse => sq,
            LossKind::Normalized => sq.broadcast_mul(inv_var)?,
        };
        Ok(sq.sum(1)?.mean(0)?)
    };
    let mut total: Option<Tensor> = None;
    let mut add = |t: Tensor| -> Result<()> {
        total = Some(match total.take() {
            Some(l) => (l + t)?,
            None => t,
        });
        Ok(())
    };
    if objective.fit.inverse() {
        let (tau_hat, penalty) = model.inverse_for_training(q, qd, qdd)?;
        let err = (tau_hat - tau)?;
        add(weighted(&err, &objective.inv_var)?)?;
        if let Some(p) = penalty {
            if p.weight != 0.0 {
                add((weighted(&p.x, &objective.inv_var)? * p.weight)?)?;
            }
        }
        if objective.power_weight > 0.0 {
            let p = (err * qd)?.sum(1)?.sqr()?.mean(0)?;
            add((p * objective.power_weight)?)?;
        }
    }
    if objective.fit.forward() {
        let qdd_hat = model.forward(q, qd, tau)?;
        add(weighted(&(qdd_hat - qdd)?, &objective.inv_var_qdd)?)?;
    }
    Ok(total.expect("a fit has at least one term"))
}

/// Stateful training, one epoch at a time: the optimiser state and the shuffle stream
/// persist between epochs, and the sample set may grow in between (online learning).
pub struct Trainer {
    cfg: TrainConfig,
    opt: Optimizer,
    rng: ChaCha8Rng,
    batcher: Batcher,
    order: Vec<usize>,
    /// Epochs and optimiser steps done so far.
    pub epochs: usize,
    pub steps: usize,
}

impl Trainer {
    /// A trainer for `model` (whose parameters it will update).
    pub fn new(model: &Model, cfg: &TrainConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            cfg: cfg.clone(),
            opt: Optimizer::with_stages(
                model.params(),
                cfg.optimizer,
                cfg.lr,
                cfg.weight_decay,
                &model.stages(),
            )?,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            batcher: Batcher::default(),
            order: Vec::new(),
            epochs: 0,
            steps: 0,
        })
    }

    /// The scoring of batches drawn from `samples` (the normalised loss uses their
    /// per-joint torque variance).
    pub fn objective(&self, model: &Model, samples: &Samples) -> Result<Objective> {
        let var = samples.tau_variance();
        if self.cfg.loss == LossKind::Normalized && var.iter().any(|v| v.is_nan() || *v <= 0.0) {
            return Err(Error::Numerical {
                what: "normalised loss".into(),
                reason: format!("a joint's training torque has zero variance ({var:?})"),
            });
        }
        let fit = self.cfg.fit;
        if fit.forward() && !model.has_forward() {
            return Err(Error::NoForwardModel {
                model: model.describe(),
            });
        }
        let var_qdd = crate::dataset::column_variance(&samples.qdd, samples.n_dof);
        if fit.forward()
            && self.cfg.loss == LossKind::Normalized
            && var_qdd.iter().any(|v| v.is_nan() || *v <= 0.0)
        {
            return Err(Error::Numerical {
                what: "normalised forward loss".into(),
                reason: format!("a joint's training acceleration has zero variance ({var_qdd:?})"),
            });
        }
        let params = model.params();
        let row = |v: &[f64]| -> Result<Tensor> {
            let inv: Vec<f64> = v.iter().map(|v| 1.0 / v).collect();
            Ok(Tensor::from_vec(inv, (1, samples.n_dof), params.device())?
                .to_dtype(params.dtype())?)
        };
        Ok(Objective {
            loss: self.cfg.loss,
            inv_var: row(&var)?,
            power_weight: self.cfg.power_weight,
            fit,
            inv_var_qdd: row(&var_qdd)?,
        })
    }

    /// One pass over `samples` in shuffled minibatches; returns the mean batch loss.
    /// A non-finite loss is [`Error::NonFiniteLoss`] and leaves the step undone. Runs with
    /// subnormal floats flushed to zero (a guard sets the CPU's flush-to-zero mode for the
    /// epoch).
    pub fn epoch(
        &mut self,
        model: &Model,
        samples: &Samples,
        objective: &Objective,
    ) -> Result<f64> {
        // Subnormal floats cost a microcode assist each ([`crate::cpu::denormals`]).
        let _flush = crate::cpu::denormals::FlushDenormals::new();
        if samples.n_dof != model.n_dof() {
            return Err(Error::Shape {
                what: "training data".into(),
                reason: format!("{} joints, the model {}", samples.n_dof, model.n_dof()),
            });
        }
        let len = samples.len();
        if len == 0 {
            return config_err("no training samples");
        }
        let batch = self.cfg.batch_size.min(len);
        self.order.clear();
        self.order.extend(0..len);
        self.order.shuffle(&mut self.rng);
        self.epochs += 1;
        let (dtype, device) = (model.params().dtype(), model.params().device().clone());
        let (mut sum, mut count) = (0.0, 0);
        for chunk in self.order.chunks(batch) {
            if self.cfg.drop_last && chunk.len() < batch {
                break;
            }
            let b = self.batcher.batch(samples, chunk, (dtype, &device))?;
            let loss = batch_loss(model.as_dyn(), &b, objective)?;
            let value = loss.to_dtype(DType::F64)?.to_scalar::<f64>()?;
            if !value.is_finite() {
                return Err(Error::NonFiniteLoss {
                    epoch: self.epochs,
                    step: self.steps + 1,
                });
            }
            if self.steps == 0 {
                check_parameters(model, &loss)?;
            }
            let grads = loss.backward()?;
            self.opt.step_at(&grads, self.epochs - 1, self.steps)?;
            self.steps += 1;
            sum += value;
            count += 1;
        }
        Ok(sum / count.max(1) as f64)
    }
}

/// Refuses a loss that depends on a trainable variable the optimiser does not know: a prior
/// that created a `Var` of its own instead of registering it through its `ParamStore` would
/// otherwise never be updated, silently.
pub fn check_parameters(model: &Model, loss: &Tensor) -> Result<()> {
    let known: std::collections::HashSet<_> = model
        .params()
        .vars()
        .map(|(_, v)| v.as_tensor().id())
        .collect();
    if let Some(stray) = loss
        .sorted_nodes()
        .into_iter()
        .find(|t| t.is_variable() && !known.contains(&t.id()))
    {
        let hint = match model.as_delan() {
            Some(d) => format!(" (prior '{}')", d.prior().name()),
            None => String::new(),
        };
        return Err(Error::StrayParameter {
            shape: stray.dims().to_vec(),
            dtype: format!("{:?}", stray.dtype()).to_lowercase(),
            hint,
        });
    }
    Ok(())
}

/// Trains `model` in place on `train`; `validation` enables early stopping when configured
/// and is reported at the end. `on_epoch` sees every epoch (for progress bars).
///
/// A non-finite loss stops training with [`Error::NonFiniteLoss`] naming the epoch.
pub fn train(
    model: &Model,
    train: &Samples,
    validation: Option<&Samples>,
    cfg: &TrainConfig,
    on_epoch: &mut dyn FnMut(&EpochInfo),
) -> Result<TrainReport> {
    train_until(model, train, validation, cfg, &mut |e| {
        on_epoch(e);
        true
    })
}

/// [`train`] whose `on_epoch` may stop it: returning false ends training after that epoch,
/// as early stopping would (the best validated weights are restored where there are some),
/// so a caller (a sweep's scheduler, Ctrl-C) stops a run and still gets its model.
pub fn train_until(
    model: &Model,
    train: &Samples,
    validation: Option<&Samples>,
    cfg: &TrainConfig,
    on_epoch: &mut dyn FnMut(&EpochInfo) -> bool,
) -> Result<TrainReport> {
    cfg.validate()?;
    train.validate()?;
    if let Some(v) = validation {
        v.validate()?;
    }
    if cfg.early_stopping.is_some() && validation.is_none() {
        return config_err("early stopping needs a validation set");
    }
    let mut trainer = Trainer::new(model, cfg)?;
    let objective = trainer.objective(model, train)?;
    let params = model.params();
    let mut report = TrainReport {
        // Capped: an epoch count is the user's (1e15 would ask for 8e15 bytes up front).
        loss_history: Vec::with_capacity(cfg.epochs.min(1 << 16)),
        validation_history: Vec::new(),
        epochs: 0,
        steps: 0,
        best_epoch: 0,
        train_seconds: 0.0,
        samples_per_second: 0.0,
        tau_variance: train.tau_variance(),
        validation: None,
    };
    let mut best: Option<(f64, std::collections::BTreeMap<String, Tensor>)> = None;
    let mut since_best = 0;
    let start = Instant::now();
    for epoch in 1..=cfg.epochs {
        let epoch_loss = trainer.epoch(model, train, &objective)?;
        report.steps = trainer.steps;
        report.loss_history.push(epoch_loss);
        report.epochs = epoch;
        report.best_epoch = epoch;
        let mut validation_mse = None;
        if let (Some(es), Some(val)) = (cfg.early_stopping, validation) {
            if epoch % es.every == 0 || epoch == cfg.epochs {
                let m = if cfg.fit == Fit::Forward {
                    evaluate_forward(model.as_dyn(), val)?.acceleration_mse
                } else {
                    evaluate(model.as_dyn(), val)?.torque_mse
                };
                validation_mse = Some(m);
                report.validation_history.push((epoch, m));
                if best.as_ref().is_none_or(|(b, _)| m < *b) {
                    best = Some((m, params.snapshot()?));
                    since_best = 0;
                } else {
                    since_best += 1;
                }
            }
        }
        let go_on = on_epoch(&EpochInfo {
            epoch,
            epochs: cfg.epochs,
            loss: epoch_loss,
            validation_mse,
        });
        if !go_on
            || cfg
                .early_stopping
                .is_some_and(|es| since_best >= es.patience)
        {
            break;
        }
    }
    report.train_seconds = start.elapsed().as_secs_f64();
    report.samples_per_second =
        (train.len() * report.epochs) as f64 / report.train_seconds.max(f64::MIN_POSITIVE);
    if let Some((_, weights)) = best {
        params.load(&weights).map_err(Error::Config)?;
        report.best_epoch = report
            .validation_history
            .iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(report.epochs, |e| e.0);
    }
    if !params.all_finite()? {
        return Err(Error::NonFiniteLoss {
            epoch: report.epochs,
            step: report.steps,
        });
    }
    // A forward-only model (a forward FF-NN) has no torque metrics to report.
    if let Some(val) = validation.filter(|_| model.has_inverse()) {
        report.validation = Some(evaluate(model.as_dyn(), val)?);
    }
    Ok(report)
}
