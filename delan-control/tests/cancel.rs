//! A run asked to stop (a Ctrl-C in Python, a caller's timeout) returns `Error::Cancelled`
//! soon, from inside the control loop or from waiting on lockstep epochs, and leaves no
//! recording behind.
use delan_control::request::OnlineRequest;
use delan_control::{Catalog, Error, Hooks};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn request(model: &str, record: Option<std::path::PathBuf>) -> OnlineRequest {
    let mut r: OnlineRequest = serde_json::from_value(serde_json::json!({
        "robot": "two-link", "model": model, "iterations": 50,
        "data": concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz"),
    }))
    .unwrap();
    r.record = record;
    r
}

/// Runs `req` with a cancel flag set `after` from another thread; the result and how long
/// the run went on after the flag was set.
fn cancelled_after(req: &OnlineRequest, after: Duration) -> (Result<(), Error>, Duration) {
    let flag = Arc::new(AtomicBool::new(false));
    let setter = {
        let flag = flag.clone();
        std::thread::spawn(move || {
            std::thread::sleep(after);
            flag.store(true, Ordering::Relaxed);
            Instant::now()
        })
    };
    let hooks = Hooks {
        cancel: Some(flag),
        ..Hooks::default()
    };
    let out = req.run_with(&Catalog::builtin(), hooks).map(|_| ());
    let end = Instant::now();
    let set_at = setter.join().unwrap();
    (out, end.saturating_duration_since(set_at))
}

#[test]
fn a_learning_run_stops_while_training_and_records_nothing() {
    let dir = std::env::temp_dir().join(format!("delan-cancel-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rec = dir.join("run.mcap");
    // 50 passes of DeLaN learning would take minutes; the flag comes after half a second.
    let (out, late) = cancelled_after(
        &request("delan", Some(rec.clone())),
        Duration::from_millis(500),
    );
    assert!(matches!(out, Err(Error::Cancelled)), "{out:?}");
    // Generous for a loaded machine: the point is that it does not run to the end.
    assert!(
        late < Duration::from_secs(20),
        "stopped {late:?} after the flag"
    );
    assert!(!rec.exists(), "a cancelled run leaves no recording");
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
    assert!(left.is_empty(), "no temporary file either: {left:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_flag_set_before_the_run_stops_it_at_its_first_step() {
    let hooks = Hooks {
        cancel: Some(Arc::new(AtomicBool::new(true))),
        ..Hooks::default()
    };
    let out = request("pd", None).run_with(&Catalog::builtin(), hooks);
    assert!(matches!(out, Err(Error::Cancelled)), "{out:?}");
    // Unset, the same run goes to its end.
    let hooks = Hooks {
        cancel: Some(Arc::new(AtomicBool::new(false))),
        ..Hooks::default()
    };
    assert!(request("pd", None)
        .run_with(&Catalog::builtin(), hooks)
        .is_ok());
}
