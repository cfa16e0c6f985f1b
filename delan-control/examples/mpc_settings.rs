//! How the MPPI settings of `delan reproduce`'s `mpc` experiment were chosen: the plant's
//! own rigid-body model (ABA) tracks one of the robot's cosines (two-link cos_4, the WAM's
//! cos_3 with its wrist locked) for DURATION seconds under each candidate setting, before
//! any learned model ran. A setting is `noise,samples,iterations,temperature,correlation,
//! effort_weight[,horizon[,warmup]]`, the noise a factor on each joint's torque standard
//! deviation along the reference.
//!
//! ```text
//! cargo run --release -p delan-control --example mpc_settings -- two-link 2 0.2,64,2,0.05,0.5,1e-4
//! ```
use delan_control::mpc::{track, Mppi, MppiConfig};
use delan_control::rigid_step::RigidStep;
use delan_control::Catalog;
use delan_sim::{Simulator, SimulatorConfig};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        eprintln!("usage: mpc_settings ROBOT DURATION SETTING...");
        std::process::exit(2);
    }
    let name = args[1].as_str();
    let duration: f64 = args[2].parse().expect("DURATION in seconds");
    let mut robot = Catalog::builtin().robot(name).expect("a robot").clone();
    let cosine = if name == "wam7" {
        for j in ["wam_j5", "wam_j6", "wam_j7"] {
            robot.urdf.options = std::mem::take(&mut robot.urdf.options).lock(j);
        }
        "cos_3"
    } else {
        "cos_4"
    };
    let model = robot.model().expect("the robot's model");
    let reference = robot
        .cosine(cosine, 0.1, &model)
        .and_then(|s| s.exact_reference(duration, 0.01))
        .expect("the reference");
    let n = model.nv();
    let mut data = delan_sim::Data::new(&model);
    let mut tau = vec![Vec::new(); n];
    for i in 0..reference.len() {
        let (q, qd, qdd) = reference.state(i);
        let t = delan_sim::rnea(&model, &mut data, q, qd, qdd).clone();
        for (j, v) in tau.iter_mut().enumerate() {
            v.push(t[j]);
        }
    }
    let std: Vec<f64> = tau
        .iter()
        .map(|v| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64;
            var.sqrt().max(1e-3)
        })
        .collect();
    println!("torque std along {cosine}: {std:?}");
    let limits: Vec<f64> = model.joints().iter().map(|j| j.effort).collect();
    for setting in &args[3..] {
        let f: Vec<f64> = setting
            .split(',')
            .map(|x| x.parse().expect("a number"))
            .collect();
        let cfg = MppiConfig {
            samples: f[1] as usize,
            iterations: f[2] as usize,
            temperature: f[3],
            correlation: f[4],
            effort_weight: f[5],
            horizon: f.get(6).map_or(25, |h| *h as usize),
            warmup: f.get(7).map_or(20, |w| *w as usize),
            ..MppiConfig::default()
        };
        let sigma: Vec<f64> = std.iter().map(|s| f[0] * s).collect();
        let mut plant = Simulator::new(model.clone(), SimulatorConfig::new(0.002)).expect("plant");
        let mut mppi = Mppi::new(&cfg, &sigma, &limits, 0).expect("settings");
        let r = track(
            &mut plant,
            &mut RigidStep::new(model.clone()),
            &mut mppi,
            &reference,
            0,
        )
        .expect("tracking");
        println!(
            "{setting}: error {:?} rad^2, control cost {:?} (N m)^2, {:.2} ms per plan",
            r.q_mse, r.effort, r.plan_ms
        );
    }
}
