//! The plant contract (`delan_control::plant::Plant`) through a second implementation, a
//! plant with transport delay: the controller drives any plant the same way, the delay
//! arrives exactly as stated, and a payload changes the simulated robot mid-run.
use delan_control::controller::{Active, Controller, Execution, ExecutionMeta, Phase, Timing};
use delan_control::feedforward::Zero;
use delan_control::plant::{Delayed, Plant};
use delan_control::trajectory::Reference;
use delan_control::Catalog;
use delan_control::{run_online_with, Hooks, ModelKind, OnlineConfig, TrajectoryKind};
use delan_sim::{Simulator, SimulatorConfig};
use std::sync::{Arc, Mutex};

const DT: f64 = 1.0 / 500.0;

fn two_link_sim() -> Simulator {
    let model = Catalog::builtin()
        .robot("two-link")
        .unwrap()
        .model()
        .unwrap();
    Simulator::new(model, SimulatorConfig::new(DT)).unwrap()
}

/// cos_0 at 1x for `seconds` on the 500 Hz grid.
fn cosine(seconds: f64) -> Reference {
    let catalog = Catalog::builtin();
    let robot = catalog.robot("two-link").unwrap();
    let model = robot.model().unwrap();
    robot
        .cosine("cos_0", 0.1, &model)
        .unwrap()
        .reference(seconds, DT)
        .unwrap()
}

/// PD alone (zero feed-forward) on `plant` along `r`, in lockstep.
fn run_pd(plant: impl Plant + 'static, r: &Reference) -> Execution {
    let gains = Catalog::builtin()
        .robot("two-link")
        .unwrap()
        .gains()
        .unwrap();
    let mut ctl = Controller::new(plant, gains, 200.0).unwrap();
    let timing = Timing {
        realtime: false,
        deadline: None,
    };
    let meta = ExecutionMeta {
        index: 0,
        phase: Phase::Test,
        iteration: 0,
    };
    ctl.execute(r, &mut Active::Fixed(Box::new(Zero)), None, timing, meta)
        .unwrap()
}

#[test]
fn zero_delay_is_the_plant_itself_bit_for_bit() {
    let r = cosine(1.0);
    let plain = run_pd(two_link_sim(), &r);
    let delayed = run_pd(Delayed::new(two_link_sim(), 0), &r);
    // Everything but the feed-forward calls' wall-clock durations.
    let motion = |e: &Execution| {
        [&e.q, &e.qd, &e.qdd, &e.tau, &e.tau_ff]
            .map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
    };
    assert_eq!(motion(&plain), motion(&delayed));
    assert!(!plain.q.is_empty());
}

#[test]
fn delayed_torque_arrives_exactly_k_periods_late() {
    let k = 3;
    let mut p = Delayed::new(two_link_sim(), k);
    p.reset(&[0.1, -0.2], &[0.0, 0.0]).unwrap();
    let written: Vec<[f64; 2]> = (0..10).map(|j| [j as f64 + 1.0, -(j as f64)]).collect();
    for (j, tau) in written.iter().enumerate() {
        let applied = p.step(tau).unwrap().tau.clone();
        let expect = if j < k { [0.0, 0.0] } else { written[j - k] };
        assert_eq!(applied, expect, "period {j}");
    }
    // A reset empties the pipe: the first k periods after it apply zero again.
    p.reset(&[0.0, 0.0], &[0.0, 0.0]).unwrap();
    assert_eq!(p.step(&[5.0, 5.0]).unwrap().tau, vec![0.0, 0.0]);
    assert!(
        p.step(&[1.0]).is_err(),
        "a torque of the wrong length is refused"
    );
}

#[test]
fn transport_delay_degrades_pd_tracking_monotonically() {
    let r = cosine(2.0);
    let errors: Vec<f64> = [0, 5, 20]
        .iter()
        .map(|&k| {
            run_pd(Delayed::new(two_link_sim(), k), &r)
                .tracking_error()
                .0
        })
        .collect();
    assert!(
        errors[0] < errors[1] && errors[1] < errors[2],
        "tracking error over delays 0, 5, 20 periods: {errors:?}"
    );
}

#[test]
fn a_payload_changes_the_simulated_robot_and_a_real_plant_may_refuse() {
    let mut sim = two_link_sim();
    let link2 = |m: &delan_sim::Model| {
        let l = m.link_inertials().iter().find(|l| l.link == "link2");
        l.unwrap().clone()
    };
    let last = link2(sim.model());
    let mut heavy = last.clone();
    heavy.mass *= 2.0;
    let q = [0.3, 0.4];
    let step_qdd = |s: &mut dyn Plant| {
        s.reset(&q, &[0.0, 0.0]).unwrap();
        s.step(&[0.0, 0.0]).unwrap().qdd.clone()
    };
    let before = step_qdd(&mut sim);
    Plant::set_link_inertial(&mut sim, heavy).unwrap();
    let after = step_qdd(&mut sim);
    assert_ne!(before, after, "the added mass changes the free fall");
    // Through the delay wrapper too; and back to the original.
    let mut d = Delayed::new(sim, 2);
    d.set_link_inertial(last).unwrap();
    assert_eq!(step_qdd(&mut d), before);

    /// A plant without a rigid-body model to change, like a real robot's driver.
    struct Fixed(Simulator);
    impl Plant for Fixed {
        fn n_dof(&self) -> usize {
            self.0.n_dof()
        }
        fn dt(&self) -> f64 {
            Plant::dt(&self.0)
        }
        fn effort_limits(&self) -> Vec<f64> {
            self.0.effort_limits()
        }
        fn reset(&mut self, q: &[f64], qd: &[f64]) -> delan_control::Result<()> {
            self.0.reset(q, qd)
        }
        fn feedback(&self) -> (&[f64], &[f64]) {
            self.0.feedback()
        }
        fn step(&mut self, tau: &[f64]) -> delan_control::Result<&delan_sim::Sample> {
            Plant::step(&mut self.0, tau)
        }
    }
    let mut f = Fixed(two_link_sim());
    let link = f.0.model().link_inertials()[0].clone();
    let err = f.set_link_inertial(link).unwrap_err().to_string();
    assert!(err.contains("cannot change link"), "{err}");
}

#[test]
fn before_pass_sees_every_pass_and_the_test_phase_and_can_load_the_robot() {
    let cfg = |model| OnlineConfig {
        trajectories: TrajectoryKind::Cosine,
        train: vec!["cos_0".into()],
        test: vec!["cos_1".into()],
        model,
        iterations: 3,
        cosine_duration: 1.0,
        ..OnlineConfig::default()
    };
    let passes = Arc::new(Mutex::new(Vec::new()));
    let seen = passes.clone();
    let hooks = Hooks {
        before_pass: Some(Box::new(move |pass, plant| {
            seen.lock().unwrap().push(pass);
            // The outer link's mass doubled from the test phase on.
            if pass == 1 {
                let links = plant.model().unwrap().link_inertials();
                let mut l = links.iter().find(|l| l.link == "link2").unwrap().clone();
                l.mass *= 2.0;
                plant.set_link_inertial(l)?;
            }
            Ok(())
        })),
        ..Hooks::default()
    };
    let loaded = run_online_with(&cfg(ModelKind::Rne), &Catalog::builtin(), hooks).unwrap();
    // A fixed model runs one training pass, then the test phase (pass index 1).
    assert_eq!(*passes.lock().unwrap(), vec![0, 1]);
    let unloaded =
        run_online_with(&cfg(ModelKind::Rne), &Catalog::builtin(), Hooks::default()).unwrap();
    // RNE knows nothing of the payload: the training pass is the same, the test worse.
    assert_eq!(loaded.train_history, unloaded.train_history);
    assert!(
        loaded.test.tracking_error > unloaded.test.tracking_error,
        "with payload {} vs without {}",
        loaded.test.tracking_error,
        unloaded.test.tracking_error
    );
}
