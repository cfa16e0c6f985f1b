//! The `delan` command line end to end: train, eval, and what bad input gets.
mod common;
use common::{delan, json, DATA};

use candle_core::{Device, Tensor};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Output;

fn tmp(name: &str) -> PathBuf {
    common::scratch("cli", name)
}

fn finite(v: &Value) -> bool {
    v.as_f64().is_some_and(f64::is_finite)
}

const SMALL: [&str; 8] = [
    "--width", "16", "--epochs", "15", "--batch", "256", "--lr", "3e-3",
];

#[test]
fn train_then_eval_reports_every_metric() {
    let dir = tmp("train");
    let ck = dir.join("ck");
    let mut args = vec![
        "train",
        "--data",
        DATA,
        "--out",
        ck.to_str().unwrap(),
        "--json",
    ];
    args.extend(SMALL);
    let r = json(&delan(&args));
    for k in [
        "torque_mse",
        "inertial_mse",
        "coriolis_mse",
        "gravity_mse",
        "power_mse",
    ] {
        assert!(finite(&r["test"][k]), "test.{k} = {}", r["test"][k]);
    }
    assert_eq!(r["epochs"], 15);
    assert_eq!(r["loss_history"].as_array().unwrap().len(), 15);
    assert!(finite(&r["train_seconds"]) && r["samples_per_second"].as_f64().unwrap() > 0.0);
    // Dataset order, not command-line order.
    assert_eq!(r["split"]["test"], serde_json::json!(["e", "v", "q"]));
    assert_eq!(r["test"]["samples"], 454);
    assert!(ck.join("config.json").exists() && ck.join("model.safetensors").exists());

    let e = json(&delan(&[
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--data",
        DATA,
        "--test",
        "e,q,v",
        "--json",
    ]));
    let (a, b) = (
        r["test"]["torque_mse"].as_f64().unwrap(),
        e["test"]["torque_mse"].as_f64().unwrap(),
    );
    assert!((a - b).abs() <= 1e-12 * a, "train said {a}, eval says {b}");
}

/// `--fit combined` trains the forward model too: its test acceleration error beats the
/// inverse-only fit's at the same budget; `eval --rollout` replays windows through it, with
/// errors that grow with the horizon, and matches the training's forward error; the FF-NN
/// under a forward fit is a forward model of its own.
#[test]
fn forward_fit_and_rollouts() {
    let dir = tmp("forward");
    let train = |fit: &str| -> Value {
        let ck = dir.join(fit);
        let mut args = vec![
            "train",
            "--data",
            DATA,
            "--out",
            ck.to_str().unwrap(),
            "--json",
            "--fit",
            fit,
            "--loss",
            "normalized",
            "--dtype",
            "f64",
        ];
        args.extend(SMALL);
        json(&delan(&args))
    };
    let (inv, comb) = (train("inverse"), train("combined"));
    let acc = |r: &Value| r["forward"]["test"]["acceleration_mse"].as_f64().unwrap();
    assert!(
        acc(&comb) < acc(&inv),
        "combined {} vs inverse {}",
        acc(&comb),
        acc(&inv)
    );
    assert_eq!(comb["training"]["fit"], "combined");
    assert!(
        inv["training"].get("fit").is_none(),
        "the default is not written"
    );
    let ck = dir.join("combined");
    let e = json(&delan(&[
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--data",
        DATA,
        "--test",
        "e,q,v",
        "--rollout",
        "12",
        "--rollout-stride",
        "4",
        "--integrator",
        "symplectic-euler",
        "--json",
    ]));
    let (a, b) = (
        acc(&comb),
        e["forward"]["test"]["acceleration_mse"].as_f64().unwrap(),
    );
    assert!((a - b).abs() <= 1e-12 * a, "train said {a}, eval says {b}");
    let r = &e["rollout"];
    assert_eq!(r["integrator"], "symplectic-euler");
    let h = r["horizons"].as_array().unwrap();
    assert_eq!(
        h.iter()
            .map(|h| h["steps"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        vec![1, 10, 12]
    );
    let q: Vec<f64> = h.iter().map(|h| h["q_mse"].as_f64().unwrap()).collect();
    assert!(q[0] < q[1] && q[1] < q[2], "position errors {q:?}");
    // Windows: (len - 12) / 4 rounded up, for each of e (135 samples), q (172), v (147).
    let windows: u64 = [135u64, 172, 147]
        .iter()
        .map(|l| (l - 12).div_ceil(4))
        .sum();
    assert_eq!(r["windows"].as_u64().unwrap(), windows);

    // The FF-NN under a forward fit is a forward model (q, qd, tau) -> qdd: no torque
    // metrics, a forward error, rollouts; combined needs both maps, which it has not.
    let ff = dir.join("ff");
    let mut args = vec![
        "train",
        "--data",
        DATA,
        "--out",
        ff.to_str().unwrap(),
        "--model",
        "ffnn",
        "--fit",
        "forward",
        "--json",
    ];
    args.extend(SMALL);
    let r = json(&delan(&args));
    assert_eq!(r["model"]["model"], "ffnn-forward");
    assert!(r["test"].is_null() && r["train"].is_null(), "{r}");
    assert!(finite(&r["forward"]["test"]["acceleration_mse"]));
    let e = json(&delan(&[
        "eval",
        "--checkpoint",
        ff.to_str().unwrap(),
        "--data",
        DATA,
        "--test",
        "e,q,v",
        "--rollout",
        "10",
        "--json",
    ]));
    assert!(e["test"].is_null());
    assert!(finite(&e["rollout"]["horizons"][1]["q_mse"]), "{e}");
    let ffc = dir.join("ffc");
    let mut args = vec![
        "train",
        "--data",
        DATA,
        "--out",
        ffc.to_str().unwrap(),
        "--model",
        "ffnn",
        "--fit",
        "combined",
    ];
    args.extend(SMALL);
    let out = delan(&args);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("an FF-NN is one or the other"), "{err}");
}

#[test]
fn ffnn_and_random_split_and_missing_ground_truth() {
    let dir = tmp("ffnn");
    let ck = dir.join("ck");
    let mut args = vec![
        "train",
        "--data",
        DATA,
        "--model",
        "ffnn",
        "--train-count",
        "5",
        "--seed",
        "3",
        "--out",
        ck.to_str().unwrap(),
        "--json",
    ];
    args.extend(SMALL);
    let r = json(&delan(&args));
    assert_eq!(r["split"]["train"].as_array().unwrap().len(), 5);
    assert_eq!(r["split"]["test"].as_array().unwrap().len(), 15);
    assert!(finite(&r["test"]["coriolis_mse"]));

    // A dataset without m, c, g: decomposition errors are null, torque error is not.
    let plain = dir.join("plain.npz");
    let d = 0.01;
    let rows = 40;
    let q: Vec<f64> = (0..rows * 2).map(|i| (i as f64 * d).sin()).collect();
    let t = |v: &Vec<f64>| Tensor::from_slice(v, (rows, 2), &Device::Cpu).unwrap();
    Tensor::write_npz(
        &[
            ("x/q", t(&q)),
            ("x/qd", t(&q)),
            ("x/qdd", t(&q)),
            ("x/tau", t(&q)),
        ],
        &plain,
    )
    .unwrap();
    let e = json(&delan(&[
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--data",
        plain.to_str().unwrap(),
        "--json",
    ]));
    assert!(finite(&e["test"]["torque_mse"]));
    for k in ["inertial_mse", "coriolis_mse", "gravity_mse"] {
        assert!(e["test"][k].is_null(), "{k} should be null");
    }
}

fn fails_with(out: &Output, needle: &str) {
    assert!(!out.status.success(), "should fail");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "stderr lacks '{needle}': {err}");
}

#[test]
fn bad_input_exits_non_zero_with_a_clear_message() {
    let dir = tmp("bad");
    let ck = dir.join("ck");
    let cks = ck.to_str().unwrap();
    fails_with(
        &delan(&["train", "--data", "/no/such.npz", "--out", cks]),
        "/no/such.npz",
    );
    fails_with(
        &delan(&["train", "--data", DATA, "--width", "0", "--out", cks]),
        "width",
    );
    fails_with(
        &delan(&["train", "--data", DATA, "--eps=-1", "--out", cks]),
        "eps",
    );
    fails_with(
        &delan(&["train", "--data", DATA, "--test", "e,zz", "--out", cks]),
        "'zz'",
    );
    fails_with(
        &delan(&["train", "--data", DATA, "--prior", "magic", "--out", cks]),
        "unknown prior 'magic' (registered: blackbox-hamiltonian, blackbox-lagrangian, energy, friction, hamiltonian, residual, thesis)",
    );
    fails_with(
        &delan(&["train", "--data", DATA, "--device", "gpu", "--out", cks]),
        "unknown device 'gpu'",
    );
    // The default build has no GPU backend: the device is refused before any training,
    // naming the feature to build with, and no checkpoint is written.
    fails_with(
        &delan(&["train", "--data", DATA, "--device", "cuda:1", "--out", cks]),
        "built without the 'cuda' feature",
    );
    assert!(!Path::new(cks).join("config.json").exists());

    // Torques that overflow f32 once squared: training stops at epoch 1, no checkpoint.
    let huge = dir.join("huge.npz");
    let rows = 64;
    let v: Vec<f64> = (0..rows * 2).map(|i| (i as f64 * 0.1).cos()).collect();
    let tau: Vec<f64> = v.iter().map(|x| x * 1e25).collect();
    let t = |v: &Vec<f64>| Tensor::from_slice(v, (rows, 2), &Device::Cpu).unwrap();
    Tensor::write_npz(
        &[
            ("a/q", t(&v)),
            ("a/qd", t(&v)),
            ("a/qdd", t(&v)),
            ("a/tau", t(&tau)),
            ("b/q", t(&v)),
            ("b/qd", t(&v)),
            ("b/qdd", t(&v)),
            ("b/tau", t(&tau)),
        ],
        &huge,
    )
    .unwrap();
    let out = delan(&[
        "train",
        "--data",
        huge.to_str().unwrap(),
        "--test",
        "b",
        "--epochs",
        "3",
        "--out",
        cks,
    ]);
    fails_with(&out, "epoch 1");
    assert!(
        !Path::new(cks).join("config.json").exists(),
        "a diverged run wrote a checkpoint"
    );

    // A 2-dof checkpoint against a 3-dof dataset.
    let mut args = vec!["train", "--data", DATA, "--out", cks, "--json"];
    args.extend(SMALL);
    json(&delan(&args));
    let three = dir.join("three.npz");
    let w: Vec<f64> = (0..rows * 3).map(|i| (i as f64 * 0.1).sin()).collect();
    let t3 = |v: &Vec<f64>| Tensor::from_slice(v, (rows, 3), &Device::Cpu).unwrap();
    Tensor::write_npz(
        &[
            ("a/q", t3(&w)),
            ("a/qd", t3(&w)),
            ("a/qdd", t3(&w)),
            ("a/tau", t3(&w)),
        ],
        &three,
    )
    .unwrap();
    fails_with(
        &delan(&[
            "eval",
            "--checkpoint",
            cks,
            "--data",
            three.to_str().unwrap(),
        ]),
        "2 joints, expected 3",
    );
}

#[test]
fn online_plant_flags_reach_the_run_and_bad_ones_are_named() {
    let base = [
        "online",
        "--robot",
        "wam7",
        "--trajectories",
        "cosine",
        "--model",
        "rne",
        "--train",
        "cos_0",
        "--test",
        "cos_1",
        "--cosine-duration",
        "0.2",
        "--json",
    ];
    let with = |extra: &[&str]| {
        let mut a = base.to_vec();
        a.extend_from_slice(extra);
        delan(&a)
    };
    let wam = json(&with(&["--plant", "wam-like"]));
    let plant = &wam["config"]["plant"];
    assert_eq!(plant["inertia_perturbation"], 0.1);
    assert_eq!(plant["friction"]["viscous"].as_array().unwrap().len(), 7);
    assert!(finite(&wam["test"]["tracking_error"]));
    let custom = json(&with(&[
        "--plant-inertia-perturbation",
        "0.05",
        "--friction-coulomb",
        "1,1,1,1,0.1,0.1,0.1",
        "--noise",
        "0.001,0.01,0.1",
    ]));
    let plant = &custom["config"]["plant"];
    assert_eq!(plant["inertia_perturbation"], 0.05);
    assert_eq!(plant["friction"]["viscous"][0], 0.0);
    assert_eq!(plant["friction"]["coulomb"][0], 1.0);
    assert_eq!(plant["noise"]["qdd_std"], 0.1);
    fails_with(
        &with(&["--friction-viscous", "1,2"]),
        "plant.friction.viscous has 2 entries",
    );
    fails_with(
        &with(&["--noise", "0.1,0.1"]),
        "noise takes three numbers q, qd, qdd, got 2",
    );
    fails_with(&with(&["--plant", "mars"]), "mars");
    fails_with(
        &with(&["--plant-inertia-perturbation=-1"]),
        "plant.inertia_perturbation",
    );
}

#[test]
fn a_robot_of_your_own_runs_like_the_bundled_one_and_help_lists_the_registry() {
    for cmd in ["online", "dynamics"] {
        let help = String::from_utf8_lossy(&delan(&[cmd, "--help"]).stdout).to_string();
        assert!(
            help.contains("two-link, two-link-g3, wam7, panda"),
            "{cmd}: {help}"
        );
    }
    // The 1 m two-link arm as a URDF file and a profile stating what the registry's
    // two-link-g3 has (gravity 3, its gains and cosines): the same run, to the bit.
    let dir = tmp("own-robot");
    let urdf = dir.join("arm.urdf");
    std::fs::copy(
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../delan-sim/robots/two_link_arm_g3.urdf"
        ),
        &urdf,
    )
    .unwrap();
    let pi = std::f64::consts::PI;
    let profile = dir.join("arm.json");
    let write_profile = |gains: &str| {
        let text = format!(
            r#"{{"name": "my-arm", "gravity": [0, 0, -3], "gains": {gains},
                "cosines": {{"centre": {{"fixed": {{"q0": [-0.3, -0.1],
                    "amplitude": [{}, {}]}}}},
                    "frequencies": [["cos_0", [2, 5]], ["cos_1", [3, 7]]]}}}}"#,
            0.3 * pi,
            0.5 * pi
        );
        std::fs::write(&profile, text).unwrap();
    };
    write_profile(r#"{"kp": [10, 5], "kd": [2, 1]}"#);
    let (u, p) = (urdf.to_str().unwrap(), profile.to_str().unwrap());
    let run = |robot: &[&str]| {
        let mut a = vec![
            "online",
            "--trajectories",
            "cosine",
            "--model",
            "rne",
            "--rne-perturbation",
            "0.2",
            "--train",
            "cos_0",
            "--test",
            "cos_1",
            "--cosine-duration",
            "0.4",
            "--json",
        ];
        a.extend_from_slice(robot);
        delan(&a)
    };
    let mine = json(&run(&["--urdf", u, "--robot-profile", p]));
    let bundled = json(&run(&["--robot", "two-link-g3"]));
    assert_eq!(mine["config"]["robot"], "my-arm");
    assert_eq!(mine["config"]["robot_file"]["urdf"], u);
    assert!(finite(&mine["test"]["tracking_error"]));
    for phase in ["train", "test"] {
        assert_eq!(
            mine[phase]["per_trajectory"],
            bundled[phase]["per_trajectory"]
        );
    }
    // `delan dynamics` takes the profile's loading options (gravity 3 here).
    let cases = dir.join("cases.json");
    std::fs::write(
        &cases,
        r#"{"cases": [{"q": [0.3, -0.4], "v": [0.1, 0.2], "a": [0, 1], "tau_in": [1, 0]}]}"#,
    )
    .unwrap();
    let c = cases.to_str().unwrap();
    let dynamics = |robot: &[&str]| {
        let mut a = vec!["dynamics", "--input", c, "--json"];
        a.extend_from_slice(robot);
        json(&delan(&a))
    };
    let mine = dynamics(&["--urdf", u, "--robot-profile", p]);
    assert_eq!(mine["gravity"][2], -3.0);
    assert_eq!(
        mine["cases"],
        dynamics(&["--robot", "two-link-g3"])["cases"]
    );
    assert_ne!(mine["cases"], dynamics(&["--urdf", u])["cases"]);
    // Without a profile: the URDF's name, and no cosines (nor gains).
    fails_with(
        &run(&["--urdf", u]),
        "robot 'two_link_arm' has no cosine trajectories",
    );
    fails_with(&run(&["--robot-profile", p]), "--urdf");
    fails_with(&run(&["--robot", "wam7", "--urdf", u]), "--urdf");
    fails_with(&run(&["--robot", "r2d2"]), "unknown robot 'r2d2'");
    write_profile(r#"{"kp": [10, 5, 1], "kd": [2, 1, 1]}"#);
    fails_with(
        &run(&["--urdf", u, "--robot-profile", p]),
        "3 / 3 entries, the robot 2 joints",
    );
    write_profile(r#"{"kp": [10, 5]}"#);
    fails_with(
        &run(&["--urdf", u, "--robot-profile", p]),
        "missing field `kd`",
    );
}

#[test]
fn priors_are_named_on_the_command_line_and_their_settings_checked() {
    let listed = json(&delan(&["priors", "--json"]));
    let names: Vec<&str> = listed["priors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "blackbox-hamiltonian",
            "blackbox-lagrangian",
            "energy",
            "friction",
            "hamiltonian",
            "residual",
            "thesis"
        ]
    );
    let help = delan(&["train", "--help"]);
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(
        help.contains("blackbox-hamiltonian, blackbox-lagrangian, energy, friction, hamiltonian, residual, thesis"),
        "{help}"
    );

    let dir = tmp("priors");
    let ck = dir.join("ck");
    let cks = ck.to_str().unwrap();
    let train = |extra: &[&str]| {
        let mut a = vec!["train", "--data", DATA, "--out", cks];
        a.extend_from_slice(extra);
        delan(&a)
    };
    fails_with(
        &train(&[
            "--prior",
            "friction",
            "--prior-config",
            r#"{"stribek_velocity": 0.1}"#,
        ]),
        "unknown field `stribek_velocity`",
    );
    fails_with(
        &train(&[
            "--prior",
            "friction",
            "--prior-config",
            r#"{"coulomb_velocity": 0}"#,
        ]),
        "coulomb_velocity must be finite and positive",
    );
    fails_with(
        &train(&["--prior", "friction", "--prior-config", "[1, 2]"]),
        "must be a JSON object",
    );
    fails_with(
        &train(&["--prior", "blackbox-lagrangian", "--eps", "0.1"]),
        "has no mass-matrix settings: eps does not apply",
    );
    fails_with(
        &train(&["--prior", "energy", "--prior-config", "@/no/such.json"]),
        "/no/such.json",
    );

    // A friction run reports its non-conservative term and its learned coefficients, and a
    // mass-matrix flag reaches the base prior.
    let mut args = vec![
        "--prior",
        "friction",
        "--prior-config",
        r#"{"offset": true}"#,
        "--eps",
        "0.02",
        "--json",
    ];
    args.extend(SMALL);
    let r = json(&train(&args));
    assert_eq!(
        r["model"]["prior"]["config"]["base"]["config"]["mass"]["eps"],
        0.02
    );
    let nc = &r["test"]["non_conservative"];
    assert!(finite(&nc["mean_square"]) && finite(&nc["mse"]), "{nc}");
    assert!(
        finite(&nc["parts"]["friction"]) && finite(&nc["parts"]["offset"]),
        "{nc}"
    );
    assert_eq!(
        r["prior_parameters"]["viscous"].as_array().unwrap().len(),
        2
    );
    let e = json(&delan(&[
        "eval",
        "--checkpoint",
        cks,
        "--data",
        DATA,
        "--json",
    ]));
    assert!(
        finite(&e["test"]["non_conservative"]["parts"]["friction"]),
        "{e}"
    );
    assert_eq!(e["prior_parameters"], r["prior_parameters"]);
    // An existing checkpoint is refused before any work, and replaced with --force.
    fails_with(
        &train(&["--prior", "energy", "--epochs", "100000"]),
        "already exists; pass --force to replace it",
    );
    // A conservative prior has no such entry at all (absent, not zero).
    let mut args = vec!["--prior", "energy", "--force", "--json"];
    args.extend(SMALL);
    let r = json(&train(&args));
    assert!(r["test"].get("non_conservative").is_none());
    fails_with(
        &delan(&["eval", "--checkpoint", cks, "--data", DATA, "--test", "e,e"]),
        "'e' twice",
    );
}

/// `delan bench --only train-step --json` reports the training-step figures the speed issue
/// tracks, each a positive time, with the ratios computed from them; an unknown section is
/// refused naming the sections.
#[test]
fn bench_reports_the_training_step_figures() {
    let v = json(&delan(&[
        "bench",
        "--quick",
        "--only",
        "train-step",
        "--json",
    ]));
    let step = &v["train_step_b512_ms"];
    for key in [
        "2dof_64x2",
        "7dof_64x2",
        "7dof_64x2_ffnn",
        "7dof_64x2_blackbox",
    ] {
        assert!(
            step[key].as_f64().is_some_and(|t| t > 0.0 && t.is_finite()),
            "{key}: {step}"
        );
    }
    let ratio = |a: &str, b: &str| step[a].as_f64().unwrap() / step[b].as_f64().unwrap();
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * y;
    assert!(close(
        step["7dof_64x2_blackbox_over_delan"].as_f64().unwrap(),
        ratio("7dof_64x2_blackbox", "7dof_64x2")
    ));
    assert!(close(
        step["7dof_64x2_delan_over_ffnn"].as_f64().unwrap(),
        ratio("7dof_64x2", "7dof_64x2_ffnn")
    ));
    // Only the asked-for section.
    assert!(v.get("predictor_inverse_us").is_none(), "{v}");
    fails_with(
        &delan(&["bench", "--only", "warp-drive"]),
        "unknown section 'warp-drive'",
    );
}

/// `--learned-joints` trains on those columns only and the checkpoint remembers them: all
/// joints in order is the run without the flag, bit for bit; the joints swapped give a
/// model of the swapped system that `eval` applies to the same columns without being told;
/// bad selections are refused.
#[test]
fn train_learned_joints_selects_columns_and_eval_reapplies_them() {
    let dir = tmp("learned-joints");
    let run = |name: &str, extra: &[&str]| -> Value {
        let ck = dir.join(name);
        let mut args = vec![
            "train",
            "--data",
            DATA,
            "--out",
            ck.to_str().unwrap(),
            "--json",
        ];
        args.extend(SMALL);
        args.extend(extra);
        json(&delan(&args))
    };
    let mse = |v: &Value| v["test"]["torque_mse"].as_f64().unwrap();
    let plain = run("plain", &[]);
    let both = run("both", &["--learned-joints", "0,1"]);
    assert_eq!(plain["test"], both["test"]);
    assert_eq!(both["learned_joints"], serde_json::json!([0, 1]));
    let swapped = run("swapped", &["--learned-joints", "1,0"]);
    assert_ne!(
        mse(&swapped),
        mse(&plain),
        "the swapped system is another problem"
    );
    let ck = dir.join("swapped");
    let eval = |extra: &[&str]| {
        let mut args = vec!["eval", "--checkpoint", ck.to_str().unwrap(), "--data", DATA];
        args.extend(["--test", "e,q,v", "--json"]);
        args.extend(extra);
        delan(&args)
    };
    let e = json(&eval(&[]));
    let (a, b) = (mse(&swapped), mse(&e));
    assert!((a - b).abs() <= 1e-12 * a, "train said {a}, eval says {b}");
    assert_eq!(e["learned_joints"], serde_json::json!([1, 0]));
    // Told the unswapped order, eval evaluates the swapped model on the wrong columns...
    let wrong = json(&eval(&["--learned-joints", "0,1"]));
    assert!(mse(&wrong) > a, "{} vs {a}", mse(&wrong));
    // ...and one joint of data for a 2-joint model is refused.
    let bad = eval(&["--learned-joints", "0"]);
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("model has 2 joints, expected 1"), "{err}");
    for (sel, msg) in [
        ("2", "joint 2 is outside the data's joints 0..2"),
        ("1,1", "joint 1 is named twice"),
        ("x", "'x' is not a joint index"),
    ] {
        let ck = dir.join("refused");
        let o = delan(&[
            "train",
            "--data",
            DATA,
            "--out",
            ck.to_str().unwrap(),
            "--learned-joints",
            sel,
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(msg), "{sel}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Finite inputs whose dynamics overflow (q = v = 1e308) are an error naming the case and
/// the quantity, not a JSON `null` with exit 0.
#[test]
fn dynamics_refuses_results_that_overflow() {
    let dir = tmp("dynamics-overflow");
    std::fs::create_dir_all(&dir).unwrap();
    let cases = dir.join("cases.json");
    std::fs::write(
        &cases,
        r#"{"cases": [{"q": [0.1, 0.2], "v": [0, 0], "a": [0, 0], "tau_in": [0, 0]},
                      {"q": [1e308, 1e308], "v": [1e308, 1e308], "a": [0, 0], "tau_in": [0, 0]}]}"#,
    )
    .unwrap();
    let o = delan(&[
        "dynamics",
        "--robot",
        "two-link",
        "--input",
        cases.to_str().unwrap(),
        "--json",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert!(
        err.contains("case 1:") && err.contains("is not finite"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
