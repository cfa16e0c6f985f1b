//! Agreement with Pinocchio 4.1: every case of the reference vectors in `tests/data/`
//! (computed by Pinocchio from the same URDFs) is reproduced to 1e-9 relative, 1e-10 absolute
//! for entries near zero.
mod common;
use delan_sim::{aba, crba, gravity, nonlinear_effects, rnea, Data, Model};
use serde_json::Value;

fn vec_of(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn close(got: f64, want: f64) -> bool {
    let err = (got - want).abs();
    err <= 1e-10 || err <= 1e-9 * want.abs()
}

fn check(what: &str, case: usize, got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len(), "{what} case {case}: length");
    let mut worst = 0.0f64;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(
            close(g, w),
            "{what} case {case} entry {i}: got {g:e}, Pinocchio {w:e}, diff {:e}",
            g - w
        );
        worst = worst.max((g - w).abs() / w.abs().max(1.0));
    }
    worst
}

fn agree(model: &Model, file: &str) {
    let text = std::fs::read_to_string(format!("{}/tests/data/{file}", env!("CARGO_MANIFEST_DIR")))
        .expect("reference file");
    let doc: Value = serde_json::from_str(&text).expect("reference JSON");
    let names: Vec<String> = doc["joint_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().to_string())
        .collect();
    assert_eq!(model.joint_names(), names, "joint order");
    assert_eq!(model.base_link(), doc["root_link"].as_str().unwrap());
    assert_eq!(
        model.gravity().as_slice(),
        vec_of(&doc["gravity"]).as_slice()
    );
    let cases = doc["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 50);
    let mut data = Data::new(model);
    let mut worst = 0.0f64;
    for (c, case) in cases.iter().enumerate() {
        let q = vec_of(&case["q"]);
        let v = vec_of(&case["v"]);
        let a = vec_of(&case["a"]);
        let tau_in = vec_of(&case["tau_in"]);
        let tau = rnea(model, &mut data, &q, &v, &a).as_slice().to_vec();
        worst = worst.max(check("tau_rnea", c, &tau, &vec_of(&case["tau_rnea"])));
        let nle = nonlinear_effects(model, &mut data, &q, &v)
            .as_slice()
            .to_vec();
        worst = worst.max(check("nle", c, &nle, &vec_of(&case["nle"])));
        let g = gravity(model, &mut data, &q).as_slice().to_vec();
        worst = worst.max(check("g", c, &g, &vec_of(&case["g"])));
        let m = crba(model, &mut data, &q).clone();
        for (r, row) in case["M"].as_array().unwrap().iter().enumerate() {
            let got: Vec<f64> = m.row(r).iter().copied().collect();
            worst = worst.max(check("M", c, &got, &vec_of(row)));
        }
        let qdd = aba(model, &mut data, &q, &v, &tau_in).as_slice().to_vec();
        worst = worst.max(check("qdd_aba", c, &qdd, &vec_of(&case["qdd_aba"])));
    }
    eprintln!("{file}: worst scaled deviation {worst:e}");
}

#[test]
fn wam7_matches_pinocchio() {
    agree(&common::bundled("wam7").unwrap(), "reference_wam7.json");
}

#[test]
fn panda_matches_pinocchio() {
    agree(
        &common::bundled("panda").unwrap(),
        "reference_panda_arm.json",
    );
}

#[test]
fn urdf_file_loads_like_bundled_robot() {
    let path = format!("{}/robots/wam7.urdf", env!("CARGO_MANIFEST_DIR"));
    let from_file = delan_sim::model_from_file(&path, &delan_sim::UrdfOptions::new()).unwrap();
    assert_eq!(from_file, common::bundled("wam7").unwrap());
}
