//! Adam and its variants over named variables (candle-nn has AdamW only, with a non-zero
//! default decay, and no AMSGrad).
use crate::cpu::denormals::{flush_subnormal, to_f32_flushed};
use crate::error::{config_err, invalid, Error, Result};
use crate::nn::params::{ParamOptions, Params};
use crate::prior::{ParamStage, Stage};
use candle_core::backend::BackendStorage;
use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, Device, InplaceOp2, Layout, Var};
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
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
            other => Err(Error::UnknownName {
                what: "optimizer",
                name: other.to_string(),
                known: "adam, amsgrad, adamw".into(),
            }),
        }
    }
}

impl std::fmt::Display for OptimizerKind {
    /// The name it is parsed from.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Adam => "adam",
            Self::Amsgrad => "amsgrad",
            Self::Adamw => "adamw",
        })
    }
}

struct Slot {
    name: String,
    var: Var,
    /// Where the parameter's moments start in the optimiser's flat buffers.
    offset: usize,
    len: usize,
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

/// Adam state for every parameter, in name order: the moments of all parameters in flat
/// f64 buffers, so that one update is one pass over each parameter instead of a dozen
/// candle ops (each allocating) per parameter.
pub struct Optimizer {
    kind: OptimizerKind,
    lr: f64,
    weight_decay: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    slots: Vec<Slot>,
    m: Vec<f64>,
    v: Vec<f64>,
    /// AMSGrad's running max of v; empty for the other kinds.
    v_max: Vec<f64>,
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
            return invalid("lr", lr, "the learning rate must be positive and finite");
        }
        if !(weight_decay.is_finite() && weight_decay >= 0.0) {
            return invalid("weight_decay", weight_decay, "must be >= 0 and finite");
        }
        let stage = |name: &str| stages.iter().find(|s| name.starts_with(&s.prefix));
        let mut offset = 0;
        let slots = params
            .vars()
            .map(|(name, var)| {
                let len = var.as_tensor().elem_count();
                let slot = Slot {
                    name: name.to_string(),
                    var: var.clone(),
                    offset,
                    len,
                    options: params.options(name),
                    from: stage(name).map(|s| s.from),
                    until: stage(name).and_then(|s| s.until),
                    t: 0,
                };
                offset += len;
                slot
            })
            .collect::<Vec<Slot>>();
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
            m: vec![0.0; offset],
            v: vec![0.0; offset],
            v_max: if kind == OptimizerKind::Amsgrad {
                vec![0.0; offset]
            } else {
                Vec::new()
            },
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
        let coupled = matches!(self.kind, OptimizerKind::Adam | OptimizerKind::Amsgrad);
        for s in &mut self.slots {
            if !s.active(epochs, steps) {
                continue;
            }
            let grad = grads
                .get(s.var.as_tensor())
                .ok_or_else(|| Error::MissingGradient(s.name.clone()))?;
            s.t += 1;
            let lr = self.lr * s.options.lr_scale;
            let decay = if s.options.decay {
                self.weight_decay
            } else {
                0.0
            };
            let range = s.offset..s.offset + s.len;
            let update = AdamUpdate {
                rule: AdamRule {
                    beta1: self.beta1,
                    beta2: self.beta2,
                    eps: self.eps,
                    bc2: 1.0 - self.beta2.powi(s.t),
                    step_size: lr / (1.0 - self.beta1.powi(s.t)),
                    coupled_decay: if coupled { decay } else { 0.0 },
                    shrink: if self.kind == OptimizerKind::Adamw {
                        1.0 - lr * decay
                    } else {
                        1.0
                    },
                },
                state: RefCell::new(Moments {
                    m: &mut self.m[range.clone()],
                    v: &mut self.v[range.clone()],
                    v_max: if self.v_max.is_empty() {
                        None
                    } else {
                        Some(&mut self.v_max[range])
                    },
                }),
            };
            // In place on the variable's storage (as Var::set, which copies): the update is
            // no part of any autograd graph.
            let grad = if grad.layout().is_contiguous() {
                grad.clone()
            } else {
                grad.contiguous()?
            };
            let theta = s.var.as_tensor();
            if theta.device().is_cpu() {
                theta.inplace_op2(&grad, &update)?;
            } else {
                // No device kernel for the update (crate::device): on a host copy, then
                // back, one round trip per parameter and step.
                let host = theta.to_device(&Device::Cpu)?;
                host.inplace_op2(&grad.to_device(&Device::Cpu)?, &update)?;
                s.var.set(&host.to_device(theta.device())?)?;
            }
        }
        Ok(())
    }
}

/// The scalars of one parameter's Adam update:
/// g <- g + lambda_c theta; m <- b1 m + (1 - b1) g; v <- b2 v + (1 - b2) g^2;
/// v_hat = v (or its running max, AMSGrad); theta <- s theta - step m / (sqrt(v_hat / bc2) + eps)
/// with s = 1 - lr lambda for decoupled decay (AdamW), step = lr / bc1.
#[derive(Clone, Copy)]
struct AdamRule {
    beta1: f64,
    beta2: f64,
    eps: f64,
    bc2: f64,
    step_size: f64,
    coupled_decay: f64,
    shrink: f64,
}

impl AdamRule {
    #[inline(always)]
    fn apply(&self, theta: f64, g: f64, m: &mut f64, v: &mut f64, v_max: Option<&mut f64>) -> f64 {
        let g = g + self.coupled_decay * theta;
        *m = self.beta1 * *m + (1.0 - self.beta1) * g;
        *v = self.beta2 * *v + (1.0 - self.beta2) * (g * g);
        let v_hat = match v_max {
            Some(vm) => {
                *vm = vm.max(*v);
                *vm
            }
            None => *v,
        };
        let denom = (v_hat / self.bc2).sqrt() + self.eps;
        let theta = self.shrink * theta - self.step_size * (*m / denom);
        // A unit that stopped receiving gradient (a dead ReLU) decays geometrically under
        // the weight decay, and so do its moments: they pass through the subnormal range,
        // where every multiply costs the CPU a microcode assist (a 2-dof training step ran
        // 13x slower once a quarter of the trunk's weights were subnormal). Their limit is
        // zero, so they go there at once.
        *m = flush_subnormal(*m);
        *v = flush_subnormal(*v);
        theta
    }
}

struct Moments<'a> {
    m: &'a mut [f64],
    v: &'a mut [f64],
    v_max: Option<&'a mut [f64]>,
}

/// One parameter's update as an in-place op on its storage, reading its gradient.
struct AdamUpdate<'a> {
    rule: AdamRule,
    state: RefCell<Moments<'a>>,
}

impl AdamUpdate<'_> {
    fn run<T: Copy>(
        &self,
        theta: &mut [T],
        grad: &[T],
        to: impl Fn(T) -> f64,
        from: impl Fn(f64) -> T,
    ) -> candle_core::Result<()> {
        let mut st = self.state.borrow_mut();
        let Moments { m, v, v_max } = &mut *st;
        if theta.len() != m.len() || grad.len() != m.len() {
            candle_core::bail!(
                "adam update: parameter of {} values, gradient of {}, state of {}",
                theta.len(),
                grad.len(),
                m.len()
            );
        }
        let rule = self.rule;
        match v_max {
            Some(vm) => {
                for i in 0..theta.len() {
                    let t = rule.apply(
                        to(theta[i]),
                        to(grad[i]),
                        &mut m[i],
                        &mut v[i],
                        Some(&mut vm[i]),
                    );
                    theta[i] = from(t);
                }
            }
            None => {
                for (((th, &g), mi), vi) in theta
                    .iter_mut()
                    .zip(grad)
                    .zip(m.iter_mut())
                    .zip(v.iter_mut())
                {
                    *th = from(rule.apply(to(*th), to(g), mi, vi, None));
                }
            }
        }
        Ok(())
    }
}

impl InplaceOp2 for AdamUpdate<'_> {
    fn name(&self) -> &'static str {
        "adam-update"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<()> {
        let (Some((a0, a1)), Some((b0, b1))) = (l1.contiguous_offsets(), l2.contiguous_offsets())
        else {
            candle_core::bail!("adam update: non-contiguous parameter or gradient");
        };
        match (s1, s2) {
            (CpuStorage::F32(th), CpuStorage::F32(g)) => {
                self.run(&mut th[a0..a1], &g[b0..b1], f64::from, to_f32_flushed)
            }
            (CpuStorage::F64(th), CpuStorage::F64(g)) => {
                self.run(&mut th[a0..a1], &g[b0..b1], |x| x, flush_subnormal)
            }
            (a, b) => candle_core::bail!(
                "adam update: parameter {:?} with gradient {:?} (f32 or f64 only)",
                a.dtype(),
                b.dtype()
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::DType;

    /// Adam, AMSGrad and AdamW written out per scalar (the update rules of torch's `Adam`
    /// with `weight_decay`, `amsgrad=True`, and optax's `adamw`), the reference of the
    /// fused update.
    fn reference(
        kind: OptimizerKind,
        lr: f64,
        decay: f64,
        theta: &mut [f64],
        grad: impl Fn(f64) -> f64,
        steps: usize,
    ) {
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
        for x in theta.iter_mut() {
            let (mut m, mut v, mut vm) = (0.0, 0.0, 0.0f64);
            for t in 1..=steps as i32 {
                let mut g = grad(*x);
                if kind != OptimizerKind::Adamw {
                    g += decay * *x;
                }
                m = b1 * m + (1.0 - b1) * g;
                v = b2 * v + (1.0 - b2) * g * g;
                vm = vm.max(v);
                let vh = if kind == OptimizerKind::Amsgrad {
                    vm
                } else {
                    v
                };
                let m_hat = m / (1.0 - b1.powi(t));
                let v_hat = vh / (1.0 - b2.powi(t));
                if kind == OptimizerKind::Adamw {
                    *x -= lr * decay * *x;
                }
                *x -= lr * m_hat / (v_hat.sqrt() + eps);
            }
        }
    }

    /// The fused update equals the written-out rules, per parameter with its own decay
    /// switch and learning-rate scale, in f64 and f32; a staged parameter is untouched
    /// before its stage and starts its own bias-correction clock when it joins.
    #[test]
    fn fused_update_matches_the_scalar_rules() {
        for dtype in [DType::F64, DType::F32] {
            for kind in [
                OptimizerKind::Adam,
                OptimizerKind::Amsgrad,
                OptimizerKind::Adamw,
            ] {
                let (lr, decay) = (3e-2, 0.2);
                let w0 = vec![0.5, -1.0, 2.0];
                let f0 = vec![0.3, -0.8];
                let late0 = vec![1.5];
                let mut params = Params::new(dtype).unwrap();
                let w = params.add("a.w", w0.clone(), &[3]).unwrap();
                let f = params
                    .add_with(
                        "b.f",
                        f0.clone(),
                        &[2],
                        ParamOptions {
                            decay: false,
                            lr_scale: 0.5,
                        },
                    )
                    .unwrap();
                let late = params.add("c.late", late0.clone(), &[1]).unwrap();
                let stages = [ParamStage {
                    prefix: "c.".into(),
                    from: Stage::Steps(2),
                    until: None,
                }];
                let mut opt = Optimizer::with_stages(&params, kind, lr, decay, &stages).unwrap();
                let steps = 6;
                for step in 0..steps {
                    // d/dx: 2 w, 3 f^2 (a gradient that changes sign and size), 4 late^3.
                    let loss = (w.sqr().unwrap().sum_all().unwrap()
                        + f.powf(3.0).unwrap().sum_all().unwrap()
                        + late.powf(4.0).unwrap().sum_all().unwrap())
                    .unwrap();
                    opt.step_at(&loss.backward().unwrap(), 0, step).unwrap();
                }
                let mut w_ref = w0.clone();
                reference(kind, lr, decay, &mut w_ref, |x| 2.0 * x, steps);
                let mut f_ref = f0.clone();
                reference(kind, lr * 0.5, 0.0, &mut f_ref, |x| 3.0 * x * x, steps);
                let mut late_ref = late0.clone();
                reference(
                    kind,
                    lr,
                    decay,
                    &mut late_ref,
                    |x| 4.0 * x.powi(3),
                    steps - 2,
                );
                let tol = if dtype == DType::F64 { 1e-13 } else { 2e-6 };
                for (t, want) in [(&w, w_ref), (&f, f_ref), (&late, late_ref)] {
                    let got: Vec<f64> = t.to_dtype(DType::F64).unwrap().to_vec1().unwrap();
                    for (g, r) in got.iter().zip(&want) {
                        assert!(
                            (g - r).abs() <= tol * r.abs().max(1.0),
                            "{kind:?} {dtype:?}: {got:?} vs {want:?}"
                        );
                    }
                }
            }
        }
    }

    /// A weight that decays with no gradient goes from the smallest normal numbers to
    /// exactly zero, never through the subnormal range (f32 and f64), and so do the
    /// moments of Adam.
    #[test]
    fn decayed_weights_and_moments_flush_to_zero_instead_of_going_subnormal() {
        for (dtype, start, tiny) in [
            (DType::F32, 1e-37, f64::from(f32::MIN_POSITIVE)),
            (DType::F64, 1e-307, f64::MIN_POSITIVE),
        ] {
            let mut params = Params::new(dtype).unwrap();
            let w = params.add("w", vec![start, 1.0], &[2]).unwrap();
            // AdamW at lr 1, decay 0.5: the gradient is zero, so each step halves w.
            let mut opt = Optimizer::new(&params, OptimizerKind::Adamw, 1.0, 0.5).unwrap();
            let mut seen = Vec::new();
            for _ in 0..6 {
                let loss = (w.zeros_like().unwrap() * &w).unwrap().sum_all().unwrap();
                opt.step(&loss.backward().unwrap()).unwrap();
                let x: Vec<f64> = w.to_dtype(DType::F64).unwrap().to_vec1().unwrap();
                seen.push(x[0]);
            }
            assert!(seen[0] > tiny && seen[0] < start, "{dtype:?}: {seen:?}");
            assert!(
                seen.iter().all(|&x| x == 0.0 || x.abs() >= tiny),
                "{dtype:?}: a subnormal weight in {seen:?}"
            );
            assert_eq!(*seen.last().unwrap(), 0.0, "{dtype:?}: {seen:?}");
        }
        let rule = AdamRule {
            beta1: 0.5,
            beta2: 0.5,
            eps: 1e-8,
            bc2: 1.0,
            step_size: 1.0,
            coupled_decay: 0.0,
            shrink: 1.0,
        };
        let (mut m, mut v) = (3e-308, 3e-308);
        rule.apply(1.0, 0.0, &mut m, &mut v, None);
        assert_eq!(
            (m, v),
            (0.0, 0.0),
            "halved below 2.2e-308, the moments are zero"
        );
        let (mut m, mut v) = (3e-300, 3e-300);
        rule.apply(1.0, 0.0, &mut m, &mut v, None);
        assert_eq!((m, v), (1.5e-300, 1.5e-300));
    }

    #[test]
    fn a_missing_gradient_is_an_error_naming_the_parameter() {
        let mut params = Params::new(DType::F64).unwrap();
        let w = params.add("w", vec![0.5], &[1]).unwrap();
        params.add("unused", vec![1.0], &[1]).unwrap();
        let mut opt = Optimizer::new(&params, OptimizerKind::Adam, 1e-2, 0.0).unwrap();
        let loss = w.sqr().unwrap().sum_all().unwrap();
        let err = opt.step(&loss.backward().unwrap()).unwrap_err();
        assert!(err.to_string().contains("unused"), "{err}");
    }
}
