//! The `armature` prior: the energy prior plus the reflected inertia of each joint's motor
//! and gearbox, which a geared arm's URDF usually leaves out,
//!
//! ```text
//! tau = (H(q) + diag(a)) qdd + c(q, qd) + g(q),   a = softplus(theta) > 0 per joint
//! ```
//!
//! The armature a_i = I_rotor,i * gear_ratio_i^2 does not depend on q, so it adds nothing to
//! c (dH/dq is unchanged) and keeps H + diag(a) symmetric positive definite. The prior is
//! conservative: its only learned parameters beyond the energy prior's networks are the n
//! raw values theta, registered in the model's parameter store so the optimiser, checkpoints
//! and the gradient checks see them. The compiled real-time path reads a once, when the
//! predictor is built.
use delan_core::candle::Tensor;
use delan_core::nn::params::ParamOptions;
use delan_core::prior::positive::{inverse_softplus, softplus, softplus_host};
use delan_core::prior::{
    parse_config, to_config, EnergyPrior, Forces, HeadSpec, MassMatrixConfig, ParamStore, Prior,
    PriorEntry, PriorInput, ScalarForces, ScalarInput, ScalarPrior,
};
use delan_core::{Error, Result};
use serde::{Deserialize, Serialize};

/// Settings of the `armature` prior.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmatureConfig {
    /// The energy prior's mass-matrix parametrisation.
    pub mass: MassMatrixConfig,
    /// a of every joint before training, kg m^2 (> 0).
    pub initial: f64,
}

impl Default for ArmatureConfig {
    fn default() -> Self {
        Self {
            mass: MassMatrixConfig::default(),
            initial: 0.01,
        }
    }
}

/// The registry entry: `catalog.register_prior(armature::ENTRY)`.
pub const ENTRY: PriorEntry = PriorEntry {
    name: "armature",
    about: "energy prior plus a learned motor armature a > 0 per joint: tau = (H + diag(a)) qdd + c + g",
    default_config: || to_config(&ArmatureConfig::default()),
    build: |v, _| {
        let cfg: ArmatureConfig = parse_config("armature", v)?;
        cfg.mass.validate()?;
        if !(cfg.initial.is_finite() && cfg.initial > 0.0) {
            return Err(Error::PriorConfig {
                prior: "armature".into(),
                reason: format!("initial must be finite and positive, got {}", cfg.initial),
            });
        }
        Ok(Box::new(Armature {
            cfg,
            base: EnergyPrior { mass: cfg.mass },
            theta: None,
        }))
    },
};

/// The prior.
#[derive(Debug)]
pub struct Armature {
    cfg: ArmatureConfig,
    base: EnergyPrior,
    /// The raw parameter theta, (n,), once registered.
    theta: Option<Tensor>,
}

impl Armature {
    fn theta(&self) -> Result<&Tensor> {
        self.theta.as_ref().ok_or_else(|| {
            Error::Usage("armature prior used before its parameters were registered".into())
        })
    }

    /// a = softplus(theta), (1, n), for broadcasting over a batch.
    fn armature(&self) -> Result<Tensor> {
        softplus(&self.theta()?.unsqueeze(0)?)
    }

    /// The learned armature per joint, kg m^2.
    pub fn values(&self) -> Result<Vec<f64>> {
        softplus_host(self.theta()?)
    }
}

impl Prior for Armature {
    fn name(&self) -> &str {
        "armature"
    }

    fn config(&self) -> serde_json::Value {
        to_config(&self.cfg)
    }

    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        self.base.heads(n)
    }

    fn register(&mut self, store: &mut ParamStore<'_>) -> Result<()> {
        let n = store.n_dof();
        // A physical constant of known scale: no weight decay.
        let opts = ParamOptions {
            decay: false,
            lr_scale: 1.0,
        };
        let raw = vec![inverse_softplus(self.cfg.initial); n];
        self.theta = Some(store.add_with("armature", raw, &[n], opts)?);
        Ok(())
    }

    fn forces(&self, x: &PriorInput<'_>) -> Result<Forces> {
        let mut f = self.base.forces(x)?;
        f.inertial = (&f.inertial + x.qdd.broadcast_mul(&self.armature()?)?)?;
        Ok(f)
    }

    fn mass_matrix(&self, x: &PriorInput<'_>) -> Result<Tensor> {
        let h = self.base.mass_matrix(x)?;
        // (batch, n, n) + diag(a): I (n, n) scaled column-wise by a (1, n), broadcast over
        // the batch.
        let a = self.armature()?;
        let n = a.dim(1)?;
        let diag = Tensor::eye(n, a.dtype(), a.device())?.broadcast_mul(&a)?;
        Ok(h.broadcast_add(&diag.unsqueeze(0)?)?)
    }

    fn potential_energy(&self, x: &PriorInput<'_>) -> Result<Option<Tensor>> {
        self.base.potential_energy(x)
    }

    fn report(&self) -> Result<serde_json::Value> {
        Ok(serde_json::json!({ "armature": self.values()? }))
    }

    fn compile(&self, n: usize) -> Result<Option<Box<dyn ScalarPrior>>> {
        let Some(base) = self.base.compile(n)? else {
            return Ok(None);
        };
        Ok(Some(Box::new(CompiledArmature {
            base,
            armature: self.values()?,
        })))
    }
}

/// The scalar path: the energy prior's, then a_i qdd_i on the inertial term and a on H's
/// diagonal.
#[derive(Clone, Debug)]
struct CompiledArmature {
    base: Box<dyn ScalarPrior>,
    armature: Vec<f64>,
}

impl ScalarPrior for CompiledArmature {
    fn boxed_clone(&self) -> Box<dyn ScalarPrior> {
        Box::new(self.clone())
    }

    fn forces(&mut self, x: &ScalarInput<'_>, out: &mut ScalarForces) {
        self.base.forces(x, out);
        if let Some(qdd) = x.qdd {
            for ((t, a), qdd) in out.inertial.iter_mut().zip(&self.armature).zip(qdd) {
                *t += a * qdd;
            }
        }
    }

    fn mass_matrix(&mut self, x: &ScalarInput<'_>, h: &mut [f64]) {
        self.base.mass_matrix(x, h);
        let n = self.armature.len();
        for (i, a) in self.armature.iter().enumerate() {
            h[i * n + i] += a;
        }
    }

    // No `mass_factor`: the base's L no longer factors H + diag(a), so forward dynamics
    // factorises the matrix itself.

    fn potential_energy(&mut self, x: &ScalarInput<'_>) -> Option<f64> {
        self.base.potential_energy(x)
    }
}
