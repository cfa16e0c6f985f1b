//! `OnlineConfig::validate`: every option refused before anything runs, with a message
//! naming the field and the value, and the memory bound of long runs.
use delan_control::config::{cosine_label, MAX_RUN_MEMORY_BYTES};
use delan_control::runner::references;
use delan_control::Catalog;
use delan_control::{Clock, Gains, ModelKind, OnlineConfig, TrajectoryKind};
use std::path::PathBuf;

fn data() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/character_data.npz"
    ))
}

fn base() -> OnlineConfig {
    OnlineConfig {
        data: data(),
        ..OnlineConfig::default()
    }
}

fn refused(cfg: &OnlineConfig, want: &[&str]) {
    let e = cfg
        .validate(&Catalog::builtin())
        .expect_err("must be refused")
        .to_string();
    for w in want {
        assert!(e.contains(w), "'{w}' not in: {e}");
    }
}

#[test]
fn the_defaults_pass() {
    base().validate(&Catalog::builtin()).unwrap();
    let mut c = base();
    c.trajectories = TrajectoryKind::Cosine;
    (c.train, c.test) = OnlineConfig::default_labels(TrajectoryKind::Cosine);
    c.validate(&Catalog::builtin()).unwrap();
}

#[test]
fn learner_numbers_follow_the_rules_of_train() {
    for lr in [f64::NAN, -1.0, 0.0, f64::INFINITY] {
        let mut c = base();
        c.learner.training.lr = lr;
        refused(&c, &["learning rate", &lr.to_string()]);
    }
    for wd in [-1.0, f64::NAN] {
        let mut c = base();
        c.learner.training.weight_decay = wd;
        refused(&c, &["weight decay", &wd.to_string()]);
    }
    let mut c = base();
    c.learner.network.width = 5000;
    refused(&c, &["width", "5000"]);
    let mut c = base();
    c.learner.network.depth = 40;
    refused(&c, &["depth", "40"]);
    let mut c = base();
    c.learner.prior = delan_core::PriorConfig::energy(delan_core::MassMatrixConfig {
        eps: -1.0,
        ..Default::default()
    });
    refused(&c, &["eps"]);
    // The rules bind learned models only where they matter: PD has no learner.
    let mut c = base();
    c.model = ModelKind::Pd;
    c.learner.network.width = 5000;
    c.validate(&Catalog::builtin()).unwrap();
}

#[test]
fn iterations_and_labels() {
    for model in [ModelKind::Delan, ModelKind::Pd] {
        let mut c = base();
        c.model = model;
        c.iterations = 0;
        refused(&c, &["iterations", "0"]);
    }
    let mut c = base();
    c.test = c.train.clone();
    refused(&c, &["'a'", "both a training and a test"]);
    let mut c = base();
    c.test = vec!["e".into(), "q".into(), "e".into()];
    refused(&c, &["'e'", "twice"]);
    let mut c = base();
    c.train.push(String::new());
    refused(&c, &["empty"]);
}

#[test]
fn cosine_scales_and_beta_have_stated_ranges() {
    let cos = |train: &[&str], test: &[&str]| {
        let mut c = base();
        c.trajectories = TrajectoryKind::Cosine;
        c.train = train.iter().map(|s| s.to_string()).collect();
        c.test = test.iter().map(|s| s.to_string()).collect();
        c
    };
    for bad in ["cos_0@1e9", "cos_0@0", "cos_0@nan", "cos_0@-2", "cos_0@inf"] {
        refused(&cos(&["cos_1"], &[bad]), &[bad]);
    }
    refused(&cos(&["cos_1"], &["cos_0@fast"]), &["bad velocity scale"]);
    refused(&cos(&["cos_9"], &["cos_0"]), &["unknown cosine", "cos_9"]);
    // Cosines are the robot's: the panda has none.
    let mut panda = cos(&["cos_0"], &["cos_1"]);
    panda.robot = "panda".into();
    refused(&panda, &["'panda' has no cosine"]);
    cos(&["cos_0", "cos_1"], &["cos_0@3", "cos_1@2.5x", "cos_0@10"])
        .validate(&Catalog::builtin())
        .unwrap();
    let mut c = cos(&["cos_0"], &["cos_1"]);
    c.cosine_beta = 5.0;
    refused(&c, &["cosine beta", "5"]);
    assert_eq!(cosine_label("cos_1@2x").unwrap(), ("cos_1", 2.0));
    assert_eq!(cosine_label("cos_0").unwrap(), ("cos_0", 1.0));
}

#[test]
fn durations_gains_plant_and_character_settings() {
    for d in [f64::NAN, 0.0, -1.0, 0.001] {
        let mut c = base();
        c.character.duration = d;
        refused(&c, &["character duration", &d.to_string()]);
    }
    let mut c = base();
    c.trajectories = TrajectoryKind::Cosine;
    (c.train, c.test) = OnlineConfig::default_labels(TrajectoryKind::Cosine);
    c.cosine_duration = f64::INFINITY;
    refused(&c, &["cosine duration"]);
    let mut c = base();
    c.gains = Some(Gains {
        kp: vec![1.0],
        kd: vec![1.0],
    });
    refused(&c, &["gains", "2 joints"]);
    let mut c = base();
    c.character.still_fraction = 1.5;
    refused(&c, &["still fraction", "1.5"]);
    let mut c = base();
    c.plant.inertia_perturbation = -0.1;
    refused(&c, &["plant.inertia_perturbation"]);
    let mut c = base();
    c.feedforward_hz = 1000.0;
    refused(&c, &["feed-forward rate", "1000"]);
    let mut c = base();
    c.clock = Clock::Lockstep;
    c.learner.epochs_per_trajectory = 0;
    refused(&c, &["at least one epoch"]);
}

#[test]
fn a_recording_never_replaces_the_dataset_or_a_directory() {
    let mut c = base();
    c.record = Some(data());
    refused(&c, &["would overwrite the character dataset"]);
    // The same file by another spelling.
    let mut c = base();
    c.record = Some(PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../delan-control/../data/character_data.npz"
    )));
    refused(&c, &["would overwrite the character dataset"]);
    let mut c = base();
    c.record = Some(std::env::temp_dir());
    refused(&c, &["is a directory"]);
}

/// The bound: the refusal states the longest duration the configuration holds, and that
/// duration is exactly the edge (it passes, 1 % more does not).
#[test]
fn runs_beyond_the_memory_limit_are_refused_with_the_limit_stated() {
    let mut c = base();
    c.character.duration = 1e9;
    let e = c.validate(&Catalog::builtin()).unwrap_err().to_string();
    assert!(e.contains("limit of 2 GiB"), "{e}");
    let max: f64 = e
        .split("at most ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no duration stated: {e}"));
    // The documented figure: about 37 minutes for the default experiment.
    assert!((30.0 * 60.0..45.0 * 60.0).contains(&max), "{max} s");
    c.character.duration = max;
    c.validate(&Catalog::builtin()).unwrap();
    let m = c.memory_estimate(2).unwrap();
    assert!(m.total() <= MAX_RUN_MEMORY_BYTES as f64);
    c.character.duration = max * 1.01;
    assert!(c.validate(&Catalog::builtin()).is_err());
    // Iterations count too: a billion passes over one short trajectory hold a billion
    // execution summaries.
    let mut c = base();
    c.iterations = 1_000_000_000;
    refused(&c, &["limit of 2 GiB", "fewer iterations"]);
}

/// The references' part of the estimate is what the runner really builds.
#[test]
fn the_reference_estimate_matches_the_references_built() {
    let mut c = base();
    c.character.duration = 1.5;
    let labels: Vec<String> = c.train.iter().chain(&c.test).cloned().collect();
    let refs = references(&c, &Catalog::builtin(), &labels).unwrap();
    let bytes: usize = refs
        .iter()
        .map(|r| (r.q.len() + r.qd.len() + r.qdd.len()) * 8)
        .sum();
    let m = c.memory_estimate(2).unwrap();
    assert_eq!(m.references, bytes as f64);
    assert_eq!(m.steps_per_trajectory, refs[0].len() as f64);
}
