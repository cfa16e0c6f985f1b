//! The checkpoint format (issue 11 items 4, 5 and 14): a format version, content hashes,
//! and the rules `train` applies, checked on every load.
//!
//! `tests/data/checkpoint_v1` holds checkpoints written by the first edition of `delan train`
//! (format version 1: no hashes; energy and thesis priors in f32, the FF-NN in f64, width
//! 4, depth 1, 3 epochs on the character data), with the test errors the first edition's
//! `delan eval --test e,q,v` printed for them.
use delan_core::dataset::{Samples, TrajectoryDataset};
use delan_core::io::checkpoint::{
    self, CheckpointConfig, Normalisation, CONFIG_FILE, WEIGHTS_FILE,
};
use delan_core::{Activation, Error, Features, Model, ModelConfig, NetworkConfig, PriorConfig};
use serde_json::{json, Value};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/checkpoint_v1"
    ))
    .join(name)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("delan-ckfmt-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn copy_dir(from: &Path, to: &Path) {
    for f in [CONFIG_FILE, WEIGHTS_FILE] {
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
}

fn hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn read_json(dir: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(dir.join(CONFIG_FILE)).unwrap()).unwrap()
}

/// Writes `cfg` as the checkpoint's config. `reseal`: recompute both hashes as `save` does
/// (SHA-256 of the weights file; of the compact JSON of the configuration without its
/// `integrity`), so that only the validation of the content can refuse it; where the edited
/// JSON is not a `CheckpointConfig` at all it is written as is.
fn write_config(dir: &Path, mut cfg: Value, reseal: bool) {
    if reseal && cfg.get("integrity").is_some() {
        cfg["integrity"]["weights_sha256"] =
            json!(hex(&std::fs::read(dir.join(WEIGHTS_FILE)).unwrap()));
        if let Ok(mut c) = serde_json::from_value::<CheckpointConfig>(cfg.clone()) {
            c.integrity = None;
            cfg["integrity"]["config_sha256"] =
                json!(hex(serde_json::to_string(&c).unwrap().as_bytes()));
        }
    }
    std::fs::write(
        dir.join(CONFIG_FILE),
        serde_json::to_vec_pretty(&cfg).unwrap(),
    )
    .unwrap();
}

fn tiny(n_dof: usize) -> ModelConfig {
    ModelConfig::Delan {
        network: NetworkConfig {
            n_dof,
            width: 4,
            depth: 1,
            activation: Activation::SOFTPLUS,
        },
        features: Features::Raw,
        prior: PriorConfig::energy(Default::default()),
    }
}

/// A version-2 checkpoint of a fresh tiny model (f32) in a new directory.
fn saved(name: &str) -> PathBuf {
    let dir = tmp(name);
    let model = Model::new(
        &tiny(2),
        &delan_core::Registry::core(),
        candle_core::DType::F32,
        3,
    )
    .unwrap();
    checkpoint::save(
        &dir,
        &model,
        Normalisation {
            tau_variance: vec![0.5, 2.0],
        },
        json!({"t": 1}),
    )
    .unwrap();
    dir
}

fn load_err(dir: &Path) -> String {
    match checkpoint::load(dir, &delan_core::Registry::core()) {
        Ok(_) => panic!("{} loaded", dir.display()),
        Err(e) => {
            assert!(matches!(e, Error::Checkpoint { .. }), "{e:?}");
            e.to_string()
        }
    }
}

#[test]
fn first_edition_version_1_checkpoints_load_and_give_its_numbers() {
    // torque_mse and the per-joint errors `delan eval --test e,q,v --json` of the first
    // edition printed for these checkpoints.
    let expected = [
        (
            "energy",
            111.45854812222589,
            [39.99028189100285, 71.46826623122271],
        ),
        (
            "thesis",
            110.90222983224164,
            [39.45336796764555, 71.44886186459611],
        ),
        (
            "ffnn",
            5.453279899551395,
            [4.832897876029988, 0.6203820235214011],
        ),
    ];
    let data = TrajectoryDataset::load_npz(DATA).unwrap();
    let (_, test) = data.split_by_labels(&["e", "q", "v"]).unwrap();
    let test = Samples::from_trajectories(&test).unwrap();
    for (name, mse, per_joint) in expected {
        let ck = checkpoint::load(fixture(name), &delan_core::Registry::core()).unwrap();
        assert_eq!(ck.config.version, 1);
        assert!(ck.config.integrity.is_none());
        let m = delan_core::train::metrics::evaluate(ck.model.as_dyn(), &test).unwrap();
        assert_eq!(m.samples, 454);
        // The checkpoints are f32: the fused layer kernels (one gemm over value and
        // Jacobian rows, the activation in f64 from a polynomial exp, issue 13) round
        // differently from the first edition's candle ops, at f32 resolution (6e-8).
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs();
        assert!(
            close(m.torque_mse, mse),
            "{name}: {} vs {mse}",
            m.torque_mse
        );
        for (a, b) in m.torque_mse_per_joint.iter().zip(per_joint) {
            assert!(close(*a, b), "{name}: {a} vs {b}");
        }
    }
}

#[test]
fn checkpoints_are_written_as_version_2_with_hashes() {
    assert_eq!(checkpoint::VERSION, 2);
    let dir = saved("v2");
    let cfg = read_json(&dir);
    assert_eq!(cfg["format"], "delan-checkpoint");
    assert_eq!(cfg["version"], 2);
    assert_eq!(
        cfg["integrity"]["weights_sha256"],
        json!(hex(&std::fs::read(dir.join(WEIGHTS_FILE)).unwrap()))
    );
    // Resealing an unedited config reproduces its hash: the test's reseal is save's.
    let before = std::fs::read(dir.join(CONFIG_FILE)).unwrap();
    write_config(&dir, cfg.clone(), true);
    assert_eq!(read_json(&dir), cfg);
    assert!(checkpoint::load(&dir, &delan_core::Registry::core()).is_ok());
    std::fs::write(dir.join(CONFIG_FILE), before).unwrap();
    assert!(checkpoint::load(&dir, &delan_core::Registry::core()).is_ok());
}

#[test]
fn an_unknown_version_is_an_error_naming_it() {
    let dir = saved("future");
    let good = read_json(&dir);
    for (v, want) in [
        (
            json!(3),
            "format version 3 is not supported (this build reads versions 1 and 2)",
        ),
        (json!(0), "format version 0 is not supported"),
        (
            json!(4294967296u64),
            "format version 4294967296 is not supported",
        ),
        (json!("2"), "missing or non-integer `version`"),
        (json!(2.5), "missing or non-integer `version`"),
    ] {
        let mut cfg = good.clone();
        cfg["version"] = v;
        write_config(&dir, cfg, true);
        let e = load_err(&dir);
        assert!(e.contains(want) && e.contains(CONFIG_FILE), "{e}");
    }
    // Version 2's layout relabelled version 1 is read by version 1's rules, and refused.
    let mut cfg = good.clone();
    cfg["version"] = json!(1);
    write_config(&dir, cfg, false);
    let e = load_err(&dir);
    assert!(
        e.contains("invalid model") || e.contains("version 1"),
        "{e}"
    );
    let mut cfg = good;
    cfg["format"] = json!("safetensors");
    write_config(&dir, cfg, true);
    assert!(load_err(&dir).contains("format 'safetensors' is not 'delan-checkpoint'"));
}

/// Item 4: four flipped bytes, a NaN, an I32 tensor.
#[test]
fn damaged_weights_are_refused_naming_the_tensor() {
    let dir = saved("weights");
    let cfg = read_json(&dir);
    let weights = std::fs::read(dir.join(WEIGHTS_FILE)).unwrap();
    let st = safetensors::SafeTensors::deserialize(&weights).unwrap();
    // The largest tensor (a weight matrix; a bias may hold a single value).
    let name = st
        .tensors()
        .into_iter()
        .max_by_key(|(n, v)| (v.data().len(), n.clone()))
        .unwrap()
        .0;
    let header = weights.len()
        - st.tensors()
            .iter()
            .map(|(_, v)| v.data().len())
            .sum::<usize>();

    // Four flipped bytes in the payload: the hash recorded in config.json catches them.
    let mut flipped = weights.clone();
    for k in 0..4 {
        flipped[header + 4 * k + 1] ^= 0x10;
    }
    std::fs::write(dir.join(WEIGHTS_FILE), &flipped).unwrap();
    let e = load_err(&dir);
    assert!(e.contains("SHA-256") && e.contains(WEIGHTS_FILE), "{e}");

    // Re-encoded tensors (hashes resealed, so only the tensor checks can refuse them).
    let tensors: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
        .collect();
    let encode = |edit: &dyn Fn(&str, &mut safetensors::Dtype, &mut Vec<u8>)| {
        let mut ts = tensors.clone();
        for (n, d, _, b) in &mut ts {
            edit(n, d, b);
        }
        let views: Vec<_> = ts
            .iter()
            .map(|(n, d, s, b)| {
                (
                    n.clone(),
                    safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
                )
            })
            .collect();
        safetensors::serialize(views, None).unwrap()
    };
    let nan = encode(&|n, _, b| {
        if n == name {
            b[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
        }
    });
    std::fs::write(dir.join(WEIGHTS_FILE), nan).unwrap();
    write_config(&dir, cfg.clone(), true);
    let e = load_err(&dir);
    assert!(
        e.contains(&format!(
            "tensor '{name}' holds a non-finite value NaN at index 1"
        )),
        "{e}"
    );
    let i32s = encode(&|n, d, _| {
        if n == name {
            *d = safetensors::Dtype::I32;
        }
    });
    std::fs::write(dir.join(WEIGHTS_FILE), i32s).unwrap();
    write_config(&dir, cfg.clone(), true);
    let e = load_err(&dir);
    assert!(
        e.contains(&format!(
            "tensor '{name}' is I32, the configuration says f32"
        )),
        "{e}"
    );
    // A version 1 checkpoint has no hash: the NaN check alone refuses it.
    let v1 = tmp("weights-v1");
    copy_dir(&fixture("energy"), &v1);
    let w = std::fs::read(v1.join(WEIGHTS_FILE)).unwrap();
    let st = safetensors::SafeTensors::deserialize(&w).unwrap();
    let first = st
        .tensors()
        .iter()
        .map(|(_, v)| v.data().len())
        .sum::<usize>();
    let mut bad = w.clone();
    let at = w.len() - first;
    bad[at..at + 4].copy_from_slice(&f32::INFINITY.to_le_bytes());
    std::fs::write(v1.join(WEIGHTS_FILE), bad).unwrap();
    let e = load_err(&v1);
    assert!(e.contains("holds a non-finite value inf at index 0"), "{e}");
}

/// Item 5: every edit of the issue, resealed (so the validation, not the hash, refuses
/// it), then unsealed (the hash refuses it), then on a version 1 checkpoint (no hash).
#[test]
fn edited_configs_are_refused_with_the_rules_of_train() {
    type Edit = fn(&mut Value);
    let edits: [(&str, Edit, &str); 10] = [
        (
            "activation kind",
            |c| c["model"]["network"]["activation"] = json!({"kind": "swish"}),
            "unknown variant `swish`",
        ),
        (
            "softplus beta -1",
            |c| c["model"]["network"]["activation"]["beta"] = json!(-1.0),
            "softplus beta = -1: must be positive",
        ),
        (
            "width 0",
            |c| c["model"]["network"]["width"] = json!(0),
            "width = 0: must be in 1..=4096",
        ),
        (
            "dtype",
            |c| c["dtype"] = json!("f16"),
            "unsupported dtype 'f16'",
        ),
        (
            "f64 over f32 weights",
            |c| c["dtype"] = json!("f64"),
            "is F32, the configuration says f64",
        ),
        (
            "tau_variance length",
            |c| c["normalisation"]["tau_variance"] = json!([1.0, 2.0, 3.0]),
            "normalisation.tau_variance has 3 entries, the model 2 joints",
        ),
        (
            "tau_variance negative",
            |c| c["normalisation"]["tau_variance"] = json!([1.0, -2.0]),
            "normalisation.tau_variance[1] = -2 must be finite and non-negative",
        ),
        (
            "unknown key",
            |c| c["comment"] = json!("x"),
            "unknown field `comment`",
        ),
        (
            "unknown nested key",
            |c| c["model"]["network"]["dropout"] = json!(0.5),
            "unknown field `dropout`",
        ),
        ("eps", |c| set_eps(c, -0.5), "eps must be >= 0, got -0.5"),
    ];
    let dir = saved("edits");
    let good = read_json(&dir);
    let v1 = tmp("edits-v1");
    copy_dir(&fixture("energy"), &v1);
    let good_v1 = read_json(&v1);
    for (what, edit, want) in edits {
        let mut cfg = good.clone();
        edit(&mut cfg);
        write_config(&dir, cfg.clone(), true);
        let e = load_err(&dir);
        assert!(e.contains(want), "{what} (resealed): {e}");
        if serde_json::from_value::<CheckpointConfig>(cfg.clone()).is_ok() {
            write_config(&dir, cfg, false);
            let e = load_err(&dir);
            assert!(
                e.contains("does not match its recorded SHA-256"),
                "{what}: {e}"
            );
        }
        let mut cfg = good_v1.clone();
        edit(&mut cfg);
        write_config(&v1, cfg, false);
        let e = load_err(&v1);
        assert!(e.contains(want), "{what} (v1): {e}");
    }
    write_config(&dir, good, false);
    write_config(&v1, good_v1, false);
    assert!(
        checkpoint::load(&dir, &delan_core::Registry::core()).is_ok()
            && checkpoint::load(&v1, &delan_core::Registry::core()).is_ok()
    );
}

/// The mass matrix's eps in either version's layout.
fn set_eps(c: &mut Value, eps: f64) {
    let prior = &mut c["model"]["prior"];
    if prior.get("mass_matrix").is_some() {
        prior["mass_matrix"]["eps"] = json!(eps);
    } else {
        prior["config"]["mass"]["eps"] = json!(eps);
    }
}

/// Issue 32 defect 19: a load racing a replacement of the checkpoint (`train --force` into
/// the same directory swaps a new directory in by one rename) gives the old checkpoint or
/// the new one, never "weights ... damaged" for the mix of the old config and the new
/// weights it read.
#[test]
fn a_load_racing_a_replacement_reads_the_old_or_the_new_checkpoint() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let dir = tmp("race");
    let ck = dir.join("ck");
    let norm = || Normalisation {
        tau_variance: vec![0.5, 2.0],
    };
    let registry = delan_core::Registry::core();
    let first = Model::new(&tiny(2), &registry, candle_core::DType::F32, 1).unwrap();
    checkpoint::save(&ck, &first, norm(), json!({"seed": 1})).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let writer = {
        let (ck, stop) = (ck.clone(), stop.clone());
        std::thread::spawn(move || {
            let registry = delan_core::Registry::core();
            let models: Vec<Model> = (1..=2)
                .map(|seed| Model::new(&tiny(2), &registry, candle_core::DType::F32, seed).unwrap())
                .collect();
            let mut saves = 0usize;
            while !stop.load(Ordering::Relaxed) {
                let seed = saves % 2 + 1;
                checkpoint::save(&ck, &models[seed - 1], norm(), json!({ "seed": seed })).unwrap();
                saves += 1;
            }
            saves
        })
    };
    let t0 = std::time::Instant::now();
    let mut loads = 0;
    while t0.elapsed().as_secs_f64() < 4.0 {
        match checkpoint::load(&ck, &registry) {
            Ok(c) => assert!(c.config.meta["seed"] == 1 || c.config.meta["seed"] == 2),
            Err(e) => {
                stop.store(true, Ordering::Relaxed);
                panic!("load {loads} racing a replacement failed: {e}");
            }
        }
        loads += 1;
    }
    stop.store(true, Ordering::Relaxed);
    let saves = writer.join().unwrap();
    assert!(saves > 20 && loads > 20, "{saves} saves, {loads} loads");
    let _ = std::fs::remove_dir_all(&dir);
}
