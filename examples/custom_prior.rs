//! A physics prior that delan does not ship, end to end through public API only: Rayleigh
//! damping with a learned, configuration-dependent damping matrix,
//!
//! ```text
//! tau = H(q) qdd + c(q, qd) + g(q) + D(q) qd,   D(q) = L_D(q) L_D(q)^T
//! ```
//!
//! on top of the energy prior. D is positive semi-definite by construction, so the damping
//! only dissipates (qd^T D qd >= 0). L_D comes from two heads of its own on the shared trunk
//! (its diagonal and its strictly-lower entries), built with the same public building blocks
//! the shipped priors use.
//!
//! The example registers the prior, runs the prior conformance kit on it
//! (`delan::core::prior::check`: finite differences of the forces and of the weight
//! gradients, save / reload, the compiled path against candle; its table goes to stderr),
//! trains it on the character data, saves and reloads the checkpoint, compiles the
//! real-time predictor (through the prior's own scalar path) and runs one lockstep online
//! pass with it on the simulated 2-dof arm, then prints one JSON line:
//! `cargo run --release --example custom_prior`. The workspace test
//! `tests/custom_prior_conformance.rs` runs the kit on this prior too.
use candle_core::{DType, Tensor};
use delan::control::{Catalog, OnlineConfig};
use delan::core::dataset::{Samples, TrajectoryDataset, DEFAULT_TEST_LABELS};
use delan::core::io::checkpoint;
use delan::core::nn::activation::Activation;
use delan::core::nn::layer::{LayerInit, HIDDEN_BIAS, HIDDEN_GAIN};
use delan::core::nn::params::Initializer;
use delan::core::predictor::Predictor;
use delan::core::prior::mass::{self, MassMatrixConfig};
use delan::core::prior::scalar::ScalarMass;
use delan::core::prior::{
    check, parse_config, to_config, CheckOptions, EnergyPrior, Forces, HeadSpec, Prior,
    PriorConfig, PriorEntry, PriorInput, ScalarForces, ScalarInput, ScalarPrior,
};
use delan::core::train::metrics::evaluate;
use delan::core::train::TrainConfig;
use delan::core::{Features, InverseDynamics, Model, ModelConfig, NetworkConfig};
use serde::{Deserialize, Serialize};

/// The prior's settings: the energy prior's mass matrix.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RayleighConfig {
    mass: MassMatrixConfig,
}

/// L_D's parametrisation: its entries as the linear heads give them, no eps (D may be
/// singular). `mass::factor` and `mass::inertial` read only `diag_offset` and `eps`.
const DAMPING: MassMatrixConfig = MassMatrixConfig {
    diag_activation: Activation::SOFTPLUS,
    diag_shift: 0.0,
    diag_offset: 0.0,
    eps: 0.0,
    separate_gravity: false,
};

/// The energy prior plus Rayleigh damping D(q) qd.
#[derive(Debug)]
struct Rayleigh {
    base: EnergyPrior,
}

/// The registration (`pub(crate)`: the workspace test `tests/custom_prior_conformance.rs`
/// includes this file as a module).
pub(crate) const ENTRY: PriorEntry = PriorEntry {
    name: "rayleigh",
    about: "energy prior plus Rayleigh damping D(q) qd with D = L_D L_D^T from two heads",
    default_config: || to_config(&RayleighConfig::default()),
    build: |v, _| {
        let c: RayleighConfig = parse_config("rayleigh", v)?;
        c.mass.validate()?;
        Ok(Box::new(Rayleigh {
            base: EnergyPrior { mass: c.mass },
        }))
    },
};

impl Prior for Rayleigh {
    fn name(&self) -> &str {
        "rayleigh"
    }

    fn config(&self) -> serde_json::Value {
        to_config(&RayleighConfig {
            mass: self.base.mass,
        })
    }

    fn heads(&self, n: usize) -> Vec<HeadSpec> {
        let mut heads = self.base.heads(n);
        let head = |name, size| HeadSpec {
            name,
            size,
            activation: Activation::Linear,
            shift: 0.0,
            init: LayerInit {
                gain: HIDDEN_GAIN * 0.1,
                bias: Some(HIDDEN_BIAS),
            },
            own_trunk: false,
        };
        heads.push(head("damping_diag", n));
        heads.push(head("damping_lower", n * (n - 1) / 2));
        heads
    }

    fn non_conservative(&self) -> Vec<&'static str> {
        vec!["damping"]
    }

    fn forces(&self, x: &PriorInput<'_>) -> delan::core::Result<Forces> {
        let mut f = self.base.forces(&x.prefix(3, 0))?;
        let l = mass::factor(&DAMPING, &x.heads[3], &x.heads[4])?.l;
        // D qd = L_D (L_D^T qd): the same product as H qdd with eps = 0.
        f.non_conservative
            .push(("damping", mass::inertial(&DAMPING, &l, x.qd)?));
        Ok(f)
    }

    fn mass_matrix(&self, x: &PriorInput<'_>) -> delan::core::Result<Tensor> {
        self.base.mass_matrix(&x.prefix(3, 0))
    }

    fn potential_energy(&self, x: &PriorInput<'_>) -> delan::core::Result<Option<Tensor>> {
        self.base.potential_energy(&x.prefix(3, 0))
    }

    fn compile(&self, n: usize) -> delan::core::Result<Option<Box<dyn ScalarPrior>>> {
        Ok(Some(Box::new(CompiledRayleigh {
            base: self.base.compile(n)?.expect("the energy prior compiles"),
            damping: ScalarMass::new(DAMPING, n),
        })))
    }
}

/// The scalar path: the energy prior's, then L_D (L_D^T qd) from heads 3 and 4.
#[derive(Clone, Debug)]
struct CompiledRayleigh {
    base: Box<dyn ScalarPrior>,
    damping: ScalarMass,
}

impl ScalarPrior for CompiledRayleigh {
    fn boxed_clone(&self) -> Box<dyn ScalarPrior> {
        Box::new(self.clone())
    }

    fn forces(&mut self, x: &ScalarInput<'_>, out: &mut ScalarForces) {
        self.base.forces(&x.prefix(3, 0), out);
        self.damping.load(&x.heads[3], &x.heads[4]);
        self.damping.inertial(x.qd, &mut out.parts[0]);
    }

    fn mass_matrix(&mut self, x: &ScalarInput<'_>, h: &mut [f64]) {
        self.base.mass_matrix(&x.prefix(3, 0), h)
    }

    fn potential_energy(&mut self, x: &ScalarInput<'_>) -> Option<f64> {
        self.base.potential_energy(&x.prefix(3, 0))
    }
}

fn main() -> anyhow::Result<()> {
    // The shipped catalog plus this prior: every step below resolves names through it.
    let mut catalog = Catalog::builtin();
    catalog.register_prior(ENTRY)?;
    let registry = &catalog.registry;
    // The conformance kit: one call, an error naming the failed check if any.
    let conformance = check(&ENTRY, registry, &CheckOptions::default())?;
    eprintln!("{conformance}");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let data = TrajectoryDataset::load_npz(root.join("data/character_data.npz"))?;
    let (train, test) = data.split_by_labels(&DEFAULT_TEST_LABELS)?;
    let (train, test) = (
        Samples::from_trajectories(&train)?,
        Samples::from_trajectories(&test)?,
    );

    // Train, with the prior resolved by name through the registry.
    let prior = registry.resolve("rayleigh", None)?;
    let config = ModelConfig::Delan {
        network: NetworkConfig {
            n_dof: 2,
            width: 64,
            depth: 2,
            activation: Activation::SOFTPLUS,
        },
        features: Features::Raw,
        prior: prior.clone(),
    };
    let model = Model::build(&config, registry, DType::F64, Initializer::new(0))?;
    let budget = TrainConfig {
        epochs: 800,
        lr: 3e-3,
        ..TrainConfig::default()
    };
    delan::core::train(&model, &train, None, &budget, &mut |_| {})?;
    let metrics = evaluate(&model, &test)?;

    // Save and reload through the registry; the reloaded model answers the same.
    let dir = std::env::temp_dir().join(format!("delan-custom-prior-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    checkpoint::save(&dir, &model, Default::default(), serde_json::Value::Null)?;
    let reloaded = checkpoint::load(&dir, registry)?.model;
    let rows =
        |s: &Samples, v: &[f64]| Tensor::from_slice(v, (s.len(), 2), &candle_core::Device::Cpu);
    let (q, qd, qdd) = (
        rows(&test, &test.q)?,
        rows(&test, &test.qd)?,
        rows(&test, &test.qdd)?,
    );
    let want: Vec<f64> = model.inverse(&q, &qd, &qdd)?.flatten_all()?.to_vec1()?;
    let again: Vec<f64> = reloaded.inverse(&q, &qd, &qdd)?.flatten_all()?.to_vec1()?;
    let max_diff = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };

    // The real-time predictor through the prior's compiled path.
    let mut predictor = Predictor::<f64>::new(&reloaded)?;
    assert!(predictor.is_realtime());
    let mut fast = vec![0.0; want.len()];
    for s in 0..test.len() {
        let r = s * 2..s * 2 + 2;
        predictor.inverse(
            &test.q[r.clone()],
            &test.qd[r.clone()],
            &test.qdd[r.clone()],
            &mut fast[r],
        )?;
    }

    // One lockstep online pass on the simulated 2-dof arm, learning with this prior.
    let mut online = OnlineConfig {
        iterations: 1,
        train: vec!["a".into(), "b".into()],
        test: vec!["e".into()],
        data: root.join("data/character_data.npz"),
        ..OnlineConfig::default()
    };
    online.learner.prior = PriorConfig::new("rayleigh", prior.config);
    online.learner.epochs_per_trajectory = 10;
    let report = delan::control::run_online(&online, &catalog)?;
    std::fs::remove_dir_all(&dir)?;
    let (reload_diff, predictor_diff) = (max_diff(&want, &again), max_diff(&want, &fast));
    println!(
        "{}",
        serde_json::json!({
            "prior": "rayleigh",
            "test_torque_mse": metrics.torque_mse,
            "test_damping_mean_square": metrics.non_conservative.map(|n| n.mean_square),
            "reloaded_max_abs_diff": reload_diff,
            "predictor_max_abs_diff": predictor_diff,
            "online_tracking_error": report.test.tracking_error,
        })
    );
    // CI runs this example: a mismatch must fail it, not just print.
    // "Learned": well below the torque's own mean square (what predicting zero scores).
    let zero_mse = test.tau.iter().map(|t| t * t).sum::<f64>() / test.len() as f64;
    if reload_diff != 0.0
        || predictor_diff > 1e-10
        || !report.test.tracking_error.is_finite()
        || !metrics.torque_mse.is_finite()
        || metrics.torque_mse >= 0.05 * zero_mse
    {
        anyhow::bail!(
            "custom prior: reload {reload_diff}, predictor {predictor_diff}, tracking {}, test MSE {} (zero predictor {zero_mse})",
            report.test.tracking_error,
            metrics.torque_mse
        );
    }
    Ok(())
}
