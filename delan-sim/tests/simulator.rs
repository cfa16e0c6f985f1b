//! Kinematics, model options, friction, integrators and sensor noise.
mod common;

use delan_sim::{
    aba, crba, frame_placement, gravity, model_from_str, robots, Data, Friction, Integrator,
    SensorNoise, Simulator, SimulatorConfig, Stribeck, UrdfOptions,
};

#[test]
fn two_link_tip_follows_the_planar_arm_formula() {
    // Links of 3.27 m along +y, rotating about +x: tip = l (cos q1 + cos(q1+q2)) y
    // + l (sin q1 + sin(q1+q2)) z.
    let model = common::bundled("two-link").unwrap();
    let mut data = Data::new(&model);
    let l = 3.27;
    for q in [[0.0, 0.0], [0.4, -1.1], [2.0, 0.7], [-3.0, 3.0]] {
        let tip = frame_placement(&model, &mut data, &q, "tip").unwrap();
        let y = l * (q[0].cos() + (q[0] + q[1]).cos());
        let z = l * (q[0].sin() + (q[0] + q[1]).sin());
        assert!((tip.translation - nalgebra::Vector3::new(0.0, y, z)).norm() < 1e-14);
        // The tip frame turns with the arm: its y axis points along the second link.
        let dir = tip.rotation.column(1);
        assert!((dir[1] - (q[0] + q[1]).cos()).abs() < 1e-14);
        assert!((dir[2] - (q[0] + q[1]).sin()).abs() < 1e-14);
    }
    assert!(frame_placement(&model, &mut data, &[0.0, 0.0], "nope").is_none());
}

#[test]
fn every_link_is_a_frame() {
    let model = common::bundled("panda").unwrap();
    for name in [
        "panda_link0",
        "panda_link7",
        "panda_link8",
        "panda_hand",
        "panda_hand_tcp",
        "panda_leftfinger",
    ] {
        assert!(model.frame_index(name).is_some(), "{name}");
    }
    assert_eq!(model.nv(), 7);
    // The hand and fingers are merged into link 7: its mass is link7 + hand + 2 fingers.
    let m7 = model.inertias()[7].mass;
    assert!((m7 - (0.735522 + 0.73 + 2.0 * 0.015)).abs() < 1e-12, "{m7}");
}

#[test]
fn locking_a_joint_removes_its_row_and_column() {
    // Lock wam_j3 at 0.7: the reduced model's M and g are the full model's with row/column 3
    // removed, evaluated at q3 = 0.7.
    let full = common::bundled("wam7").unwrap();
    let locked = model_from_str(
        robots::WAM7_URDF,
        &UrdfOptions::new().lock_at("wam_j3", 0.7),
    )
    .unwrap();
    assert_eq!(locked.nv(), 6);
    assert!(locked.joint_index("wam_j3").is_none());
    let mut df = Data::new(&full);
    let mut dl = Data::new(&locked);
    let ql = [0.3, -0.5, 1.2, 0.1, -0.4, 0.9];
    let qf = [0.3, -0.5, 0.7, 1.2, 0.1, -0.4, 0.9];
    let keep = [0, 1, 3, 4, 5, 6];
    let mf = crba(&full, &mut df, &qf).clone();
    let ml = crba(&locked, &mut dl, &ql).clone();
    let gf = gravity(&full, &mut df, &qf).clone();
    let gl = gravity(&locked, &mut dl, &ql).clone();
    for (a, &i) in keep.iter().enumerate() {
        assert!((gl[a] - gf[i]).abs() < 1e-12);
        for (b, &j) in keep.iter().enumerate() {
            assert!((ml[(a, b)] - mf[(i, j)]).abs() < 1e-12);
        }
    }
    // Locking an already fixed joint changes nothing.
    let again = model_from_str(
        robots::PANDA_URDF,
        &UrdfOptions::new().lock("panda_finger_joint1"),
    )
    .unwrap();
    assert_eq!(again, common::bundled("panda").unwrap());
}

#[test]
fn base_link_choice_and_gravity() {
    let from_world = common::bundled("two-link").unwrap();
    let from_base = model_from_str(
        robots::TWO_LINK_URDF,
        &UrdfOptions::new().base_link("base_link"),
    )
    .unwrap();
    assert_eq!(from_world.base_link(), "world");
    assert_eq!(from_base.base_link(), "base_link");
    let mut d1 = Data::new(&from_world);
    let mut d2 = Data::new(&from_base);
    let q = [0.3, -0.8];
    assert_eq!(
        gravity(&from_world, &mut d1, &q),
        gravity(&from_base, &mut d2, &q)
    );
    // Modelling from link1 leaves one joint.
    let sub = model_from_str(
        robots::TWO_LINK_URDF,
        &UrdfOptions::new().base_link("link1"),
    )
    .unwrap();
    assert_eq!(sub.joint_names(), ["joint2"]);

    let g3 = common::bundled("two-link-g3").unwrap();
    assert_eq!(g3.gravity(), nalgebra::Vector3::new(0.0, 0.0, -3.0));
    // Gravity torque is linear in gravity.
    let mut d = Data::new(&g3);
    let a = gravity(&g3, &mut d, &q).clone();
    let g981 = g3
        .clone()
        .with_gravity(nalgebra::Vector3::new(0.0, 0.0, -9.81));
    let b = gravity(&g981, &mut d, &q).clone();
    assert!((a * 9.81 - b * 3.0).amax() < 1e-12);
    // Arm horizontal at q = 0: holding it takes m g r summed over the links, positive.
    let h = gravity(&g3, &mut d, &[0.0, 0.0]).clone();
    let expect1 = 3.0 * (0.75 * 0.5 + 0.5 * 2.0);
    assert!((h[0] - expect1).abs() < 1e-12, "{h}");
}

#[test]
fn urdf_dynamics_tags_become_friction() {
    let model = common::branched();
    let j = &model.joints()[0];
    assert_eq!((j.damping, j.friction), (0.5, 0.2));
    let f = Friction::from_model(&model);
    let tau = f.torque(&[0.3, 0.0, 0.0, 0.0, 0.0]);
    assert!((tau[0] - (0.5 * 0.3 + 0.2 * (0.3f64 / f.velocity_eps).tanh())).abs() < 1e-15);
    assert_eq!(&tau[1..], &[0.0; 4]);
    // Smooth through zero: no jump, odd.
    let up = f.torque(&[1e-9, 0.0, 0.0, 0.0, 0.0])[0];
    let down = f.torque(&[-1e-9, 0.0, 0.0, 0.0, 0.0])[0];
    assert!(up.abs() < 1e-6 && (up + down).abs() < 1e-18);
}

/// The Stribeck term: static friction `mu + s` just off rest, decaying to Coulomb's `mu`
/// with speed as exp(-(qd / v_s)^2); odd in qd; checked against the formula written out.
#[test]
fn stribeck_friction_is_higher_near_rest_and_decays_to_coulomb() {
    let f = Friction {
        viscous: vec![0.1, 0.0],
        coulomb: vec![0.5, 0.2],
        velocity_eps: 1e-3,
        stribeck: Some(Stribeck {
            levels: vec![0.5, 0.0],
            velocity: 0.1,
        }),
    };
    let at = |v: f64| f.torque(&[v, v]);
    // Just off rest (tanh ~ 1, exp ~ 1): the static level mu + s.
    assert!(
        (at(0.01)[0] - (0.1 * 0.01 + (0.5 + 0.5 * (-0.01f64).exp()) * 10f64.tanh())).abs() < 1e-15
    );
    assert!((at(0.01)[0] - 1.0).abs() < 0.01);
    // Far above v_s the excess is gone: viscous + Coulomb.
    assert!((at(1.0)[0] - (0.1 + 0.5)).abs() < 1e-12);
    // A joint without a level is plain Coulomb; the term is odd in qd.
    assert!((at(0.05)[1] - 0.2 * 50f64.tanh()).abs() < 1e-15);
    assert_eq!(at(-0.05)[0], -at(0.05)[0]);
    // The dip: friction falls from the static level before viscous friction raises it.
    assert!(at(0.3)[0] < at(0.02)[0]);
    // The simulator refuses levels of the wrong length or a bad velocity.
    let model = common::bundled("two-link").unwrap();
    let mut bad = f.clone();
    bad.stribeck.as_mut().unwrap().levels.pop();
    assert!(Simulator::new(model.clone(), SimulatorConfig::new(1e-3).friction(bad)).is_err());
    let mut bad = f.clone();
    bad.stribeck.as_mut().unwrap().velocity = 0.0;
    let e = Simulator::new(model, SimulatorConfig::new(1e-3).friction(bad))
        .err()
        .unwrap();
    assert!(e.to_string().contains("Stribeck velocity"), "{e}");
}

#[test]
fn friction_makes_the_plant_lose_energy_and_shows_in_measured_qdd() {
    let model = common::bundled("two-link").unwrap();
    let friction = Friction {
        viscous: vec![0.05, 0.02],
        coulomb: vec![0.01, 0.01],
        velocity_eps: 1e-2,
        stribeck: None,
    };
    let mut sim = Simulator::new(
        model.clone(),
        SimulatorConfig::new(1e-3).friction(friction.clone()),
    )
    .unwrap();
    sim.set_state(&[0.5, -0.3], &[1.0, -2.0]).unwrap();
    let mut data = Data::new(&model);
    let sample = sim.step(&[0.0, 0.0]).unwrap().clone();
    let tf = friction.torque(&[1.0, -2.0]);
    let want = aba(
        &model,
        &mut data,
        &[0.5, -0.3],
        &[1.0, -2.0],
        &[-tf[0], -tf[1]],
    )
    .clone();
    assert!((want[0] - sample.qdd[0]).abs() < 1e-12 && (want[1] - sample.qdd[1]).abs() < 1e-12);
    let mut e = sim.energy();
    for _ in 0..20 {
        for _ in 0..100 {
            sim.step(&[0.0, 0.0]).unwrap();
        }
        let now = sim.energy();
        assert!(now < e, "energy rose from {e} to {now}");
        e = now;
    }
}

fn final_state(integrator: Integrator, dt: f64, t: f64) -> Vec<f64> {
    let model = common::bundled("two-link-g3").unwrap();
    let mut sim = Simulator::new(model, SimulatorConfig::new(dt).integrator(integrator)).unwrap();
    sim.set_state(&[0.3, 0.5], &[0.0, -0.5]).unwrap();
    let steps = (t / dt).round() as usize;
    for _ in 0..steps {
        sim.step(&[0.2, -0.1]).unwrap();
    }
    sim.q().iter().chain(sim.qd()).copied().collect()
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn integrators_converge_at_their_order() {
    let reference = final_state(Integrator::Rk4, 1e-4, 1.0);
    let rk_a = dist(&final_state(Integrator::Rk4, 2e-2, 1.0), &reference);
    let rk_b = dist(&final_state(Integrator::Rk4, 1e-2, 1.0), &reference);
    assert!(
        rk_a / rk_b > 12.0,
        "RK4 error ratio {} ({rk_a:e} / {rk_b:e})",
        rk_a / rk_b
    );
    let eu_a = dist(
        &final_state(Integrator::SemiImplicitEuler, 2e-3, 1.0),
        &reference,
    );
    let eu_b = dist(
        &final_state(Integrator::SemiImplicitEuler, 1e-3, 1.0),
        &reference,
    );
    let ratio = eu_a / eu_b;
    assert!(
        (1.6..2.5).contains(&ratio),
        "Euler error ratio {ratio} ({eu_a:e} / {eu_b:e})"
    );
    assert!(eu_b < 1e-2);
}

#[test]
fn samples_are_the_state_at_the_start_of_the_step() {
    let model = common::bundled("wam7").unwrap();
    let mut data = Data::new(&model);
    let mut sim = Simulator::new(model.clone(), SimulatorConfig::new(2e-3)).unwrap();
    let q0 = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7];
    let qd0 = [0.0, -0.1, 0.2, 0.0, 0.1, 0.0, 0.3];
    let tau = [1.0, 2.0, 0.5, 0.0, -0.2, 0.1, 0.0];
    sim.set_state(&q0, &qd0).unwrap();
    let s = sim.step(&tau).unwrap().clone();
    assert_eq!(s.t, 0.0);
    assert_eq!(s.q, q0);
    assert_eq!(s.qd, qd0);
    assert_eq!(s.tau, tau);
    let qdd = aba(&model, &mut data, &q0, &qd0, &tau).clone();
    assert_eq!(s.qdd, qdd.as_slice());
    assert_eq!(sim.time(), 2e-3);
    assert_ne!(sim.q(), q0);
}

fn noisy_run(seed: u64) -> (Vec<f64>, Vec<f64>) {
    let model = common::bundled("two-link").unwrap();
    let noise = SensorNoise {
        q_std: 1e-3,
        qd_std: 2e-2,
        qdd_std: 0.5,
        seed,
    };
    let mut clean = Simulator::new(model.clone(), SimulatorConfig::new(1e-3)).unwrap();
    let mut noisy = Simulator::new(model, SimulatorConfig::new(1e-3).noise(noise)).unwrap();
    let mut q_err = Vec::new();
    let mut rest = Vec::new();
    for k in 0..5000 {
        let tau = [0.3 * (k as f64 * 1e-3).sin(), 0.1];
        let c = clean.step(&tau).unwrap().clone();
        let n = noisy.step(&tau).unwrap();
        for i in 0..2 {
            q_err.push(n.q[i] - c.q[i]);
            rest.push((n.qd[i] - c.qd[i]) / 2e-2);
            rest.push((n.qdd[i] - c.qdd[i]) / 0.5);
        }
    }
    // Noise is on the measurements only: the true trajectories are identical.
    assert_eq!(noisy.q(), clean.q());
    assert_eq!(noisy.qd(), clean.qd());
    (q_err, rest)
}

#[test]
fn sensor_noise_is_seeded_gaussian_with_the_given_spread() {
    let (a, ra) = noisy_run(11);
    let (b, _) = noisy_run(11);
    let (c, _) = noisy_run(12);
    assert_eq!(a, b, "same seed, same noise");
    assert_ne!(a, c, "other seed, other noise");
    let std = |x: &[f64]| {
        let m = x.iter().sum::<f64>() / x.len() as f64;
        (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / x.len() as f64).sqrt()
    };
    let mean = a.iter().sum::<f64>() / a.len() as f64;
    assert!(mean.abs() < 1e-4, "mean {mean}");
    assert!(
        (std(&a) / 1e-3 - 1.0).abs() < 0.05,
        "q noise std {}",
        std(&a)
    );
    assert!(
        (std(&ra) - 1.0).abs() < 0.05,
        "qd/qdd noise std {}",
        std(&ra)
    );
}
