//! Deep Lagrangian Network: the trunk of Lagrangian layers, the prior's heads and networks,
//! and the prior's forces from their outputs.
use super::config::NetworkConfig;
use super::dynamics::{Decomposition, InverseDynamics};
use crate::bounds::{check_count, MAX_DEPTH, MAX_WIDTH};
use crate::error::{config_err, Result};
use crate::nn::features::Features;
use crate::nn::layer::{Jet, Jet2, LagrangianLayer, LayerInit, Mlp, HIDDEN_BIAS, HIDDEN_GAIN};
use crate::nn::params::{Initializer, Params};
use crate::prior::ParamStore;
use crate::prior::{
    Forces, NetworkAt, NetworkInput, NetworkOutput, NetworkSpec, ParamStage, Prior, PriorConfig,
    PriorInput, Registry,
};
use candle_core::{DType, Tensor};

/// Deep Lagrangian Network: a trunk of Lagrangian layers on features of q, one Lagrangian
/// head per [`Prior::heads`] entry, the prior's own networks ([`Prior::networks`]) and
/// parameters, and the prior turning all of them into torques:
/// tau = H(q) qdd + c(q, qd) + g(q) + tau_nc (thesis eq. 3.7, plus the non-conservative
/// term of priors that have one).
#[derive(Debug)]
pub struct Delan {
    pub(super) network: NetworkConfig,
    pub(super) features: Features,
    /// Empty for a prior without heads.
    pub(super) trunk: Vec<LagrangianLayer>,
    /// The second trunk of heads with `own_trunk`, if any.
    pub(super) trunk2: Option<Vec<LagrangianLayer>>,
    pub(super) heads: Vec<LagrangianLayer>,
    /// Per head: reads `trunk2`.
    pub(super) own_trunk: Vec<bool>,
    /// The prior's networks with their (resolved) specs.
    pub(super) networks: Vec<(NetworkSpec, Mlp)>,
    pub(super) prior: Box<dyn Prior>,
    /// The registry the prior was built from (rebuilds an independent copy).
    pub(super) registry: Option<Registry>,
    pub(super) params: Params,
}

impl Delan {
    /// A seeded DeLaN (public PyTorch initialisation) whose prior is resolved through
    /// `registry`.
    pub fn new(
        network: NetworkConfig,
        features: Features,
        prior: PriorConfig,
        registry: &Registry,
        dtype: DType,
        seed: u64,
    ) -> Result<Self> {
        Self::build(
            network,
            features,
            &prior,
            registry,
            dtype,
            Initializer::new(seed),
        )
    }

    /// A DeLaN whose prior is resolved through `registry` and whose weights come from
    /// `init`.
    pub fn build(
        network: NetworkConfig,
        features: Features,
        prior: &PriorConfig,
        registry: &Registry,
        dtype: DType,
        init: Initializer,
    ) -> Result<Self> {
        Self::build_with(
            network,
            features,
            registry.build(prior)?,
            registry,
            dtype,
            init,
        )
    }

    /// [`Delan::build`] with the prior already built from `registry` (by the caller that
    /// resolved its settings), so it is not built a second time.
    pub(crate) fn build_with(
        network: NetworkConfig,
        features: Features,
        prior: Box<dyn Prior>,
        registry: &Registry,
        dtype: DType,
        init: Initializer,
    ) -> Result<Self> {
        let mut d = Self::with_init(network, features, prior, dtype, init)?;
        d.registry = Some(registry.clone());
        Ok(d)
    }

    /// A seeded DeLaN with any prior object, registered or not.
    ///
    /// Initialisation as the public code: Xavier-normal weights (gain sqrt(2) in the trunk,
    /// the head's own gain in each head), constant biases.
    pub fn with_prior(
        network: NetworkConfig,
        features: Features,
        prior: Box<dyn Prior>,
        dtype: DType,
        seed: u64,
    ) -> Result<Self> {
        Self::with_init(network, features, prior, dtype, Initializer::new(seed))
    }

    /// A DeLaN with any prior object whose weights come from `init`. Parameters are created
    /// in a fixed order (trunk, own trunk, heads, networks, the prior's own), so a seed
    /// gives the same numbers on every run.
    pub fn with_init(
        network: NetworkConfig,
        features: Features,
        mut prior: Box<dyn Prior>,
        dtype: DType,
        mut init: Initializer,
    ) -> Result<Self> {
        network.validate()?;
        let n = network.n_dof;
        let mut params = Params::new_on(dtype, init.device())?;
        let hidden = LayerInit {
            gain: HIDDEN_GAIN,
            bias: Some(HIDDEN_BIAS),
        };
        let specs = prior.heads(n);
        let nets = prior.networks(n);
        if specs.is_empty() && nets.is_empty() {
            return config_err(format!(
                "prior '{}' declares neither heads nor networks",
                prior.name()
            ));
        }
        let build_trunk = |prefix: &str,
                           params: &mut Params,
                           init: &mut Initializer|
         -> Result<Vec<LagrangianLayer>> {
            let mut inputs = features.width(n);
            (0..network.depth)
                .map(|i| {
                    let l = LagrangianLayer::new(
                        params,
                        init,
                        &format!("{prefix}.{i}"),
                        inputs,
                        network.width,
                        network.activation,
                        hidden,
                        0.0,
                    );
                    inputs = network.width;
                    l
                })
                .collect()
        };
        // A prior without heads (a black-box Lagrangian) gets no trunk: its weights would
        // never receive a gradient.
        let trunk = if specs.is_empty() {
            Vec::new()
        } else {
            build_trunk("trunk", &mut params, &mut init)?
        };
        let trunk2 = if specs.iter().any(|h| h.own_trunk) {
            Some(build_trunk("trunk_g", &mut params, &mut init)?)
        } else {
            None
        };
        let mut heads = Vec::new();
        for spec in &specs {
            if spec.size == 0 {
                return config_err(format!("prior head '{}' has no outputs", spec.name));
            }
            heads.push(LagrangianLayer::new(
                &mut params,
                &mut init,
                &format!("head.{}", spec.name),
                network.width,
                spec.size,
                spec.activation,
                spec.init,
                spec.shift,
            )?);
        }
        let mut networks = Vec::with_capacity(nets.len());
        for mut spec in nets {
            if spec.outputs == 0 {
                return config_err(format!("prior network '{}' has no outputs", spec.name));
            }
            if spec.forces_hvp && !spec.second_order {
                return config_err(format!(
                    "prior network '{}': forces_hvp needs second_order",
                    spec.name
                ));
            }
            if spec.second_order && spec.input != NetworkInput::QQd {
                return config_err(format!(
                    "prior network '{}': second derivatives are carried for inputs (q, qd) only",
                    spec.name
                ));
            }
            // Resolve the model's defaults once, so the predictor and checkpoints agree.
            spec.features = Some(spec.features.unwrap_or(features));
            spec.width = Some(spec.width.unwrap_or(network.width));
            spec.depth = Some(spec.depth.unwrap_or(network.depth));
            spec.activation = Some(spec.activation.unwrap_or(network.activation));
            // A prior's own network has the model network's bounds (the bounds table), so a
            // prior's settings (a user's too) cannot size an allocation that aborts.
            let name = |f: &str| format!("prior network '{}': {f}", spec.name);
            let why = "the bounds of a network's layers";
            check_count(
                &name("width"),
                spec.width.expect("resolved"),
                1,
                MAX_WIDTH,
                why,
            )?;
            check_count(
                &name("depth"),
                spec.depth.expect("resolved"),
                1,
                MAX_DEPTH,
                why,
            )?;
            check_count(&name("outputs"), spec.outputs, 1, MAX_WIDTH, why)?;
            let mlp = Mlp::new(
                &mut params,
                &mut init,
                &format!("net.{}", spec.name),
                network_input_width(&spec, n),
                spec.width.expect("resolved"),
                spec.depth.expect("resolved"),
                spec.activation.expect("resolved"),
                hidden,
                spec.output_init,
                spec.outputs,
            )?;
            networks.push((spec, mlp));
        }
        prior.register(&mut ParamStore::new(&mut params, &mut init, n))?;
        Ok(Self {
            network,
            features,
            trunk,
            trunk2,
            heads,
            own_trunk: specs.iter().map(|h| h.own_trunk).collect(),
            networks,
            prior,
            registry: None,
            params,
        })
    }

    /// The head jets for a (batch, n_dof) q, in [`Prior::heads`] order.
    pub fn heads(&self, q: &Tensor) -> Result<Vec<Jet>> {
        if self.heads.is_empty() {
            return Ok(Vec::new());
        }
        // Stacked jets ([value; jac], Jet::stacked) through the trunks: one gemm and one
        // fused activation per layer.
        let input = self.features.jet(q)?.stacked()?;
        let run = |layers: &[LagrangianLayer]| -> Result<Tensor> {
            let mut x = input.clone();
            for layer in layers {
                x = layer.forward_stacked(&x)?;
            }
            Ok(x)
        };
        let shared = run(&self.trunk)?;
        let own = self.trunk2.as_deref().map(run).transpose()?;
        self.heads
            .iter()
            .zip(&self.own_trunk)
            .map(|(h, &o)| {
                Jet::from_stacked(&h.forward_stacked(if o {
                    own.as_ref().unwrap_or(&shared)
                } else {
                    &shared
                })?)
            })
            .collect()
    }

    /// The prior's network outputs at (q, qd, qdd), in [`Prior::networks`] order, second-order
    /// networks with all Hessian columns.
    pub fn network_outputs(
        &self,
        q: &Tensor,
        qd: &Tensor,
        qdd: &Tensor,
    ) -> Result<Vec<NetworkOutput>> {
        self.outputs(q, qd, qdd, false)
    }

    /// [`Delan::network_outputs`]; with `for_forces`, the networks that ask for it
    /// ([`NetworkSpec::forces_hvp`]) carry only the Euler-Lagrange Hessian-vector products.
    fn outputs(
        &self,
        q: &Tensor,
        qd: &Tensor,
        qdd: &Tensor,
        for_forces: bool,
    ) -> Result<Vec<NetworkOutput>> {
        self.networks
            .iter()
            .map(|(spec, mlp)| {
                let features = spec.features.expect("resolved at construction");
                if spec.second_order {
                    let hvp = (for_forces && spec.forces_hvp).then_some(qdd);
                    Ok(NetworkOutput::Jet2(
                        mlp.forward_jet2(&input_jet2(features, q, qd, hvp)?)?,
                    ))
                } else {
                    let fq = features.jet(q)?.value;
                    let x = match spec.input {
                        NetworkInput::QQd => Tensor::cat(&[&fq, qd], 1)?,
                        NetworkInput::QQdQdd => Tensor::cat(&[&fq, qd, qdd], 1)?,
                    };
                    Ok(NetworkOutput::Value(mlp.forward(&x)?))
                }
            })
            .collect()
    }

    /// Runs `f` on the prior's input at (q, qd, qdd); `for_forces`: see [`Delan::outputs`].
    fn with_input<R>(
        &self,
        (q, qd, qdd): (&Tensor, &Tensor, &Tensor),
        for_forces: bool,
        f: impl FnOnce(&PriorInput<'_>) -> Result<R>,
    ) -> Result<R> {
        let heads = self.heads(q)?;
        let networks = self.outputs(q, qd, qdd, for_forces)?;
        f(&PriorInput {
            q,
            qd,
            qdd,
            heads: &heads,
            networks: &networks,
            network_at: Some(self),
        })
    }

    /// The prior's torque components.
    pub fn forces(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Forces> {
        self.with_input((q, qd, qdd), true, |x| self.prior.forces(x))
    }

    /// H(q), (batch, n_dof, n_dof), symmetric positive definite by construction for the
    /// mass-matrix priors (for a black-box Lagrangian d2L/dqd2 at qd = 0; see
    /// [`Delan::mass_matrix_at`]).
    pub fn mass_matrix(&self, q: &Tensor) -> Result<Tensor> {
        let zero = q.zeros_like()?;
        self.mass_matrix_at(q, &zero)
    }

    /// The prior's mass matrix at (q, qd), (batch, n_dof, n_dof).
    pub fn mass_matrix_at(&self, q: &Tensor, qd: &Tensor) -> Result<Tensor> {
        let zero = q.zeros_like()?;
        self.with_input((q, qd, &zero), false, |x| self.prior.mass_matrix(x))
    }

    /// Kinetic energy T = 1/2 qd^T H qd, (batch,).
    pub fn kinetic_energy(&self, q: &Tensor, qd: &Tensor) -> Result<Tensor> {
        let h = self.mass_matrix_at(q, qd)?;
        let hqd = h.broadcast_mul(&qd.unsqueeze(1)?)?.sum(2)?;
        Ok((hqd * qd)?.sum(1)?.affine(0.5, 0.0)?)
    }

    /// Potential energy V(q), (batch,), where the prior has one.
    pub fn potential_energy(&self, q: &Tensor) -> Result<Option<Tensor>> {
        let zero = q.zeros_like()?;
        let v = self.with_input((q, &zero, &zero), false, |x| self.prior.potential_energy(x))?;
        Ok(v.map(|v| v.squeeze(1)).transpose()?)
    }

    /// Power of the rigid-body terms qd^T (H qdd + c + g) = dT/dt + dV/dt, (batch,). For a
    /// Lagrangian model this is the energy rate, since qd^T (dH/dt - 2C) qd = 0; the
    /// non-conservative term's power qd^T tau_nc is not part of it.
    pub fn power(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Tensor> {
        let f = self.forces(q, qd, qdd)?;
        Ok((f.conservative()? * qd)?.sum(1)?)
    }

    /// Forward dynamics qdd = (H + lambda I)^-1 (tau - c - g - tau_nc), differentiable in
    /// the weights (so it trains with a forward loss): a Cholesky factorisation and two
    /// triangular solves per sample, no inverse ([`crate::prior::mass::spd_solve`]; LU
    /// with pivoting for an H that is not positive definite by construction);
    /// lambda is the prior's forward regularisation (0 for the mass-matrix priors). For a
    /// prior that parametrises H^-1 itself (a Hamiltonian prior,
    /// [`Prior::inverse_mass_matrix`]) one product qdd = H^-1 (tau - c - g - tau_nc). An
    /// error for a prior whose torque is not affine in qdd (a residual nu(q, qd, qdd)).
    pub fn forward(&self, q: &Tensor, qd: &Tensor, tau: &Tensor) -> Result<Tensor> {
        let props = self.prior.properties();
        if !props.affine_in_qdd {
            return config_err(format!(
                "prior '{}' is not affine in qdd: forward dynamics would be an implicit equation",
                self.prior.name()
            ));
        }
        let zero = qd.zeros_like()?;
        // One pass of the heads and networks for the forces and H (or H^-1).
        let (f, inverse) = self.with_input((q, qd, &zero), false, |x| {
            let f = self.prior.forces(x)?;
            Ok(match self.prior.inverse_mass_matrix(x)? {
                Some(minv) => (f, Ok(minv)),
                None => (f, Err(self.prior.mass_matrix(x)?)),
            })
        })?;
        let rhs = (tau - f.total()?)?;
        let mut h = match inverse {
            Ok(minv) => return crate::prior::mass::matvec(&minv, &rhs),
            Err(h) => h,
        };
        if props.forward_regularisation != 0.0 {
            let n = rhs.dim(1)?;
            let eye =
                Tensor::eye(n, h.dtype(), h.device())?.affine(props.forward_regularisation, 0.0)?;
            h = h.broadcast_add(&eye.unsqueeze(0)?)?;
        }
        if props.mass_matrix_pd {
            crate::prior::mass::spd_solve(&h, &rhs, "forward dynamics")
        } else {
            crate::prior::mass::symmetric_solve(&h, &rhs, "forward dynamics")
        }
    }

    /// Network sizes.
    pub fn network(&self) -> &NetworkConfig {
        &self.network
    }

    /// Input features.
    pub fn features(&self) -> Features {
        self.features
    }

    /// The prior.
    pub fn prior(&self) -> &dyn Prior {
        self.prior.as_ref()
    }

    /// The prior's registry name and settings (what checkpoints store).
    pub fn prior_config(&self) -> PriorConfig {
        PriorConfig::new(self.prior.name(), self.prior.config())
    }

    /// The registry the prior was built from, if it was.
    pub fn registry(&self) -> Option<&Registry> {
        self.registry.as_ref()
    }

    /// Trunk layers, input first (empty for a prior without heads).
    pub fn trunk(&self) -> &[LagrangianLayer] {
        &self.trunk
    }

    /// Head layers in [`Prior::heads`] order.
    pub fn head_layers(&self) -> &[LagrangianLayer] {
        &self.heads
    }

    /// The second trunk, read by the heads with [`crate::prior::HeadSpec::own_trunk`].
    pub fn own_trunk(&self) -> Option<&[LagrangianLayer]> {
        self.trunk2.as_deref()
    }

    /// Per head (in order): whether it reads [`Delan::own_trunk`].
    pub fn head_reads_own_trunk(&self) -> &[bool] {
        &self.own_trunk
    }

    /// The prior's networks with their specs (defaults resolved), in order.
    pub fn networks(&self) -> &[(NetworkSpec, Mlp)] {
        &self.networks
    }
}

/// Width of a network's input [features(q), qd(, qdd)].
pub(crate) fn network_input_width(spec: &NetworkSpec, n: usize) -> usize {
    let fw = spec.features.unwrap_or_default().width(n);
    match spec.input {
        NetworkInput::QQd => fw + n,
        NetworkInput::QQdQdd => fw + 2 * n,
    }
}

/// The input jet of a second-order network over x = [features(q), qd] with directions
/// (q_1..q_n, qd_1..qd_n): dx/dq_k = [df/dq_k, 0], dx/dqd_k = [0, e_k], and no second
/// derivatives along qd (qd enters linearly and the features do not depend on it), so the
/// Hessian rows of the qd directions start at zero.
///
/// With `hvp = Some(qdd)` two directions follow, v1 = (0, qdd) and v2 = (qd, 0) per
/// sample (dx/dv1 = [0, qdd], dx/dv2 = [sum_k qd_k df/dq_k, 0]), and only their two
/// Hessian columns are carried ([`crate::prior::NetworkSpec::forces_hvp`]); otherwise all
/// 2n.
fn input_jet2(features: Features, q: &Tensor, qd: &Tensor, hvp: Option<&Tensor>) -> Result<Jet2> {
    let (b, n) = q.dims2()?;
    let f = features.jet(q)?; // value (b, fw), jac (n, b, fw)
    let fw = f.value.dim(1)?;
    let (dtype, dev) = (q.dtype(), q.device());
    let value = Tensor::cat(&[&f.value, qd], 1)?;
    let jq = Tensor::cat(&[&f.jac, &Tensor::zeros((n, b, n), dtype, dev)?], 2)?;
    let eye = Tensor::eye(n, dtype, dev)?
        .unsqueeze(1)?
        .broadcast_as((n, b, n))?
        .contiguous()?;
    let jqd = Tensor::cat(&[&Tensor::zeros((n, b, fw), dtype, dev)?, &eye], 2)?;
    let Some(qdd) = hvp else {
        return Ok(Jet2 {
            value,
            jac: Tensor::cat(&[&jq, &jqd], 0)?,
            hess: Tensor::zeros((n, 2 * n, b, fw + n), dtype, dev)?,
            row0: n,
            col0: 0,
        });
    };
    let v1 = Tensor::cat(&[&Tensor::zeros((b, fw), dtype, dev)?, qdd], 1)?;
    // sum_k qd[b, k] df/dq_k[b, :]: the features' Jacobian (n, b, fw) weighted per sample.
    let df_qd = f.jac.broadcast_mul(&qd.t()?.unsqueeze(2)?)?.sum(0)?;
    let v2 = Tensor::cat(&[&df_qd, &Tensor::zeros((b, n), dtype, dev)?], 1)?;
    Ok(Jet2 {
        value,
        jac: Tensor::cat(&[&jq, &jqd, &v1.unsqueeze(0)?, &v2.unsqueeze(0)?], 0)?,
        hess: Tensor::zeros((n, 2, b, fw + n), dtype, dev)?,
        row0: n,
        col0: 2 * n,
    })
}

impl NetworkAt for Delan {
    /// The same pass as the model's own ([`Delan::network_outputs`], all Hessian columns)
    /// with v in the place of qd.
    fn jet2_at(&self, network: usize, q: &Tensor, v: &Tensor) -> Result<Jet2> {
        let Some((spec, mlp)) = self.networks.get(network) else {
            return config_err(format!(
                "prior '{}' has no network {network} ({} declared)",
                self.prior.name(),
                self.networks.len()
            ));
        };
        if !spec.second_order {
            return config_err(format!(
                "prior network '{}' is not second_order: it has no jet to evaluate",
                spec.name
            ));
        }
        let features = spec.features.expect("resolved at construction");
        mlp.forward_jet2(&input_jet2(features, q, v, None)?)
    }
}

impl InverseDynamics for Delan {
    fn n_dof(&self) -> usize {
        self.network.n_dof
    }

    fn inverse(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Tensor> {
        self.forces(q, qd, qdd)?.total()
    }

    /// The structural decomposition; for a conservative prior equal to the public code's
    /// three-evaluation definition, since c(q, 0) = 0 and H 0 = 0, at a third of the cost.
    /// For a prior without a physical decomposition (black-box Lagrangian): the
    /// three-evaluation definition.
    fn decompose(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Decomposition> {
        if !self.prior.properties().structural_decomposition {
            let zero = qd.zeros_like()?;
            let gravity = self.inverse(q, &zero, &zero)?;
            let coriolis = (self.inverse(q, qd, &zero)? - &gravity)?;
            let inertial = (self.inverse(q, &zero, qdd)? - &gravity)?;
            let f = self.forces(q, qd, qdd)?;
            return Ok(Decomposition {
                torque: f.total()?,
                inertial,
                coriolis,
                gravity,
                non_conservative: f.non_conservative,
            });
        }
        let f = self.forces(q, qd, qdd)?;
        Ok(Decomposition {
            torque: f.total()?,
            inertial: f.inertial,
            coriolis: f.coriolis,
            gravity: f.gravity,
            non_conservative: f.non_conservative,
        })
    }

    fn params(&self) -> &Params {
        &self.params
    }

    fn forward(&self, q: &Tensor, qd: &Tensor, tau: &Tensor) -> Result<Tensor> {
        Delan::forward(self, q, qd, tau)
    }

    fn has_forward(&self) -> bool {
        self.prior.properties().affine_in_qdd
    }

    fn describe(&self) -> String {
        format!("delan (prior '{}')", self.prior.name())
    }

    fn unconstrained_mass_matrix(&self, q: &Tensor, qd: &Tensor) -> Result<Option<Tensor>> {
        if self.prior.properties().mass_matrix_pd {
            return Ok(None);
        }
        Ok(Some(self.mass_matrix_at(q, qd)?))
    }

    fn stages(&self) -> Vec<ParamStage> {
        self.prior.stages()
    }

    fn inverse_for_training(
        &self,
        q: &Tensor,
        qd: &Tensor,
        qdd: &Tensor,
    ) -> Result<(Tensor, Option<crate::prior::Penalty>)> {
        let f = self.forces(q, qd, qdd)?;
        Ok((f.total()?, self.prior.penalty(&f)?))
    }
}
