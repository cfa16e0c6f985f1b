//! End-to-end behaviour of the online system on the simulated two-link arm.
use delan_control::controller::Execution;
use delan_control::feedforward::FeedForward;
use delan_control::mcap_log::{read_dataset, read_recording};
use delan_control::online::{EpochOutput, Learner, NetworkLearner};
use delan_control::Catalog;
use delan_control::{
    run_online, run_online_with, Hooks, LearnerConfig, LearnerNetwork, LearnerTraining, ModelKind,
    OnlineConfig,
};
use delan_core::Samples;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

fn data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/character_data.npz")
}

fn labels(s: &str) -> Vec<String> {
    s.split(',').map(String::from).collect()
}

/// The executed trajectories without their wall-clock measurements (hypervisor steal,
/// thread usage), which differ between identical lockstep runs.
fn results(r: &delan_control::OnlineReport) -> Vec<delan_control::runner::ExecutionSummary> {
    let mut e = r.executions.clone();
    for x in &mut e {
        x.steal_ms = 0.0;
        x.usage = Default::default();
    }
    e
}

/// Short characters, a small network, few epochs: fast enough for the test profile.
fn small(model: ModelKind, train: &str, test: &str) -> OnlineConfig {
    let mut cfg = OnlineConfig {
        model,
        train: labels(train),
        test: labels(test),
        iterations: 3,
        data: data(),
        learner: LearnerConfig {
            network: LearnerNetwork {
                width: 32,
                depth: 2,
                ..LearnerNetwork::default()
            },
            training: LearnerTraining {
                lr: 3e-3,
                batch_size: 128,
                ..LearnerTraining::default()
            },
            epochs_per_trajectory: 15,
            sample_stride: 5,
            ..LearnerConfig::default()
        },
        ..OnlineConfig::default()
    };
    cfg.character.duration = 2.0;
    cfg
}

#[test]
fn pd_only_stays_bounded_and_reports_its_error() {
    let r = run_online(&small(ModelKind::Pd, "a,b", "e,q"), &Catalog::builtin()).unwrap();
    for (label, e) in r.test.per_trajectory.iter().chain(&r.train.per_trajectory) {
        // 1001 samples of two joints; an unstable arm would leave this far behind.
        assert!(
            e.is_finite() && *e > 0.0 && *e < 1001.0 * 2.0,
            "{label}: {e}"
        );
    }
    assert_eq!(r.test.per_trajectory.len(), 2);
    assert!(r.test.tracking_error > 0.0);
    assert_eq!(r.realtime.deadline_misses, 0);
}

#[test]
fn exact_rne_feedforward_is_100x_better_than_pd() {
    let pd = run_online(&small(ModelKind::Pd, "a", "e,q,v"), &Catalog::builtin()).unwrap();
    let rne = run_online(&small(ModelKind::Rne, "a", "e,q,v"), &Catalog::builtin()).unwrap();
    let ratio = pd.test.tracking_error / rne.test.tracking_error;
    println!(
        "PD {:.4e}, RNE {:.4e}, ratio {ratio:.0}",
        pd.test.tracking_error, rne.test.tracking_error
    );
    assert!(ratio >= 100.0, "ratio {ratio}");
}

#[test]
fn lockstep_delan_beats_pd_10x_on_held_out_characters_and_is_deterministic() {
    let cfg = small(ModelKind::Delan, "a,b,c,d,h,m", "e,q,v");
    let pd = run_online(&small(ModelKind::Pd, "a", "e,q,v"), &Catalog::builtin()).unwrap();
    let t0 = std::time::Instant::now();
    let learned = run_online(&cfg, &Catalog::builtin()).unwrap();
    println!(
        "PD {:.4e}, DeLaN {:.4e} ({:?}); history {:?}; {} snapshots; {:.1} sim s / wall s \
         ({:.1} loop only); {:.1} s",
        pd.test.tracking_error,
        learned.test.tracking_error,
        learned.test.per_trajectory,
        learned.train_history,
        learned.snapshots_published,
        learned.realtime.sim_seconds_per_wall_second,
        learned.realtime.loop_sim_seconds_per_wall_second,
        t0.elapsed().as_secs_f64()
    );
    assert!(
        learned.trainer_failures.is_empty(),
        "{:?}",
        learned.trainer_failures
    );
    assert_eq!(
        learned.snapshots_published,
        (6 * 3 * cfg.learner.epochs_per_trajectory) as u64
    );
    let ratio = pd.test.tracking_error / learned.test.tracking_error;
    assert!(ratio >= 10.0, "DeLaN only {ratio:.1}x better than PD");
    // Lockstep: the same seed gives the same numbers, bit for bit.
    let again = run_online(&cfg, &Catalog::builtin()).unwrap();
    assert_eq!(learned.test.per_trajectory, again.test.per_trajectory);
    assert_eq!(learned.train_history, again.train_history);
    assert_eq!(results(&learned), results(&again));
}

#[test]
fn different_seeds_give_different_lockstep_numbers() {
    let mut cfg = small(ModelKind::Delan, "a", "e");
    cfg.iterations = 1;
    cfg.learner.epochs_per_trajectory = 3;
    let a = run_online(&cfg, &Catalog::builtin()).unwrap();
    cfg.seed = 1;
    let b = run_online(&cfg, &Catalog::builtin()).unwrap();
    assert_ne!(a.test.per_trajectory, b.test.per_trajectory);
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("delan-control-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn recorded_run(path: &Path) -> Vec<Execution> {
    let mut cfg = small(ModelKind::Delan, "a,b", "e");
    cfg.iterations = 1;
    cfg.learner.epochs_per_trajectory = 2;
    cfg.character.duration = 1.0;
    cfg.record = Some(path.to_path_buf());
    let seen = Arc::new(Mutex::new(Vec::new()));
    let sink = seen.clone();
    let hooks = Hooks {
        on_execution: Some(Box::new(move |ex: &Execution| {
            sink.lock().unwrap().push(ex.clone())
        })),
        ..Hooks::default()
    };
    let r = run_online_with(&cfg, &Catalog::builtin(), hooks).unwrap();
    assert!(r.model_swaps > 0);
    let v = seen.lock().unwrap().clone();
    v
}

#[test]
fn mcap_round_trip_returns_every_sample() {
    let path = tmp("round_trip.mcap");
    let written = recorded_run(&path);
    // 2 training executions, then a, b and e in the test phase.
    assert_eq!(written.len(), 5);
    let rec = read_recording(&path).unwrap();
    assert_eq!(rec.recovery, None);
    let read = rec.trajectories;
    assert_eq!(read.len(), written.len());
    for (w, r) in written.iter().zip(&read) {
        assert_eq!(r.index, w.index);
        assert_eq!(r.label, w.label);
        assert_eq!(r.q, w.q, "{}", w.label);
        assert_eq!(r.qd, w.qd);
        assert_eq!(r.qdd, w.qdd);
        assert_eq!(r.tau, w.tau);
        assert_eq!(r.tau_ff, w.tau_ff);
        assert_eq!(r.tracking_error, w.tracking_error().0);
    }
    let (ds, recovery) = read_dataset(&path).unwrap();
    assert_eq!(recovery, None);
    assert_eq!(ds.trajectories.len(), 5);
    assert_eq!(ds.trajectories[0].label, "a#0");
    let total: usize = ds.trajectories.iter().map(|t| t.len()).sum();
    assert_eq!(total, written.iter().map(|e| e.len()).sum::<usize>());
}

#[test]
fn corrupt_or_truncated_mcap_is_an_error() {
    let path = tmp("corrupt_src.mcap");
    recorded_run(&path);
    let bytes = std::fs::read(&path).unwrap();
    let cut = tmp("truncated.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    // Cut short: the complete chunks are recovered (and say so), or, if none holds a whole
    // trajectory, an error naming the file.
    match read_dataset(&cut) {
        Ok((_, recovery)) => assert!(recovery.is_some()),
        Err(e) => assert!(e.to_string().contains("truncated.mcap"), "{e}"),
    }
    let flipped = tmp("flipped.mcap");
    let mut b = bytes.clone();
    for x in &mut b[bytes.len() / 3..bytes.len() / 3 + 64] {
        *x ^= 0x5a;
    }
    std::fs::write(&flipped, &b).unwrap();
    assert!(read_dataset(&flipped).is_err());
    let junk = tmp("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    assert!(read_dataset(&junk).is_err());
    assert!(read_dataset(tmp("missing.mcap")).is_err());
}

/// Epoch 1 succeeds, epoch 2 panics, epoch 3 yields NaN weights, later epochs error.
struct FailingLearner {
    inner: NetworkLearner,
    epochs: usize,
}

impl Learner for FailingLearner {
    fn add_samples(&mut self, s: &Samples) -> delan_control::Result<()> {
        self.inner.add_samples(s)
    }
    fn epoch(&mut self) -> delan_control::Result<EpochOutput> {
        self.epochs += 1;
        match self.epochs {
            1 => self.inner.epoch(),
            2 => panic!("injected trainer panic"),
            3 => {
                let mut bad = NetworkLearner::new(
                    ModelKind::Delan,
                    2,
                    &LearnerConfig {
                        network: LearnerNetwork {
                            width: 8,
                            ..LearnerNetwork::default()
                        },
                        ..LearnerConfig::default()
                    },
                    9,
                    &delan_core::Registry::core(),
                )?;
                bad.fill_weights(f64::NAN)?;
                Ok(EpochOutput {
                    loss: 1.0,
                    predictor: bad.predictor()?,
                })
            }
            _ => Err(delan_control::Error::Trainer("injected failure".into())),
        }
    }
}

#[test]
fn failing_trainer_publishes_nothing_and_the_loop_keeps_the_last_good_model() {
    let mut cfg = small(ModelKind::Delan, "a,b", "e");
    cfg.iterations = 2;
    cfg.learner.epochs_per_trajectory = 2;
    cfg.character.duration = 1.0;
    let lc = cfg.learner.clone();
    let hooks = Hooks {
        learner: Some(Box::new(move || {
            Ok(Box::new(FailingLearner {
                inner: NetworkLearner::new(
                    ModelKind::Delan,
                    2,
                    &lc,
                    0,
                    &delan_core::Registry::core(),
                )?,
                epochs: 0,
            }) as Box<dyn Learner>)
        })),
        ..Hooks::default()
    };
    let r = run_online_with(&cfg, &Catalog::builtin(), hooks).unwrap();
    assert_eq!(r.snapshots_published, 1);
    assert_eq!(r.test_model_version, 1);
    // 4 executed training trajectories x 2 epochs, only the first good.
    assert_eq!(r.trainer_failures.len(), 7, "{:?}", r.trainer_failures);
    assert!(r.trainer_failures.iter().any(|f| f.contains("panicked")));
    assert!(r.trainer_failures.iter().any(|f| f.contains("non-finite")));
    assert!(r.test.tracking_error.is_finite());
    assert_eq!(r.executions.len(), 4 + 3);
}

/// Answers its call count as torque; every fourth call is too slow for the deadline.
struct Slow {
    calls: u32,
}

impl FeedForward for Slow {
    fn inverse(
        &mut self,
        _: &[f64],
        _: &[f64],
        _: &[f64],
        tau: &mut [f64],
    ) -> delan_control::Result<()> {
        self.calls += 1;
        if self.calls.is_multiple_of(4) {
            std::thread::sleep(std::time::Duration::from_millis(8));
        }
        tau.fill(self.calls as f64 * 1e-3);
        Ok(())
    }
}

#[test]
fn missed_feedforward_deadline_reuses_last_tau_ff_and_is_counted() {
    let mut cfg = small(ModelKind::Rne, "a", "e");
    cfg.character.duration = 1.0;
    cfg.lockstep_deadline = true;
    let seen = Arc::new(Mutex::new(Vec::new()));
    let sink = seen.clone();
    let hooks = Hooks {
        feedforward: Some(Box::new(Slow { calls: 0 })),
        on_execution: Some(Box::new(move |ex: &Execution| {
            sink.lock().unwrap().push(ex.clone())
        })),
        ..Hooks::default()
    };
    let r = run_online_with(&cfg, &Catalog::builtin(), hooks).unwrap();
    let exs = seen.lock().unwrap();
    let ticks: usize = exs.iter().map(|e| e.feedforward_ticks).sum();
    assert_eq!(r.realtime.deadline_misses, ticks / 4);
    for ex in exs.iter() {
        // tau_ff changes only at ticks whose call made the deadline.
        let changes = ex
            .tau_ff
            .chunks(2)
            .zip(ex.tau_ff.chunks(2).skip(1))
            .filter(|(a, b)| a != b)
            .count();
        assert!(ex.deadline_misses > 0);
        // The first tick starts from zero, so it is a change unless it missed.
        assert_eq!(
            changes + 1,
            ex.feedforward_ticks - ex.deadline_misses,
            "{}",
            ex.label
        );
    }
}

#[test]
fn characters_are_cropped_rescaled_and_resampled_to_the_control_grid() {
    let cfg = small(ModelKind::Pd, "a", "e");
    let refs =
        delan_control::runner::references(&cfg, &Catalog::builtin(), &labels("a,z")).unwrap();
    for r in &refs {
        assert_eq!(r.dt, 1.0 / 500.0);
        assert_eq!(r.len(), 1001, "{}", r.label);
        assert!((r.duration() - 2.0).abs() < 1e-9);
        // Cropped: the arm is already moving at the start and still moving at the end.
        let speed = |i: usize| {
            let (_, qd, _) = r.state(i);
            qd.iter().map(|v| v * v).sum::<f64>().sqrt()
        };
        let peak = (0..r.len()).map(speed).fold(0.0, f64::max);
        assert!(speed(0) > 0.01 * peak && speed(r.len() - 1) > 0.01 * peak);
        assert!(r.qdd.iter().all(|v| v.is_finite()));
    }
    // Rescaling to half the time doubles the peak velocity.
    let mut slow = cfg.clone();
    slow.character.duration = 4.0;
    let s = delan_control::runner::references(&slow, &Catalog::builtin(), &labels("a")).unwrap();
    let peak =
        |r: &delan_control::trajectory::Reference| r.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let ratio = peak(&refs[0]) / peak(&s[0]);
    assert!((ratio - 2.0).abs() < 0.05, "{ratio}");
    assert!(delan_control::runner::references(&cfg, &Catalog::builtin(), &labels("nope")).is_err());
}

#[test]
fn cosines_run_on_the_two_link_arm_and_rne_beats_pd() {
    let mut cfg = small(ModelKind::Pd, "cos_0", "cos_1,cos_1@2");
    cfg.trajectories = delan_control::TrajectoryKind::Cosine;
    cfg.cosine_duration = 2.0;
    let pd = run_online(&cfg, &Catalog::builtin()).unwrap();
    cfg.model = ModelKind::Rne;
    let rne = run_online(&cfg, &Catalog::builtin()).unwrap();
    assert_eq!(rne.test.per_trajectory.len(), 2);
    assert!(rne.test.tracking_error * 100.0 < pd.test.tracking_error);
    // Twice the velocity is harder for the same controller.
    assert!(pd.test.per_trajectory["cos_1@2"] > pd.test.per_trajectory["cos_1"]);
    // A perturbed RNE is worse than the exact one but still far better than PD.
    cfg.rne_perturbation = 0.2;
    let off = run_online(&cfg, &Catalog::builtin()).unwrap();
    assert!(off.test.tracking_error > rne.test.tracking_error);
    assert!(off.test.tracking_error < pd.test.tracking_error);
}

#[test]
fn wam_cosines_follow_the_thesis_table() {
    let mut cfg = small(ModelKind::Rne, "cos_0", "cos_1");
    cfg.robot = "wam7".into();
    cfg.trajectories = delan_control::TrajectoryKind::Cosine;
    cfg.cosine_duration = 1.0;
    let refs =
        delan_control::runner::references(&cfg, &Catalog::builtin(), &labels("cos_0")).unwrap();
    let r = &refs[0];
    assert_eq!(r.n_dof, 7);
    let (q0, _, _) = r.state(0);
    let (q1, _, _) = r.state(r.len() - 1);
    // The last three joints stay still.
    for j in 4..7 {
        assert_eq!(q0[j], q1[j]);
        assert!(r.qd.iter().skip(j).step_by(7).all(|v| *v == 0.0));
    }
    let rep = run_online(&cfg, &Catalog::builtin()).unwrap();
    assert!(rep.test.tracking_error.is_finite());
}

#[test]
fn bad_configurations_are_errors_not_panics() {
    let mut cfg = small(ModelKind::Delan, "a", "e");
    cfg.iterations = 0;
    assert!(run_online(&cfg, &Catalog::builtin()).is_err());
    let mut cfg = small(ModelKind::Pd, "a", "e");
    cfg.robot = "r2d2".into();
    assert!(run_online(&cfg, &Catalog::builtin()).is_err());
    let mut cfg = small(ModelKind::Pd, "a", "e");
    cfg.feedforward_hz = 1000.0;
    assert!(run_online(&cfg, &Catalog::builtin()).is_err());
    let mut cfg = small(ModelKind::Pd, "a", "e");
    cfg.gains = Some(delan_control::Gains {
        kp: vec![1.0],
        kd: vec![1.0],
    });
    assert!(run_online(&cfg, &Catalog::builtin()).is_err());
    let mut cfg = small(ModelKind::Pd, "a", "e");
    cfg.data = PathBuf::from("/nonexistent.npz");
    assert!(run_online(&cfg, &Catalog::builtin()).is_err());
}

#[test]
fn mcap_channels_are_json_with_json_schemas_foxglove_can_plot() {
    let path = tmp("schemas.mcap");
    recorded_run(&path);
    let bytes = std::fs::read(&path).unwrap();
    let mut topics = std::collections::BTreeMap::new();
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let ch = &msg.channel;
        assert_eq!(ch.message_encoding, "json");
        let schema = ch.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        let s: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
        // Every schema property is present in the message, so plots find their fields.
        for key in s["properties"].as_object().unwrap().keys() {
            assert!(v.get(key).is_some(), "{}: no '{key}'", ch.topic);
        }
        *topics.entry(ch.topic.clone()).or_insert(0usize) += 1;
    }
    let names: Vec<&str> = topics.keys().map(|s| s.as_str()).collect();
    assert_eq!(
        names,
        [
            "/desired",
            "/measured",
            "/model_swap",
            "/torque",
            "/tracking_error",
            "/trajectory"
        ]
    );
    assert_eq!(topics["/trajectory"], 5);
    assert_eq!(topics["/measured"], topics["/desired"]);
}

// ---- The plant (PlantConfig): friction, perturbed inertias, sensor noise ----

use delan_control::{FrictionSpec, NoiseSpec, PlantConfig};

/// Runs `cfg` on the two-link arm and returns its report with the largest
/// `|tau - rnea(q, qd, qdd) - friction(j, qd_j)|` over every sample of every execution: the
/// training samples are (measured q, qd, qdd, applied tau), so the nominal rigid-body model
/// explains all of tau but the plant's friction, which stays as the residual to learn.
fn worst_friction_residual(
    cfg: &OnlineConfig,
    friction: impl Fn(usize, f64) -> f64 + 'static,
) -> (delan_control::OnlineReport, f64) {
    let worst = Arc::new(Mutex::new(0.0f64));
    let w = worst.clone();
    let hooks = Hooks {
        on_execution: Some(Box::new(move |ex: &Execution| {
            let model = Catalog::builtin()
                .robot("two-link")
                .unwrap()
                .model()
                .unwrap();
            let mut data = delan_sim::Data::new(&model);
            let s = ex.samples(1);
            let mut w = w.lock().unwrap();
            for i in 0..s.len() {
                let row = |v: &[f64]| v[2 * i..2 * i + 2].to_vec();
                let (q, qd, qdd, tau) = (row(&s.q), row(&s.qd), row(&s.qdd), row(&s.tau));
                let rigid = delan_sim::rnea(&model, &mut data, &q, &qd, &qdd);
                for j in 0..2 {
                    *w = w.max((tau[j] - rigid[j] - friction(j, qd[j])).abs());
                }
            }
        })),
        ..Hooks::default()
    };
    let report = run_online_with(cfg, &Catalog::builtin(), hooks).unwrap();
    let worst = *worst.lock().unwrap();
    (report, worst)
}

#[test]
fn friction_plant_has_larger_rne_tracking_error_and_samples_carry_the_friction() {
    let cfg = small(ModelKind::Rne, "a", "e,q");
    let clean = run_online(&cfg, &Catalog::builtin()).unwrap();
    let mut fr = cfg.clone();
    let (b, mu) = ([0.05, 0.03], [0.05, 0.02]);
    fr.plant.friction = Some(FrictionSpec {
        viscous: b.to_vec(),
        coulomb: mu.to_vec(),
        stribeck: None,
    });
    let (rough, residual) =
        worst_friction_residual(&fr, move |j, qd| b[j] * qd + mu[j] * (qd / 1e-2).tanh());
    println!(
        "RNE on frictionless {:.4e}, on friction plant {:.4e}; sample residual {residual:.2e}",
        clean.test.tracking_error, rough.test.tracking_error,
    );
    assert!(rough.test.tracking_error > 2.0 * clean.test.tracking_error);
    assert!(residual < 1e-9);
    assert_eq!(rough.config.plant, fr.plant);
}

#[test]
fn perturbed_plant_differs_from_nominal_and_is_deterministic_by_seed() {
    let mut cfg = small(ModelKind::Rne, "a", "e");
    let nominal = run_online(&cfg, &Catalog::builtin()).unwrap();
    cfg.plant.inertia_perturbation = 0.1;
    let a = run_online(&cfg, &Catalog::builtin()).unwrap();
    let again = run_online(&cfg, &Catalog::builtin()).unwrap();
    assert_eq!(results(&a), results(&again));
    assert!(
        a.test.tracking_error > 10.0 * nominal.test.tracking_error,
        "{} vs {}",
        a.test.tracking_error,
        nominal.test.tracking_error
    );
    cfg.seed = 1;
    let other = run_online(&cfg, &Catalog::builtin()).unwrap();
    assert_ne!(a.test.per_trajectory, other.test.per_trajectory);

    // Physically valid links, independent of the RNE model's perturbation at the same seed.
    let mut wam = small(ModelKind::Rne, "cos_0", "cos_1");
    wam.robot = "wam7".into();
    wam.plant.inertia_perturbation = 0.3;
    let plant = delan_control::runner::plant_model(&wam, &Catalog::builtin()).unwrap();
    let nominal = Catalog::builtin().robot("wam7").unwrap().model().unwrap();
    let rne = delan_control::feedforward::Rne::perturbed("wam7", 0.3, wam.seed).unwrap();
    let masses = |m: &delan_sim::Model| m.inertias().iter().map(|i| i.mass).collect::<Vec<_>>();
    assert_ne!(masses(&plant), masses(&nominal));
    assert_ne!(masses(&plant), masses(rne.model()));
    for (p, n) in plant.inertias().iter().zip(nominal.inertias()) {
        if n.mass == 0.0 {
            assert_eq!(p.mass, 0.0);
            continue;
        }
        let f = p.mass / n.mass;
        assert!((0.2..=5.0).contains(&f), "mass factor {f}");
        // The inertia about the centre of mass scales by the same positive factor.
        let (ip, inn) = (p.inertia_at_com(), n.inertia_at_com());
        for r in 0..3 {
            for c in 0..3 {
                assert!((ip[(r, c)] - f * inn[(r, c)]).abs() <= 1e-9 * (1.0 + inn[(r, c)].abs()));
            }
        }
    }
}

#[test]
fn sensor_noise_is_seeded_and_reaches_the_samples() {
    let mut cfg = small(ModelKind::Rne, "a", "e");
    cfg.plant.noise = Some(NoiseSpec {
        q_std: 1e-3,
        qd_std: 1e-2,
        qdd_std: 1e-1,
    });
    let seen = Arc::new(Mutex::new(Vec::new()));
    let s2 = seen.clone();
    let hooks = || Hooks::default();
    let a = run_online_with(
        &cfg,
        &Catalog::builtin(),
        Hooks {
            on_execution: Some(Box::new(move |ex: &Execution| {
                s2.lock().unwrap().push(ex.qdd.clone())
            })),
            ..hooks()
        },
    )
    .unwrap();
    let b = run_online(&cfg, &Catalog::builtin()).unwrap();
    assert_eq!(results(&a), results(&b));
    let clean = run_online(&small(ModelKind::Rne, "a", "e"), &Catalog::builtin()).unwrap();
    assert_ne!(a.test.per_trajectory, clean.test.per_trajectory);
    // Consecutive measured accelerations jump by about the noise, not by the smooth motion.
    let qdd = &seen.lock().unwrap()[0];
    let jumps: f64 = qdd.windows(3).map(|w| (w[2] - w[0]).abs()).sum::<f64>() / qdd.len() as f64;
    assert!(jumps > 0.05, "{jumps}");
}

/// A Stribeck plant: the samples' torque is the rigid body's plus
/// `b qd + (mu + s exp(-(qd / v_s)^2)) tanh(qd / 0.01)`, written out here.
#[test]
fn a_stribeck_plant_carries_its_static_friction_into_the_samples() {
    let mut cfg = small(ModelKind::Rne, "a", "e");
    let (b, mu, st, vs) = ([0.05, 0.03], [0.05, 0.02], [0.08, 0.04], 0.2);
    cfg.plant.friction = Some(FrictionSpec {
        viscous: b.to_vec(),
        coulomb: mu.to_vec(),
        stribeck: Some(delan_control::StribeckSpec {
            levels: st.to_vec(),
            velocity: vs,
        }),
    });
    let coulomb = move |j: usize, qd: f64| b[j] * qd + mu[j] * (qd / 1e-2).tanh();
    let stribeck = move |j: usize, qd: f64| {
        coulomb(j, qd) + st[j] * (-(qd / vs).powi(2)).exp() * (qd / 1e-2).tanh()
    };
    let (r, with) = worst_friction_residual(&cfg, stribeck);
    assert!(with < 1e-9, "{with}");
    // The Stribeck part is really there: without it the residual is larger.
    let (_, without) = worst_friction_residual(&cfg, coulomb);
    assert!(without > 0.01, "{without}");
    // It round-trips through the run's recorded configuration.
    assert_eq!(r.config.plant, cfg.plant);
    let back: PlantConfig =
        serde_json::from_str(&serde_json::to_string(&cfg.plant).unwrap()).unwrap();
    assert_eq!(back, cfg.plant);
}

#[test]
fn bad_plant_configurations_are_clear_errors() {
    let msg = |plant: PlantConfig| -> String {
        let mut cfg = small(ModelKind::Pd, "a", "e");
        cfg.plant = plant;
        assert!(cfg.validate(&Catalog::builtin()).is_err());
        run_online(&cfg, &Catalog::builtin())
            .unwrap_err()
            .to_string()
    };
    let fr = |viscous: Vec<f64>, coulomb: Vec<f64>| PlantConfig {
        friction: Some(FrictionSpec {
            viscous,
            coulomb,
            stribeck: None,
        }),
        ..PlantConfig::default()
    };
    let m = msg(delan_control::robots::wam7::wam_like());
    assert!(
        m.contains("plant.friction.viscous") && m.contains("7"),
        "{m}"
    );
    let m = msg(fr(vec![0.1, 0.1], vec![0.1]));
    assert!(m.contains("plant.friction.coulomb has 1"), "{m}");
    let m = msg(fr(vec![0.1, -0.1], vec![0.1, 0.1]));
    assert!(m.contains("plant.friction.viscous[1]"), "{m}");
    let m = msg(fr(vec![0.1, 0.1], vec![f64::NAN, 0.1]));
    assert!(m.contains("plant.friction.coulomb[0]"), "{m}");
    let m = msg(PlantConfig {
        inertia_perturbation: -0.1,
        ..PlantConfig::default()
    });
    assert!(m.contains("plant.inertia_perturbation"), "{m}");
    let m = msg(PlantConfig {
        inertia_perturbation: f64::INFINITY,
        ..PlantConfig::default()
    });
    assert!(m.contains("plant.inertia_perturbation"), "{m}");
    let m = msg(PlantConfig {
        noise: Some(NoiseSpec {
            q_std: 0.0,
            qd_std: f64::NAN,
            qdd_std: 0.0,
        }),
        ..PlantConfig::default()
    });
    assert!(m.contains("plant.noise.qd_std"), "{m}");
    let stribeck = |levels: Vec<f64>, velocity: f64| {
        let mut p = fr(vec![0.1, 0.1], vec![0.1, 0.1]);
        p.friction.as_mut().unwrap().stribeck =
            Some(delan_control::StribeckSpec { levels, velocity });
        p
    };
    let m = msg(stribeck(vec![0.1], 0.1));
    assert!(m.contains("plant.friction.stribeck.levels has 1"), "{m}");
    let m = msg(stribeck(vec![0.1, -1.0], 0.1));
    assert!(m.contains("plant.friction.stribeck.levels[1]"), "{m}");
    let m = msg(stribeck(vec![0.1, 0.1], 0.0));
    assert!(m.contains("plant.friction.stribeck.velocity = 0"), "{m}");
}

#[test]
fn configs_without_a_plant_still_parse_and_the_plant_round_trips() {
    let cfg = OnlineConfig::default();
    let mut v = serde_json::to_value(&cfg).unwrap();
    v.as_object_mut().unwrap().remove("plant").unwrap();
    let old: OnlineConfig = serde_json::from_value(v).unwrap();
    assert_eq!(old, cfg);
    assert!(old.plant.is_nominal());
    // A partial plant fills in the rest with defaults.
    let mut v = serde_json::to_value(&cfg).unwrap();
    v["plant"] = serde_json::json!({"inertia_perturbation": 0.1});
    let p: OnlineConfig = serde_json::from_value(v).unwrap();
    assert_eq!(p.plant.inertia_perturbation, 0.1);
    assert!(p.plant.friction.is_none());
    let mut wam = cfg.clone();
    wam.plant = delan_control::robots::wam7::wam_like();
    let text = serde_json::to_string(&wam).unwrap();
    assert_eq!(serde_json::from_str::<OnlineConfig>(&text).unwrap(), wam);
}

#[test]
fn wam_cosines_run_in_lockstep_with_every_model_on_the_wam_like_plant() {
    let mut cfg = small(ModelKind::Pd, "cos_0", "cos_1@2");
    cfg.robot = "wam7".into();
    cfg.trajectories = delan_control::TrajectoryKind::Cosine;
    cfg.cosine_duration = 0.4;
    cfg.iterations = 1;
    cfg.learner.network.width = 16;
    cfg.learner.epochs_per_trajectory = 2;
    cfg.plant = delan_control::robots::wam7::wam_like();
    for model in [
        ModelKind::Pd,
        ModelKind::Rne,
        ModelKind::Delan,
        ModelKind::Ffnn,
    ] {
        cfg.model = model.clone();
        let r = run_online(&cfg, &Catalog::builtin()).unwrap();
        assert!(
            r.test.tracking_error.is_finite() && r.train.tracking_error.is_finite(),
            "{model:?}"
        );
        assert_eq!(r.test.per_trajectory.len(), 1);
        if model.is_learned() {
            assert!(r.trainer_failures.is_empty(), "{:?}", r.trainer_failures);
            assert_eq!(r.snapshots_published, 2);
        }
    }
}

/// Answers a torque a thousand times the WAM's largest effort limit.
struct Huge;

impl FeedForward for Huge {
    fn inverse(
        &mut self,
        _: &[f64],
        _: &[f64],
        _: &[f64],
        tau: &mut [f64],
    ) -> delan_control::Result<()> {
        tau.fill(6e4);
        Ok(())
    }
}

fn short_wam(model: ModelKind) -> OnlineConfig {
    let mut cfg = small(model, "cos_0", "cos_1@2");
    cfg.robot = "wam7".into();
    cfg.trajectories = delan_control::TrajectoryKind::Cosine;
    cfg.cosine_duration = 0.4;
    cfg.iterations = 1;
    cfg.learner = LearnerConfig {
        network: LearnerNetwork {
            width: 16,
            ..LearnerNetwork::default()
        },
        epochs_per_trajectory: 2,
        ..delan_control::robots::wam7::learner()
    };
    cfg
}

#[test]
fn a_finite_but_absurd_feedforward_is_discarded_and_the_run_goes_on_as_pd() {
    // 6e4 Nm would make the simulated state overflow; beyond 10x the effort limits it is
    // discarded like a non-finite answer, so the arm runs on PD alone.
    let cfg = short_wam(ModelKind::Pd);
    let pd = run_online(&cfg, &Catalog::builtin()).unwrap();
    let ticks = Arc::new(Mutex::new(0));
    let sink = ticks.clone();
    let hooks = Hooks {
        feedforward: Some(Box::new(Huge)),
        on_execution: Some(Box::new(move |ex: &Execution| {
            *sink.lock().unwrap() += ex.feedforward_ticks
        })),
        ..Hooks::default()
    };
    let r = run_online_with(&cfg, &Catalog::builtin(), hooks).unwrap();
    let ticks = *ticks.lock().unwrap();
    assert!(ticks > 0);
    assert_eq!(r.realtime.deadline_misses, ticks);
    assert_eq!(r.test.tracking_error, pd.test.tracking_error);
    assert_eq!(r.train.tracking_error, pd.train.tracking_error);
}

#[test]
fn a_learner_of_some_joints_feeds_forward_only_those_and_trains_on_their_columns() {
    let mut cfg = short_wam(ModelKind::Ffnn);
    assert_eq!(cfg.learner.joints, Some(vec![0, 1, 2, 3]));
    let seen = Arc::new(Mutex::new(Vec::new()));
    let sink = seen.clone();
    let dofs = Arc::new(Mutex::new(Vec::new()));
    let dof_sink = dofs.clone();
    let lc = cfg.learner.clone();
    let hooks = Hooks {
        on_execution: Some(Box::new(move |ex: &Execution| {
            sink.lock().unwrap().push(ex.clone())
        })),
        learner: Some(Box::new(move || {
            Ok(Box::new(Recording {
                inner: NetworkLearner::new(
                    ModelKind::Ffnn,
                    4,
                    &lc,
                    0,
                    &delan_core::Registry::core(),
                )?,
                seen: dof_sink,
            }) as Box<dyn Learner>)
        })),
        ..Hooks::default()
    };
    let r = run_online_with(&cfg, &Catalog::builtin(), hooks).unwrap();
    assert!(r.test_model_version > 0);
    let exs = seen.lock().unwrap();
    let tested = exs.iter().find(|e| e.label == "cos_1@2").unwrap();
    let mut moved = 0;
    for row in tested.tau_ff.chunks(7) {
        assert_eq!(&row[4..], &[0.0; 3], "the wrist gets no feed-forward");
        moved += row[..4].iter().filter(|v| **v != 0.0).count();
    }
    assert!(moved > 0, "the learned joints get the model's torques");
    // The trainer got 4-column samples equal to joints 0-3 of the executed steps.
    let got = dofs.lock().unwrap();
    let train = exs.iter().find(|e| e.label == "cos_0").unwrap();
    let full = train.samples(cfg.learner.sample_stride);
    let (n_dof, tau) = &got[0];
    assert_eq!(*n_dof, 4);
    let want: Vec<f64> = full.tau.chunks(7).flat_map(|r| r[..4].to_vec()).collect();
    assert_eq!(tau, &want);

    // A learner that leaves out a joint the trajectory moves is refused, naming it.
    cfg.learner.joints = Some(vec![0, 1, 2]);
    let e = run_online(&cfg, &Catalog::builtin())
        .unwrap_err()
        .to_string();
    assert!(e.contains("moves joint 3") && e.contains("cos_0"), "{e}");
    // Bad selections are configuration errors naming the rule.
    for (joints, msg) in [
        (vec![], "is empty"),
        (vec![0, 7], "names joint 7"),
        (vec![1, 0], "strictly increasing"),
    ] {
        cfg.learner.joints = Some(joints);
        let e = run_online(&cfg, &Catalog::builtin())
            .unwrap_err()
            .to_string();
        assert!(e.contains(msg), "{e}");
    }
    // All joints of the WAM: the wrist then gets the model's torques too.
    cfg.learner.joints = None;
    let r = run_online(&cfg, &Catalog::builtin()).unwrap();
    assert!(r.test.tracking_error.is_finite());
}

/// Joint count and torques of each batch of samples a learner was given.
type SeenSamples = Arc<Mutex<Vec<(usize, Vec<f64>)>>>;

/// Records the joint count and torques of the samples it is given.
struct Recording {
    inner: NetworkLearner,
    seen: SeenSamples,
}

impl Learner for Recording {
    fn add_samples(&mut self, samples: &Samples) -> delan_control::Result<()> {
        self.seen
            .lock()
            .unwrap()
            .push((samples.n_dof, samples.tau.clone()));
        self.inner.add_samples(samples)
    }
    fn epoch(&mut self) -> delan_control::Result<EpochOutput> {
        self.inner.epoch()
    }
}
