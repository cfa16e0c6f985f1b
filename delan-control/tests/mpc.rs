//! MPPI (thesis 5.7's model-predictive controller) on the simulated two-link arm: with the
//! plant's own rigid-body model it tracks a cosine closely, a model five times too heavy
//! tracks far worse, a model that always fails is a planning failure at every step (never
//! a crash), and a run is a function of its seed.
use delan_control::mpc::{track, Mppi, MppiConfig, TrackReport};
use delan_control::rigid_step::RigidStep;
use delan_control::Catalog;
use delan_core::rollout::ForwardStep;
use delan_sim::{Simulator, SimulatorConfig};

fn setup() -> (delan_sim::Model, delan_control::trajectory::Reference) {
    let robot = Catalog::builtin().robot("two-link").unwrap().clone();
    let model = robot.model().unwrap();
    let spec = robot.cosine("cos_4", 0.1, &model).unwrap();
    (model, spec.exact_reference(2.0, 0.01).unwrap())
}

/// The quick profile's two-link controller.
fn cfg() -> MppiConfig {
    MppiConfig {
        samples: 64,
        iterations: 2,
        temperature: 0.05,
        ..MppiConfig::default()
    }
}

fn run(model: &mut dyn ForwardStep, seed: u64) -> TrackReport {
    let (truth, reference) = setup();
    let mut plant = Simulator::new(truth, SimulatorConfig::new(0.002)).unwrap();
    let mut mppi = Mppi::new(&cfg(), &[5.6, 2.2], &[0.0, 0.0], seed).unwrap();
    track(&mut plant, model, &mut mppi, &reference, 10).unwrap()
}

/// The true arm's accelerations divided by 5: a model that believes every inertia (and
/// gravity, and friction) five times its size relative to the torque. Re-planning every
/// period absorbs a slowly varying bias such as a missing gravity term (measured: a model
/// without gravity tracked as well as the true one), but not a wrong response to torque.
struct Heavy {
    inner: RigidStep,
}

impl ForwardStep for Heavy {
    fn n_dof(&self) -> usize {
        2
    }
    fn accelerations(
        &mut self,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        qdd: &mut [f64],
    ) -> delan_core::Result<()> {
        self.inner.accelerations(q, qd, tau, qdd)?;
        qdd.iter_mut().for_each(|a| *a /= 5.0);
        Ok(())
    }
}

#[test]
fn the_true_model_tracks_and_a_model_five_times_too_heavy_does_not() {
    let (truth, _) = setup();
    let exact = run(&mut RigidStep::new(truth.clone()), 0);
    let blind = run(
        &mut Heavy {
            inner: RigidStep::new(truth.clone()),
        },
        0,
    );
    eprintln!("true model {exact:?}\n5x too heavy {blind:?}");
    let e = exact.q_mse.expect("the true model does not diverge");
    assert!(e < 5e-3, "tracking error with the true model {e} rad^2");
    assert_eq!(exact.plan_failures, 0);
    let b = blind.q_mse.unwrap_or(f64::INFINITY);
    assert!(b > 3.0 * e, "5x too heavy {b} vs {e}");
    // A function of its seed (up to the measured planning time), and of nothing else.
    let mut again = run(&mut RigidStep::new(truth.clone()), 0);
    again.plan_ms = exact.plan_ms;
    assert_eq!(again, exact);
    let other = run(&mut RigidStep::new(truth), 1);
    assert_ne!(other.q_mse, exact.q_mse);
}

/// A model that refuses every state: each control step is a planning failure, the plan
/// (zero torque) is kept, and the run ends as the plant falls, reported, not raised.
#[test]
fn a_model_that_always_fails_is_a_planning_failure_at_every_step() {
    struct Broken;
    impl ForwardStep for Broken {
        fn n_dof(&self) -> usize {
            2
        }
        fn accelerations(
            &mut self,
            _: &[f64],
            _: &[f64],
            _: &[f64],
            _: &mut [f64],
        ) -> delan_core::Result<()> {
            Err(delan_core::Error::Numerical {
                what: "test".into(),
                reason: "always".into(),
            })
        }
    }
    let r = run(&mut Broken, 0);
    assert_eq!(r.plan_failures, r.control_steps, "{r:?}");
    assert!(r.control_steps > 0);
    assert_eq!(r.effort, Some(0.0));
}

#[test]
fn bad_settings_are_refused_by_name() {
    for (bad, field) in [
        (
            MppiConfig {
                samples: 1,
                ..cfg()
            },
            "samples",
        ),
        (MppiConfig { dt: 0.0, ..cfg() }, "dt"),
        (
            MppiConfig {
                correlation: 1.0,
                ..cfg()
            },
            "correlation",
        ),
        (
            MppiConfig {
                horizon: 0,
                ..cfg()
            },
            "horizon",
        ),
    ] {
        let e = Mppi::new(&bad, &[1.0, 1.0], &[0.0, 0.0], 0).err().unwrap();
        assert!(e.to_string().contains(field), "{e}");
    }
    let e = Mppi::new(&cfg(), &[1.0, 0.0], &[0.0, 0.0], 0)
        .err()
        .unwrap();
    assert!(e.to_string().contains("noise scale"), "{e}");
}
