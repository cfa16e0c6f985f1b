//! The energy prior of the public DeLaN code: heads l_d, l_o of the mass matrix and a
//! scalar potential V(q), with g(q) = dV/dq read off V's Jacobian, so that
//! tau = H qdd + c + dV/dq is exactly the Euler-Lagrange equation of L = 1/2 qd^T H qd - V.
use crate::error::Result;
use crate::nn::activation::Activation;
use crate::nn::layer::{LayerInit, OUTPUT_GAIN};
use crate::prior::mass::{self, MassMatrixConfig};
use crate::prior::scalar::ScalarPrior;
use crate::prior::thesis::{CompiledMassPrior, GravityKind};
use crate::prior::{parse_config, to_config, Forces, HeadSpec, Prior, PriorEntry, PriorInput};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

/// Settings of the energy prior.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnergyConfig {
    pub mass: MassMatrixConfig,
}

/// The energy prior: heads l_d, l_o and V.
#[derive(Clone, Debug, PartialEq)]
pub struct EnergyPrior {
    pub mass: MassMatrixConfig,
}

/// The registry entry of [`EnergyPrior`].
pub const ENTRY: PriorEntry = PriorEntry {
    name: "energy",
    about: "the public DeLaN code's prior: H = L L^T + eps I from heads l_d, l_o; g = dV/dq of a potential head V(q)",
    default_config: || to_config(&EnergyConfig::default()),
    build: |v, _| {
        let c: EnergyConfig = parse_config("energy", v)?;
        c.mass.validate()?;
        Ok(Box::new(EnergyPrior { mass: c.mass }))
    },
};

/// The scalar potential head V(q).
pub fn potential_head(own_trunk: bool) -> HeadSpec {
    HeadSpec {
        name: "V",
        size: 1,
        activation: Activation::Linear,
        shift: 0.0,
        init: LayerInit {
            gain: OUTPUT_GAIN,
            // The potential's constant is unobservable from torques (L' = L + beta,
            // thesis 3.2): a bias on V would never receive a gradient.
            bias: None,
        },
        own_trunk,
    }
}

impl Prior for EnergyPrior {
    fn name(&self) -> &str {
        "energy"
    }

    fn config(&self) -> serde_json::Value {
        to_config(&EnergyConfig { mass: self.mass })
    }

    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        let [ld, lo] = self.mass.heads(n);
        vec![ld, lo, potential_head(self.mass.separate_gravity)]
    }

    fn forces(&self, x: &PriorInput<'_>) -> Result<Forces> {
        let (inertial, coriolis) =
            mass::inertial_and_coriolis(&self.mass, &x.heads[0], &x.heads[1], x.qd, x.qdd)?;
        Ok(Forces {
            inertial,
            coriolis,
            gravity: mass::gravity_from_potential(&x.heads[2])?,
            non_conservative: Vec::new(),
        })
    }

    fn mass_matrix(&self, x: &PriorInput<'_>) -> Result<Tensor> {
        let f = mass::factor(&self.mass, &x.heads[0], &x.heads[1])?;
        mass::mass_matrix(&self.mass, &f.l)
    }

    fn potential_energy(&self, x: &PriorInput<'_>) -> Result<Option<Tensor>> {
        Ok(Some(x.heads[2].value.clone()))
    }

    fn compile(&self, n_dof: usize) -> Result<Option<Box<dyn ScalarPrior>>> {
        Ok(Some(Box::new(CompiledMassPrior::new(
            self.mass,
            GravityKind::Potential,
            n_dof,
        ))))
    }
}
