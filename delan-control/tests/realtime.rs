//! Real-time clock: the loop keeps 500 Hz wall-clock pace while the trainer thread trains.
//! A test binary of its own so no other test competes for the two cores.
use delan_control::Catalog;
use delan_control::{run_online, Clock, LearnerConfig, LearnerNetwork, ModelKind, OnlineConfig};
use std::path::PathBuf;

#[test]
fn realtime_keeps_pace_while_training() {
    // One tensor thread for the trainer, one core left for the loop.
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let mut cfg = OnlineConfig {
        model: ModelKind::Delan,
        train: vec!["a".into()],
        test: vec!["e".into()],
        data: PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/character_data.npz"),
        learner: LearnerConfig {
            network: LearnerNetwork {
                width: 32,
                ..LearnerNetwork::default()
            },
            sample_stride: 5,
            ..LearnerConfig::default()
        },
        ..OnlineConfig::default()
    };
    cfg.clock = Clock::Realtime;
    cfg.iterations = 2;
    cfg.character.duration = 1.0;
    let r = run_online(&cfg, &Catalog::builtin()).unwrap();
    println!(
        "realtime: {} snapshots, {} swaps, overruns {}, misses {}, step {:?}, ff {:?}",
        r.snapshots_published,
        r.model_swaps,
        r.realtime.control_overruns,
        r.realtime.deadline_misses,
        r.realtime.latency.control_step,
        r.realtime.latency.feedforward
    );
    println!("wake lateness {:?}", r.realtime.latency.wake);
    println!(
        "SCHED_FIFO {}, mlockall {}, loop CPU {:?}, loop thread {:?}, steal {:.2} s, overruns {:?}",
        r.realtime.realtime_priority,
        r.realtime.memory_locked,
        r.realtime.loop_cpu,
        r.realtime.loop_usage,
        r.realtime.steal_seconds,
        r.realtime.overruns
    );
    // Nothing the loop touches is mapped for the first time inside it: with memory locked
    // (where permitted) the loop thread takes no page fault at all.
    if r.realtime.memory_locked {
        assert_eq!(
            r.realtime.loop_usage.minor_faults + r.realtime.loop_usage.major_faults,
            0
        );
    }
    assert!(r.realtime.sim_seconds_per_wall_second < 1.2, "not paced");
    assert!(r.realtime.latency.control_step.count > 1000);
    assert!(r.snapshots_published > 0);
    // Truly asynchronous: models arrive and are swapped in while a trajectory runs.
    assert!(
        r.executions.iter().any(|e| e.swaps > 1),
        "{:?}",
        r.executions
    );
    // Allow a little scheduling noise on a shared machine, but not a lagging loop.
    let steps = r.realtime.latency.control_step.count;
    assert!(
        r.realtime.control_overruns * 100 <= steps,
        "{} overruns",
        r.realtime.control_overruns
    );
}
