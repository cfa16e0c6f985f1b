//! Adam and its variants over named variables (candle-nn has AdamW only, with a non-zero
//! default decay, and no AMSGrad).
use crate::error::{config_err, Error, Result};
use crate::params::{ParamOptions, Params};
use crate::prior::{ParamStage, Stage};
use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use serde::{Deserialize, Serialize};
use std::str::FromStr;

/// Which update rule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    /// Adam with coupled L2 decay: g <- g + lambda theta (thesis eq. 3.10, torch `Adam`).
    Adam,
    /// Adam with coupled L2 decay and AMSGrad's running max of v (the public PyTorch code).
    Amsgrad,
    /// Adam with decoupled decay: theta <- theta (1 - lr lambda) (the public JAX code).
    Adamw,
}

impl FromStr for OptimizerKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "adam" => Ok(Self::Adam),
            "amsgrad" => Ok(Self::Amsgrad),
            "adamw" => Ok(Self::Adamw),
            other => config_err(format!(
                "unknown optimizer '{other}' (adam, amsgrad, adamw)"
            )),
        }
    }
}

struct Slot {
    name: String,
    var: Var,
    m: Tensor,
    v: Tensor,
    v_max: Option<Tensor>,
    options: ParamOptions,
    /// Trains from this stage on, and until the other one (staged training).
    from: Option<Stage>,
    until: Option<Stage>,
    /// Updates applied to this parameter (its own bias-correction clock, so a parameter
    /// that joins late starts with unbiased moments).
    t: i32,
}

impl Slot {
    /// Inside its training window after `epochs` epochs and `steps` steps.
    fn active(&self, epochs: usize, steps: usize) -> bool {
        self.from.is_none_or(|f| f.reached(epochs, steps))
            && self.until.is_none_or(|u| !u.reached(epochs, steps))
    }
}

/// Adam state for every parameter, in name order.
pub struct Optimizer {
    kind: OptimizerKind,
    lr: f64,
    weight_decay: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    slots: Vec<Slot>,
}

impl Optimizer {
    /// betas (0.9, 0.999), eps 1e-8, as torch and optax.
    pub fn new(params: &Params, kind: OptimizerKind, lr: f64, weight_decay: f64) -> Result<Self> {
        Self::with_stages(params, kind, lr, weight_decay, &[])
    }

    /// An optimiser that leaves the parameters of each stage's prefix untouched until the
    /// stage is reached ([`Optimizer::step_at`]).
    pub fn with_stages(
        params: &Params,
        kind: OptimizerKind,
        lr: f64,
        weight_decay: f64,
        stages: &[ParamStage],
    ) -> Result<Self> {
        if !(lr.is_finite() && lr > 0.0) {
            return config_err(format!("learning rate must be positive, got {lr}"));
        }
        if !(weight_decay.is_finite() && weight_decay >= 0.0) {
            return config_err(format!("weight decay must be >= 0, got {weight_decay}"));
        }
        let stage = |name: &str| stages.iter().find(|s| name.starts_with(&s.prefix));
        let slots = params
            .vars()
            .map(|(name, var)| {
                let z = var.as_tensor().zeros_like()?;
                Ok(Slot {
                    name: name.to_string(),
                    var: var.clone(),
                    m: z.clone(),
                    v: z.clone(),
                    v_max: (kind == OptimizerKind::Amsgrad).then(|| z.clone()),
                    options: params.options(name),
                    from: stage(name).map(|s| s.from),
                    until: stage(name).and_then(|s| s.until),
                    t: 0,
                })
            })
            .collect::<Result<Vec<Slot>>>()?;
        for st in stages {
            if !slots.iter().any(|s| s.name.starts_with(&st.prefix)) {
                return config_err(format!(
                    "training stage for '{}*' matches no parameter",
                    st.prefix
                ));
            }
        }
        Ok(Self {
            kind,
            lr,
            weight_decay,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            slots,
        })
    }

    /// One update of every parameter from `grads` (stages ignored).
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step_at(grads, usize::MAX, usize::MAX)
    }

    /// Whether the parameter `name` trains after `epochs` epochs and `steps` steps.
    pub fn is_active(&self, name: &str, epochs: usize, steps: usize) -> bool {
        self.slots
            .iter()
            .find(|s| s.name == name)
            .is_some_and(|s| s.active(epochs, steps))
    }

    /// One update from `grads` after `epochs` finished epochs and `steps` steps: the
    /// parameters of a stage not yet reached are left as they are. Every updated parameter
    /// must have a gradient (candle leaves missing ones silently absent, which would freeze
    /// a layer without a word).
    pub fn step_at(&mut self, grads: &GradStore, epochs: usize, steps: usize) -> Result<()> {
        for s in &mut self.slots {
            if !s.active(epochs, steps) {
                continue;
            }
            s.t += 1;
            let bc1 = 1.0 - self.beta1.powi(s.t);
            let bc2 = 1.0 - self.beta2.powi(s.t);
            let lr = self.lr * s.options.lr_scale;
            let step_size = lr / bc1;
            let decay = if s.options.decay {
                self.weight_decay
            } else {
                0.0
            };
            // Detached: the update must not become part of any autograd graph, or the
            // moments would chain every step's graph to the next (unbounded memory).
            let theta = s.var.as_tensor().detach();
            let mut g = grads
                .get(s.var.as_tensor())
                .ok_or_else(|| Error::MissingGradient(s.name.clone()))?
                .detach();
            let coupled = matches!(self.kind, OptimizerKind::Adam | OptimizerKind::Amsgrad);
            if coupled && decay != 0.0 {
                g = (g + theta.affine(decay, 0.0)?)?;
            }
            s.m = ((&s.m * self.beta1)? + (&g * (1.0 - self.beta1))?)?;
            s.v = ((&s.v * self.beta2)? + (g.sqr()? * (1.0 - self.beta2))?)?;
            let v_hat = match &mut s.v_max {
                Some(vm) => {
                    *vm = vm.maximum(&s.v)?;
                    vm.clone()
                }
                None => s.v.clone(),
            };
            let denom = ((v_hat / bc2)?.sqrt()? + self.eps)?;
            let mut next = theta.clone();
            if self.kind == OptimizerKind::Adamw && decay != 0.0 {
                next = (next * (1.0 - lr * decay))?;
            }
            next = (next - ((&s.m / denom)? * step_size)?)?;
            s.var.set(&next)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::DType;

    /// With coupled decay the parameter enters the moments; unless detached, each step's
    /// moments would hold the previous step's graph alive.
    #[test]
    fn optimiser_state_holds_no_autograd_graph() {
        for kind in [
            OptimizerKind::Adam,
            OptimizerKind::Amsgrad,
            OptimizerKind::Adamw,
        ] {
            let mut params = Params::new(DType::F64).unwrap();
            let w = params.add("w", vec![0.5, -1.0, 2.0], &[3]).unwrap();
            let mut opt = Optimizer::new(&params, kind, 1e-2, 1e-3).unwrap();
            for _ in 0..3 {
                let loss = w.sqr().unwrap().sum_all().unwrap();
                opt.step(&loss.backward().unwrap()).unwrap();
            }
            for s in &opt.slots {
                assert!(
                    !s.m.track_op() && !s.v.track_op(),
                    "{kind:?} moments track ops"
                );
                assert!(s.v_max.as_ref().is_none_or(|v| !v.track_op()));
            }
            let v: Vec<f64> = w.to_vec1().unwrap();
            assert!(
                v[0].abs() < 0.5 && v[2].abs() < 2.0,
                "{kind:?} did not descend: {v:?}"
            );
        }
    }
}
