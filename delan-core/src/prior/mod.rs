//! Physics priors: how the networks' outputs become torques.
//!
//! A prior is the single source of a model's physics on every path (training, evaluation,
//! checkpoints, the real-time predictor, the online learner). It
//!
//! - declares the **heads** it reads off the shared Lagrangian trunk over features of q
//!   ([`HeadSpec`]; each head's value comes with its Jacobian d/dq, [`Jet`]),
//! - may declare **networks** on other inputs ([`NetworkSpec`]: (q, qd) with second
//!   derivatives for a black-box Lagrangian, (q, qd, qdd) for a residual),
//! - may **register parameters** of its own in the model's parameter store
//!   ([`Prior::register`]; friction coefficients), which the optimiser, weight decay,
//!   checkpoints and gradient checks then see like any weight,
//! - turns all of that plus (q, qd, qdd) into the torque and its decomposition
//!   ([`Forces`]):
//!
//! ```text
//! tau = H(q) qdd + c(q, qd) + g(q) + tau_nc(q, qd, qdd)
//! ```
//!
//! where tau_nc, the non-conservative term (friction, a sensor offset, a learned residual),
//! is absent for a conservative prior, and
//! - may supply a **compiled scalar path** for the real-time predictor
//!   ([`Prior::compile`], [`ScalarPrior`]).
//!
//! Priors are found by name in a [`Registry`] with a serialisable configuration
//! ([`PriorConfig`]); the shipped ones are [`thesis`], [`energy`], [`friction`],
//! [`residual`], [`blackbox`], [`hamiltonian`] and [`blackbox_hamiltonian`]. The shared
//! building blocks of the mass-matrix priors (L and H from l_d, l_o; H qdd; c from dL/dq; g
//! from V) are in [`mass`]. [`check()`] is
//! the conformance kit the shipped priors' tests call, and yours can: finite-difference,
//! save / reload and compiled-path checks in one function ([`check`](mod@check)).
//!
//! **Writing a prior of your own.** The template with learned positive parameters
//! ([`positive`]: softplus and its inverse, on tensors and on host values), a compiled
//! real-time path and [`Prior::report`] is [`friction`]; a wrapper over another prior's
//! heads is `examples/custom_prior.rs` (Rayleigh damping), and a crate of its own with its
//! own `delan` binary is `examples/my-prior/` (an armature prior, a model kind and a robot).
pub mod blackbox;
pub mod blackbox_hamiltonian;
pub mod check;
pub mod energy;
pub mod friction;
pub mod hamiltonian;
pub mod mass;
pub mod positive;
pub mod registry;
pub mod residual;
pub mod scalar;
pub mod thesis;

use crate::error::{Error, Result};
use crate::nn::activation::Activation;
use crate::nn::features::Features;
use crate::nn::layer::{Jet, Jet2, LayerInit};
use crate::nn::params::{Initializer, ParamOptions, Params};
use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};
use std::fmt::Debug;

pub use blackbox::BlackboxPrior;
pub use blackbox_hamiltonian::BlackboxHamiltonianPrior;
pub use check::{check, Check, CheckOptions, CheckReport};
pub use energy::EnergyPrior;
pub use friction::FrictionPrior;
pub use hamiltonian::HamiltonianPrior;
pub use mass::{lower_indices, MassMatrixConfig};
pub use registry::{PriorEntry, Registry};
pub use residual::ResidualPrior;
pub use scalar::{HeadView, ImplicitStep, NetView, ScalarForces, ScalarInput, ScalarPrior};
pub use thesis::ThesisPrior;

/// One output head of the trunk: a Lagrangian layer of `size` outputs.
#[derive(Clone, Debug)]
pub struct HeadSpec {
    /// Parameter name prefix (`head.<name>`).
    pub name: &'static str,
    pub size: usize,
    pub activation: Activation,
    /// Constant added before the activation.
    pub shift: f64,
    pub init: LayerInit,
    /// Read a trunk of its own (same sizes) instead of the shared one.
    pub own_trunk: bool,
}

/// What a [`NetworkSpec`] network reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NetworkInput {
    /// x = [features(q), qd].
    QQd,
    /// x = [features(q), qd, qdd].
    QQdQdd,
}

/// The hidden sizes a prior's settings give its own network, within the bounds table's
/// network bounds ([`crate::bounds::MAX_WIDTH`], [`crate::bounds::MAX_DEPTH`]): checked
/// when the settings are read, so a hostile size is an error naming the prior, before any
/// parameter is allocated.
pub fn check_network_sizes(
    prior: &str,
    width: Option<usize>,
    depth: Option<usize>,
) -> crate::Result<()> {
    use crate::bounds::{check_count, MAX_DEPTH, MAX_WIDTH};
    for (field, v, max) in [("width", width, MAX_WIDTH), ("depth", depth, MAX_DEPTH)] {
        if let Some(v) = v {
            check_count(field, v, 1, max, "the bounds of a network's layers").map_err(|e| {
                crate::Error::PriorConfig {
                    prior: prior.into(),
                    reason: e.to_string(),
                }
            })?;
        }
    }
    Ok(())
}

/// A network of the prior's own on inputs other than q alone: an MLP
/// y = W_o g(... g(W_1 x + b_1) ...) + b_o with parameters `net.<name>.*`.
#[derive(Clone, Debug)]
pub struct NetworkSpec {
    /// Parameter name prefix (`net.<name>`).
    pub name: &'static str,
    pub input: NetworkInput,
    /// Transform of the q part of the input; `None`: the model's trunk features.
    pub features: Option<Features>,
    pub outputs: usize,
    /// Hidden sizes and activation; `None`: the model's.
    pub width: Option<usize>,
    pub depth: Option<usize>,
    pub activation: Option<Activation>,
    /// Initialisation of the output layer (gain 0: the network starts as exactly zero).
    pub output_init: LayerInit,
    /// Carry the Jacobian with respect to (q, qd) and the Hessian rows of the qd directions
    /// through the forward pass ([`Jet2`]); needs [`NetworkInput::QQd`].
    pub second_order: bool,
    /// With `second_order`: in [`Prior::forces`] carry, instead of all 2n Hessian columns,
    /// only the two along the directions (0, qdd) and (qd, 0): the Hessian-vector products
    /// of the Euler-Lagrange equation, `hess[i, 0] = (d2y/dqd dqd qdd)_i` and
    /// `hess[i, 1] = (d2y/dqd dq qd)_i` (directions 2n and 2n + 1 of the jet, after q and
    /// qd). For n dof that is 3 + 4n blocks through every layer instead of 1 + 2n + 2n^2.
    /// The other model calls (mass matrix, forward dynamics) still get all columns.
    pub forces_hvp: bool,
}

/// A network's output as the prior receives it.
#[derive(Clone, Debug)]
pub enum NetworkOutput {
    /// y, (batch, outputs).
    Value(Tensor),
    /// y with d/dx and the Hessian rows of the qd directions ([`NetworkSpec::second_order`]).
    Jet2(Jet2),
}

impl NetworkOutput {
    /// y, (batch, outputs).
    pub fn value(&self) -> &Tensor {
        match self {
            NetworkOutput::Value(v) => v,
            NetworkOutput::Jet2(j) => &j.value,
        }
    }

    /// The second-order jet; an error for a network declared without `second_order`.
    pub fn jet2(&self) -> Result<&Jet2> {
        match self {
            NetworkOutput::Jet2(j) => Ok(j),
            NetworkOutput::Value(_) => Err(Error::Config(
                "network output has no derivatives (declare it second_order)".into(),
            )),
        }
    }
}

/// A prior's own second-order networks evaluated at an input of the prior's choosing: the
/// model hands this to [`Prior::forces`] (as [`PriorInput::network_at`]) so that a prior
/// whose network reads a quantity solved for from the state (a black-box Hamiltonian's
/// momentum p, from qd = dH/dp(q, p)) can evaluate it there.
pub trait NetworkAt: Debug + Sync {
    /// The jet of network `network` ([`NetworkSpec::second_order`], [`NetworkInput::QQd`])
    /// at x = [features(q), v] instead of [features(q), qd]: y, dy/d(q, v) and the Hessian
    /// rows of the v directions in all 2n columns, d2y / dv_i d(q, v)_k, differentiable in
    /// the weights and in q and v.
    fn jet2_at(&self, network: usize, q: &Tensor, v: &Tensor) -> Result<Jet2>;
}

/// Everything a prior computes from: the state, the head jets (in [`Prior::heads`] order)
/// and the network outputs (in [`Prior::networks`] order). All tensors are (batch, n_dof)
/// unless stated otherwise.
#[derive(Clone, Copy, Debug)]
pub struct PriorInput<'a> {
    pub q: &'a Tensor,
    pub qd: &'a Tensor,
    pub qdd: &'a Tensor,
    pub heads: &'a [Jet],
    pub networks: &'a [NetworkOutput],
    /// The prior's networks at other inputs ([`NetworkAt`]); `None` where the caller has
    /// no model to evaluate (a prior that needs it says so in its error).
    pub network_at: Option<&'a dyn NetworkAt>,
}

impl<'a> PriorInput<'a> {
    /// The same state with the first `heads` heads and `networks` networks: what a wrapped
    /// base prior that declared those receives.
    pub fn prefix(&self, heads: usize, networks: usize) -> PriorInput<'a> {
        PriorInput {
            heads: &self.heads[..heads],
            networks: &self.networks[..networks],
            ..*self
        }
    }
}

/// Torque components, each (batch, n_dof): tau = inertial + coriolis + gravity +
/// sum of the non-conservative parts.
#[derive(Clone, Debug)]
pub struct Forces {
    /// H(q) qdd.
    pub inertial: Tensor,
    /// c(q, qd).
    pub coriolis: Tensor,
    /// g(q).
    pub gravity: Tensor,
    /// The named parts of tau_nc in [`Prior::non_conservative`] order; empty for a
    /// conservative prior.
    pub non_conservative: Vec<(&'static str, Tensor)>,
}

impl Forces {
    /// The rigid-body (conservative) torque H qdd + c + g.
    pub fn conservative(&self) -> Result<Tensor> {
        Ok(((&self.inertial + &self.coriolis)? + &self.gravity)?)
    }

    /// tau_nc, the sum of the non-conservative parts; `None` for a conservative prior.
    pub fn non_conservative_total(&self) -> Result<Option<Tensor>> {
        let mut parts = self.non_conservative.iter().map(|(_, t)| t);
        let Some(first) = parts.next() else {
            return Ok(None);
        };
        let mut total = first.clone();
        for p in parts {
            total = (total + p)?;
        }
        Ok(Some(total))
    }

    /// tau = H qdd + c + g + tau_nc.
    pub fn total(&self) -> Result<Tensor> {
        let t = self.conservative()?;
        Ok(match self.non_conservative_total()? {
            Some(nc) => (t + nc)?,
            None => t,
        })
    }
}

/// When a group of parameters starts training.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum Stage {
    /// From this many finished epochs on (0: from the start).
    Epochs(usize),
    /// From this many optimiser steps on.
    Steps(usize),
}

impl Stage {
    /// Whether the group trains in the step after `epochs` epochs and `steps` steps.
    pub fn reached(&self, epochs: usize, steps: usize) -> bool {
        match *self {
            Stage::Epochs(k) => epochs >= k,
            Stage::Steps(k) => steps >= k,
        }
    }
}

/// Staged training: the parameters whose names start with `prefix` train from `from` on
/// and, if `until` is given, stop (are frozen again) once `until` is reached; outside that
/// window they get no update, no decay and no optimiser moments. A parameter follows the
/// first stage whose prefix matches it (list the specific prefixes first; "" matches all).
#[derive(Clone, Debug, PartialEq)]
pub struct ParamStage {
    pub prefix: String,
    pub from: Stage,
    pub until: Option<Stage>,
}

/// A term a prior adds to the training loss: `weight` * mean_b sum_j w_j x_j^2 with the
/// loss's per-joint weights w (1, or 1 / var(tau_j) for the normalised loss), so the weight
/// is relative to the torque error whatever the units.
#[derive(Clone, Debug)]
pub struct Penalty {
    pub weight: f64,
    /// (batch, n_dof).
    pub x: Tensor,
}

/// The model's parameter store as a prior sees it while registering its own parameters:
/// names are scoped under `prior.` (and under the scope of a wrapping prior).
pub struct ParamStore<'a> {
    params: &'a mut Params,
    init: &'a mut Initializer,
    scope: String,
    n_dof: usize,
}

impl<'a> ParamStore<'a> {
    /// A store writing `prior.*` parameters into `params`.
    pub fn new(params: &'a mut Params, init: &'a mut Initializer, n_dof: usize) -> Self {
        Self {
            params,
            init,
            scope: "prior".into(),
            n_dof,
        }
    }

    /// Degrees of freedom of the model.
    pub fn n_dof(&self) -> usize {
        self.n_dof
    }

    /// Floating-point type of the parameters.
    pub fn dtype(&self) -> DType {
        self.params.dtype()
    }

    /// The initialiser the network weights are drawn from (for priors with random init).
    pub fn initializer(&mut self) -> &mut Initializer {
        self.init
    }

    /// The full name a parameter `name` gets: `<scope>.<name>`.
    pub fn full_name(&self, name: &str) -> String {
        format!("{}.{name}", self.scope)
    }

    /// Creates the trainable parameter `<scope>.<name>` from f64 values; the returned
    /// tensor shares its storage (read it in [`Prior::forces`]).
    pub fn add(&mut self, name: &str, values: Vec<f64>, shape: &[usize]) -> Result<Tensor> {
        self.add_with(name, values, shape, ParamOptions::default())
    }

    /// [`ParamStore::add`] with per-parameter optimiser options (no weight decay for
    /// physical coefficients, a learning-rate multiplier).
    pub fn add_with(
        &mut self,
        name: &str,
        values: Vec<f64>,
        shape: &[usize],
        options: ParamOptions,
    ) -> Result<Tensor> {
        let full = self.full_name(name);
        self.params.add_with(&full, values, shape, options)
    }

    /// A store for a wrapped prior: its parameters become `<scope>.<name>.*`.
    pub fn scoped(&mut self, name: &str) -> ParamStore<'_> {
        ParamStore {
            scope: format!("{}.{name}", self.scope),
            params: self.params,
            init: self.init,
            n_dof: self.n_dof,
        }
    }
}

/// Facts about a prior's model that the model code relies on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Properties {
    /// [`Prior::mass_matrix`] is positive definite by construction (if not, the evaluation
    /// reports its smallest eigenvalue).
    pub mass_matrix_pd: bool,
    /// [`Forces`]' inertial, Coriolis and gravity terms are the physical ones. If not (a
    /// black-box Lagrangian), the model's decomposition is the public code's three-evaluation
    /// definition instead (g = f(q,0,0), c = f(q,qd,0) - g, H qdd = f(q,0,qdd) - g).
    pub structural_decomposition: bool,
    /// tau = H(q, qd) qdd + (terms independent of qdd), so forward dynamics is one linear
    /// solve; false for a residual nu(q, qd, qdd).
    pub affine_in_qdd: bool,
    /// lambda added to H's diagonal in forward dynamics (for an H that is not positive
    /// definite by construction).
    pub forward_regularisation: f64,
}

impl Default for Properties {
    fn default() -> Self {
        Self {
            mass_matrix_pd: true,
            structural_decomposition: true,
            affine_in_qdd: true,
            forward_regularisation: 0.0,
        }
    }
}

/// A physics prior. Implement this (one file), add a [`PriorEntry`] to a [`Registry`], and
/// the prior trains, saves, loads, predicts in real time and runs online like the
/// built-ins. Its test is one call to the conformance kit, [`check()`].
pub trait Prior: Send + Sync + Debug {
    /// Short name, as in checkpoints and on the command line (the registry entry's name).
    fn name(&self) -> &str;

    /// The prior's settings as JSON; the registry entry's `build` rebuilds the prior from
    /// them (checkpoints store them).
    fn config(&self) -> serde_json::Value;

    /// The heads this prior reads off the trunk, in order; [`PriorInput::heads`] holds
    /// their jets likewise. A prior without heads gets no trunk.
    fn heads(&self, _n_dof: usize) -> Vec<HeadSpec> {
        Vec::new()
    }

    /// Networks of the prior's own on other inputs, in order.
    fn networks(&self, _n_dof: usize) -> Vec<NetworkSpec> {
        Vec::new()
    }

    /// Creates the prior's own trainable parameters (called once, after the networks are
    /// built). A variable that does not go through `store` is never optimised; the trainer
    /// refuses to run with one.
    fn register(&mut self, _store: &mut ParamStore<'_>) -> Result<()> {
        Ok(())
    }

    /// Staged training of parameter groups (default: everything trains from the start).
    fn stages(&self) -> Vec<ParamStage> {
        Vec::new()
    }

    /// A penalty added to the training loss, from the forces of the batch (default: none).
    fn penalty(&self, _forces: &Forces) -> Result<Option<Penalty>> {
        Ok(None)
    }

    /// Names of the non-conservative parts [`Forces::non_conservative`] holds, in order;
    /// empty for a conservative prior.
    fn non_conservative(&self) -> Vec<&'static str> {
        Vec::new()
    }

    /// tau and its decomposition.
    fn forces(&self, x: &PriorInput<'_>) -> Result<Forces>;

    /// The mass matrix H at the state, (batch, n_dof, n_dof) (for a black-box Lagrangian
    /// d2L/dqd2, which may depend on qd).
    fn mass_matrix(&self, x: &PriorInput<'_>) -> Result<Tensor>;

    /// H^-1 at the state, (batch, n_dof, n_dof), for a prior that parametrises the inverse
    /// mass matrix itself (a Hamiltonian prior, H(q, p) = 1/2 p^T M^-1(q) p + V(q)): forward
    /// dynamics is then the product qdd = H^-1 (tau - c - g - tau_nc) instead of a solve.
    /// `None` (the default): forward dynamics solves with [`Prior::mass_matrix`].
    fn inverse_mass_matrix(&self, _x: &PriorInput<'_>) -> Result<Option<Tensor>> {
        Ok(None)
    }

    /// What holds of this prior's model (default: a rigid-body prior).
    fn properties(&self) -> Properties {
        Properties::default()
    }

    /// Learned physical parameters worth reporting (friction coefficients, ...), as JSON;
    /// `null` where there are none.
    fn report(&self) -> Result<serde_json::Value> {
        Ok(serde_json::Value::Null)
    }

    /// The potential energy V(q), (batch, 1), where the prior has one.
    fn potential_energy(&self, _x: &PriorInput<'_>) -> Result<Option<Tensor>> {
        Ok(None)
    }

    /// The compiled, allocation-free scalar path for the real-time predictor, with the
    /// parameter values as they are now. `None`: the predictor falls back to evaluating
    /// this prior's candle code at batch 1 (exact, allocating, not real-time).
    fn compile(&self, _n_dof: usize) -> Result<Option<Box<dyn ScalarPrior>>> {
        Ok(None)
    }
}

/// A prior as stored in checkpoints and given on the command line: a registry name and the
/// prior's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PriorConfig {
    pub name: String,
    pub config: serde_json::Value,
}

impl PriorConfig {
    /// A prior by registry name with its settings.
    pub fn new(name: impl Into<String>, config: serde_json::Value) -> Self {
        Self {
            name: name.into(),
            config,
        }
    }

    /// The thesis prior with the given mass-matrix parametrisation.
    pub fn thesis(mass: MassMatrixConfig) -> Self {
        Self::new("thesis", serde_json::json!({ "mass": mass }))
    }

    /// The energy prior with the given mass-matrix parametrisation.
    pub fn energy(mass: MassMatrixConfig) -> Self {
        Self::new("energy", serde_json::json!({ "mass": mass }))
    }

    /// The mass-matrix parametrisation in the settings (`mass`, or the base prior's
    /// `base.config.mass`), where there is one.
    pub fn mass(&self) -> Option<MassMatrixConfig> {
        let v = self
            .config
            .get("mass")
            .or_else(|| self.config.get("base")?.get("config")?.get("mass"))?;
        serde_json::from_value(v.clone()).ok()
    }
}

/// Reads a prior's settings strictly: an unknown or missing field is an error naming it and
/// the prior.
pub fn parse_config<T: serde::de::DeserializeOwned>(
    prior: &str,
    value: &serde_json::Value,
) -> Result<T> {
    serde_json::from_value(value.clone()).map_err(|e| Error::PriorConfig {
        prior: prior.to_string(),
        reason: e.to_string(),
    })
}

/// The JSON of a prior's settings struct.
pub fn to_config<T: Serialize>(settings: &T) -> serde_json::Value {
    serde_json::to_value(settings).expect("prior settings serialise")
}
