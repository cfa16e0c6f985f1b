//! The thesis prior (figure 3.1): heads l_d, l_o of the mass matrix and a linear gravity
//! head g(q): tau = H(q) qdd + c(q, qd) + g(q) (thesis eq. 3.7).
use crate::error::Result;
use crate::nn::activation::Activation;
use crate::nn::layer::{LayerInit, HIDDEN_BIAS, OUTPUT_GAIN};
use crate::prior::mass::{self, MassMatrixConfig};
use crate::prior::scalar::{ScalarForces, ScalarInput, ScalarMass, ScalarPrior};
use crate::prior::{parse_config, to_config, Forces, HeadSpec, Prior, PriorEntry, PriorInput};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

/// Settings of the thesis prior.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThesisConfig {
    pub mass: MassMatrixConfig,
}

/// The thesis prior: heads l_d, l_o and g.
#[derive(Clone, Debug, PartialEq)]
pub struct ThesisPrior {
    pub mass: MassMatrixConfig,
}

/// The registry entry of [`ThesisPrior`].
pub const ENTRY: PriorEntry = PriorEntry {
    name: "thesis",
    about:
        "the thesis' DeLaN: H = L L^T + eps I from heads l_d, l_o; gravity from a linear head g(q)",
    default_config: || to_config(&ThesisConfig::default()),
    build: |v, _| {
        let c: ThesisConfig = parse_config("thesis", v)?;
        c.mass.validate()?;
        Ok(Box::new(ThesisPrior { mass: c.mass }))
    },
};

/// The linear gravity head g(q) of n outputs.
pub fn gravity_head(n: usize, own_trunk: bool) -> HeadSpec {
    HeadSpec {
        name: "g",
        size: n,
        activation: Activation::Linear,
        shift: 0.0,
        init: LayerInit {
            gain: OUTPUT_GAIN,
            bias: Some(HIDDEN_BIAS),
        },
        own_trunk,
    }
}

impl Prior for ThesisPrior {
    fn name(&self) -> &str {
        "thesis"
    }

    fn config(&self) -> serde_json::Value {
        to_config(&ThesisConfig { mass: self.mass })
    }

    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        let [ld, lo] = self.mass.heads(n);
        vec![ld, lo, gravity_head(n, self.mass.separate_gravity)]
    }

    fn forces(&self, x: &PriorInput<'_>) -> Result<Forces> {
        let (inertial, coriolis) =
            mass::inertial_and_coriolis(&self.mass, &x.heads[0], &x.heads[1], x.qd, x.qdd)?;
        Ok(Forces {
            inertial,
            coriolis,
            gravity: x.heads[2].value.clone(),
            non_conservative: Vec::new(),
        })
    }

    fn mass_matrix(&self, x: &PriorInput<'_>) -> Result<Tensor> {
        let f = mass::factor(&self.mass, &x.heads[0], &x.heads[1])?;
        mass::mass_matrix(&self.mass, &f.l)
    }

    fn compile(&self, n_dof: usize) -> Result<Option<Box<dyn ScalarPrior>>> {
        Ok(Some(Box::new(CompiledMassPrior::new(
            self.mass,
            GravityKind::Head,
            n_dof,
        ))))
    }
}

/// How a compiled mass-matrix prior reads gravity off head 2.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GravityKind {
    /// g is the value of head 2 (thesis prior).
    Head,
    /// g = dV/dq from the Jacobian of the scalar head 2 (energy prior).
    Potential,
}

/// The compiled path shared by the thesis and energy priors: heads l_d, l_o, then g or V.
#[derive(Clone, Debug)]
pub struct CompiledMassPrior {
    mass: ScalarMass,
    gravity: GravityKind,
}

impl CompiledMassPrior {
    /// The compiled terms for `n` joints.
    pub fn new(cfg: MassMatrixConfig, gravity: GravityKind, n: usize) -> Self {
        Self {
            mass: ScalarMass::new(cfg, n),
            gravity,
        }
    }

    /// Loads L from heads 0 and 1.
    #[inline]
    pub fn load(&mut self, x: &ScalarInput<'_>) -> &mut ScalarMass {
        self.mass.load(&x.heads[0], &x.heads[1]);
        &mut self.mass
    }

    /// The mass-matrix parametrisation.
    pub fn mass_config(&self) -> &MassMatrixConfig {
        self.mass.config()
    }

    /// H qdd, c and g into `out`.
    #[inline]
    pub fn conservative(&mut self, x: &ScalarInput<'_>, out: &mut ScalarForces) {
        let gravity = self.gravity;
        let m = self.load(x);
        m.coriolis(&x.heads[0], &x.heads[1], x.qd, &mut out.coriolis);
        if let Some(qdd) = x.qdd {
            m.inertial(qdd, &mut out.inertial);
        }
        let g = &x.heads[2];
        for (k, gk) in out.gravity.iter_mut().enumerate() {
            *gk = match gravity {
                GravityKind::Head => g.value(k),
                GravityKind::Potential => g.jac(k, 0),
            };
        }
    }
}

impl ScalarPrior for CompiledMassPrior {
    fn boxed_clone(&self) -> Box<dyn ScalarPrior> {
        Box::new(self.clone())
    }

    fn forces(&mut self, x: &ScalarInput<'_>, out: &mut ScalarForces) {
        self.conservative(x, out);
    }

    fn mass_matrix(&mut self, x: &ScalarInput<'_>, h: &mut [f64]) {
        self.load(x).mass_matrix(h);
    }

    fn mass_factor(&mut self, x: &ScalarInput<'_>, l: &mut [f64]) -> bool {
        if self.mass.config().eps != 0.0 {
            return false;
        }
        self.load(x).dense_factor(l);
        true
    }

    fn potential_energy(&mut self, x: &ScalarInput<'_>) -> Option<f64> {
        (self.gravity == GravityKind::Potential).then(|| x.heads[2].value(0))
    }
}
