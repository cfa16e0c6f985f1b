//! The friction prior: a conservative DeLaN prior (energy by default) plus per-joint joint
//! friction with learned, non-negative coefficients that do not depend on q:
//!
//! ```text
//! tau   = H qdd + c + g + tau_f + b
//! tau_f = d_v qd + d_c tanh(qd / v_s) [+ d_s exp(-(qd / v_st)^2) tanh(qd / v_s)]
//! d_v = softplus(theta_v),  d_c = softplus(theta_c),  d_s = softplus(theta_s)
//! ```
//!
//! (elementwise per joint). Every term of tau_f has the sign of qd, so the friction is
//! dissipative by construction: qd^T tau_f >= 0. The optional Stribeck term adds the
//! extra break-away friction at low speed; the optional constant offset b is the bias of a
//! real torque sensor, reported apart from tau_f (it is not friction and not dissipative).
//! The thesis' main limitation (4.3.3, 5.3, 6) is that no rigid-body prior can represent
//! this term.
use crate::error::{Error, Result};
use crate::nn::params::ParamOptions;
use crate::prior::positive::{host, inverse_softplus, softplus, softplus_host};
use crate::prior::scalar::{ScalarForces, ScalarInput, ScalarPrior};
use crate::prior::{
    parse_config, to_config, Forces, HeadSpec, NetworkSpec, ParamStage, ParamStore, Prior,
    PriorConfig, PriorEntry, PriorInput, Properties,
};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

/// Settings of the friction prior.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionConfig {
    /// The conservative prior the friction is added to (any registered prior).
    pub base: PriorConfig,
    /// v_s of the smooth Coulomb term tanh(qd / v_s), rad/s: tanh(qd / v_s) is sign(qd) to
    /// 1e-8 above 10 v_s.
    pub coulomb_velocity: f64,
    /// v_st of the Stribeck term, rad/s; `null`: no Stribeck term.
    pub stribeck_velocity: Option<f64>,
    /// Learn a constant per-joint torque offset b (a torque sensor's bias).
    pub offset: bool,
    /// Initial d_v (Nm s/rad), d_c and d_s (Nm) of every joint.
    pub initial_viscous: f64,
    pub initial_coulomb: f64,
    pub initial_stribeck: f64,
    /// Learning-rate multiplier of the coefficients and the offset (they are few, physical
    /// and of known scale, unlike network weights); none of them is weight-decayed.
    pub lr_scale: f64,
}

impl Default for FrictionConfig {
    fn default() -> Self {
        Self {
            base: PriorConfig::energy(Default::default()),
            coulomb_velocity: 0.01,
            stribeck_velocity: None,
            offset: false,
            initial_viscous: 0.1,
            initial_coulomb: 0.1,
            initial_stribeck: 0.1,
            lr_scale: 1.0,
        }
    }
}

impl FrictionConfig {
    /// Rejects settings no friction model can have, naming the field.
    pub fn validate(&self) -> Result<()> {
        let positive = |field: &str, v: f64| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::PriorConfig {
                    prior: "friction".into(),
                    reason: format!("{field} must be finite and positive, got {v}"),
                })
            }
        };
        positive("coulomb_velocity", self.coulomb_velocity)?;
        if let Some(v) = self.stribeck_velocity {
            positive("stribeck_velocity", v)?;
        }
        positive("initial_viscous", self.initial_viscous)?;
        positive("initial_coulomb", self.initial_coulomb)?;
        positive("initial_stribeck", self.initial_stribeck)?;
        positive("lr_scale", self.lr_scale)
    }
}

/// The registry entry of [`FrictionPrior`].
pub const ENTRY: PriorEntry = PriorEntry {
    name: "friction",
    about: "a conservative prior (energy by default) plus learned viscous and Coulomb friction per joint (optional Stribeck term, optional torque offset)",
    default_config: || to_config(&FrictionConfig::default()),
    build: |v, registry| {
        let cfg: FrictionConfig = parse_config("friction", v)?;
        cfg.validate()?;
        let base = registry.build(&cfg.base)?;
        if !base.non_conservative().is_empty() {
            return Err(Error::PriorConfig {
                prior: "friction".into(),
                reason: format!(
                    "base prior '{}' is not conservative; friction wraps a conservative prior",
                    cfg.base.name
                ),
            });
        }
        Ok(Box::new(FrictionPrior {
            cfg,
            base,
            params: None,
        }))
    },
};

/// The raw parameters, as registered.
#[derive(Clone, Debug)]
struct Raw {
    viscous: Tensor,
    coulomb: Tensor,
    stribeck: Option<Tensor>,
    offset: Option<Tensor>,
}

/// The friction prior over a conservative base prior.
#[derive(Debug)]
pub struct FrictionPrior {
    cfg: FrictionConfig,
    base: Box<dyn Prior>,
    params: Option<Raw>,
}

/// Learned friction coefficients per joint (what [`FrictionPrior::coefficients`] reads).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrictionCoefficients {
    /// d_v, Nm s/rad.
    pub viscous: Vec<f64>,
    /// d_c, Nm.
    pub coulomb: Vec<f64>,
    /// d_s, Nm, with the Stribeck term.
    pub stribeck: Option<Vec<f64>>,
    /// b, Nm, with the offset.
    pub offset: Option<Vec<f64>>,
}

impl FrictionPrior {
    /// The settings.
    pub fn settings(&self) -> &FrictionConfig {
        &self.cfg
    }

    fn raw(&self) -> Result<&Raw> {
        self.params.as_ref().ok_or_else(|| {
            Error::Usage("friction prior used before its parameters were registered".into())
        })
    }

    /// The coefficients as they are now.
    pub fn coefficients(&self) -> Result<FrictionCoefficients> {
        let r = self.raw()?;
        Ok(FrictionCoefficients {
            viscous: softplus_host(&r.viscous)?,
            coulomb: softplus_host(&r.coulomb)?,
            stribeck: r.stribeck.as_ref().map(softplus_host).transpose()?,
            offset: r.offset.as_ref().map(host).transpose()?,
        })
    }

    /// tau_f and b for a (batch, n) qd.
    fn friction(&self, qd: &Tensor) -> Result<(Tensor, Option<Tensor>)> {
        let r = self.raw()?;
        let sp = |t: &Tensor| softplus(&t.unsqueeze(0)?);
        let sign = qd.affine(1.0 / self.cfg.coulomb_velocity, 0.0)?.tanh()?;
        let mut f =
            (qd.broadcast_mul(&sp(&r.viscous)?)? + sign.broadcast_mul(&sp(&r.coulomb)?)?)?;
        if let (Some(s), Some(vst)) = (&r.stribeck, self.cfg.stribeck_velocity) {
            let decay = qd.affine(1.0 / vst, 0.0)?.sqr()?.neg()?.exp()?;
            f = (f + (decay * &sign)?.broadcast_mul(&sp(s)?)?)?;
        }
        let b = r
            .offset
            .as_ref()
            .map(|b| -> Result<Tensor> {
                Ok(b.unsqueeze(0)?.broadcast_as(qd.shape())?.contiguous()?)
            })
            .transpose()?;
        Ok((f, b))
    }
}

impl Prior for FrictionPrior {
    fn name(&self) -> &str {
        "friction"
    }

    fn config(&self) -> serde_json::Value {
        let mut cfg = self.cfg.clone();
        // The base's own view of its settings is the one that rebuilds it.
        cfg.base = PriorConfig::new(self.base.name(), self.base.config());
        to_config(&cfg)
    }

    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        self.base.heads(n)
    }

    fn networks(&self, n: usize) -> Vec<NetworkSpec> {
        self.base.networks(n)
    }

    fn register(&mut self, store: &mut ParamStore<'_>) -> Result<()> {
        self.base.register(&mut store.scoped("base"))?;
        let n = store.n_dof();
        let opts = ParamOptions {
            decay: false,
            lr_scale: self.cfg.lr_scale,
        };
        let mut coefficient =
            |name: &str, y: f64| store.add_with(name, vec![inverse_softplus(y); n], &[n], opts);
        let viscous = coefficient("viscous", self.cfg.initial_viscous)?;
        let coulomb = coefficient("coulomb", self.cfg.initial_coulomb)?;
        let stribeck = self
            .cfg
            .stribeck_velocity
            .map(|_| coefficient("stribeck", self.cfg.initial_stribeck))
            .transpose()?;
        let offset = self
            .cfg
            .offset
            .then(|| store.add_with("offset", vec![0.0; n], &[n], opts))
            .transpose()?;
        self.params = Some(Raw {
            viscous,
            coulomb,
            stribeck,
            offset,
        });
        Ok(())
    }

    fn stages(&self) -> Vec<ParamStage> {
        self.base.stages()
    }

    fn non_conservative(&self) -> Vec<&'static str> {
        if self.cfg.offset {
            vec!["friction", "offset"]
        } else {
            vec!["friction"]
        }
    }

    fn forces(&self, x: &PriorInput<'_>) -> Result<Forces> {
        let mut f = self.base.forces(x)?;
        let (tau_f, b) = self.friction(x.qd)?;
        f.non_conservative.push(("friction", tau_f));
        if let Some(b) = b {
            f.non_conservative.push(("offset", b));
        }
        Ok(f)
    }

    fn mass_matrix(&self, x: &PriorInput<'_>) -> Result<Tensor> {
        self.base.mass_matrix(x)
    }

    fn properties(&self) -> Properties {
        self.base.properties()
    }

    fn report(&self) -> Result<serde_json::Value> {
        Ok(serde_json::to_value(self.coefficients()?).expect("coefficients serialise"))
    }

    fn potential_energy(&self, x: &PriorInput<'_>) -> Result<Option<Tensor>> {
        self.base.potential_energy(x)
    }

    fn compile(&self, n_dof: usize) -> Result<Option<Box<dyn ScalarPrior>>> {
        let Some(base) = self.base.compile(n_dof)? else {
            return Ok(None);
        };
        let c = self.coefficients()?;
        Ok(Some(Box::new(CompiledFriction {
            base,
            inv_vs: 1.0 / self.cfg.coulomb_velocity,
            inv_vst: self.cfg.stribeck_velocity.map(|v| 1.0 / v),
            coefficients: c,
        })))
    }
}

/// The compiled friction terms over a compiled base.
#[derive(Clone, Debug)]
struct CompiledFriction {
    base: Box<dyn ScalarPrior>,
    inv_vs: f64,
    inv_vst: Option<f64>,
    coefficients: FrictionCoefficients,
}

impl ScalarPrior for CompiledFriction {
    fn boxed_clone(&self) -> Box<dyn ScalarPrior> {
        Box::new(self.clone())
    }

    fn forces(&mut self, x: &ScalarInput<'_>, out: &mut ScalarForces) {
        self.base.forces(x, out);
        let c = &self.coefficients;
        let (friction, rest) = out.parts.split_first_mut().expect("a friction part");
        for (i, qd) in x.qd.iter().enumerate() {
            let sign = (qd * self.inv_vs).tanh();
            let mut f = c.viscous[i] * qd + c.coulomb[i] * sign;
            if let (Some(s), Some(inv)) = (&c.stribeck, self.inv_vst) {
                let r = qd * inv;
                f += s[i] * (-(r * r)).exp() * sign;
            }
            friction[i] = f;
        }
        if let Some(b) = &c.offset {
            rest[0].copy_from_slice(b);
        }
    }

    fn mass_matrix(&mut self, x: &ScalarInput<'_>, h: &mut [f64]) {
        self.base.mass_matrix(x, h)
    }

    fn mass_factor(&mut self, x: &ScalarInput<'_>, l: &mut [f64]) -> bool {
        self.base.mass_factor(x, l)
    }

    fn potential_energy(&mut self, x: &ScalarInput<'_>) -> Option<f64> {
        self.base.potential_energy(x)
    }
}
