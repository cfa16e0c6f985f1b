//! The floor of the rollout-error table: the two-link arm's true rigid-body model (delan-sim's
//! ABA on `two_link_arm.urdf`, which reproduces the character data's torques to 5e-15) replayed
//! through the same windows, integrator and step as `delan eval --rollout`, so that a learned
//! model's rollout error can be read against what the data's own sampling (dt = 0.04 s,
//! finite-difference velocities) and the arm's chaos allow.
//!
//! `cargo run --release -p delan-control --example rollout_truth -- [DATA] [STEPS] [STRIDE]
//! [INTEGRATOR]`, defaults: data/character_data.npz 100 5 rk4, test characters e, q, v.
use delan_control::rigid_step::RigidStep;
use delan_core::dataset::TrajectoryDataset;
use delan_core::rollout::{evaluate_rollouts, RolloutOptions};
use delan_sim::{model_from_str, robots::TWO_LINK_URDF, UrdfOptions};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let data = args
        .first()
        .map_or("data/character_data.npz", String::as_str);
    let steps = args.get(1).map_or(Ok(100), |s| s.parse())?;
    let stride = args.get(2).map_or(Ok(5), |s| s.parse())?;
    let integrator = args.get(3).map_or(Ok(Default::default()), |s| s.parse())?;
    let ds = TrajectoryDataset::load_npz(data)?;
    let (_, test) = ds.split_by_labels(&["e", "q", "v"])?;
    let mut truth = RigidStep::new(model_from_str(TWO_LINK_URDF, &UrdfOptions::new())?);
    let opts = RolloutOptions {
        steps,
        stride,
        integrator,
        dt: None,
    };
    let m = evaluate_rollouts(&mut truth, &test, &opts)?;
    println!("{}", serde_json::to_string(&m)?);
    Ok(())
}
