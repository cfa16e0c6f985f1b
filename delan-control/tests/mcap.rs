//! MCAP recordings under damage: flipped bits (chunk CRC, data-section CRC, summary CRC),
//! files cut short at many offsets (complete chunks recovered, the cut trajectory left out),
//! atomic replacement and the lock on the target. Synthetic executions keep it fast.
use delan_control::controller::{Execution, Phase};
use delan_control::mcap_log::{read_dataset, read_recording, RecordedTrajectory, Recorder};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("delan-mcap-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join(name);
    let _ = std::fs::remove_file(&p);
    p
}

/// An execution of `len` steps of a 2-joint arm with values that differ at every step.
fn execution(index: usize, len: usize) -> Execution {
    let n = 2;
    let f = |k: usize, c: f64| -> Vec<f64> {
        (0..len * n)
            .map(|i| ((i + k) as f64 * 0.001 + c).sin() * (1.0 + index as f64))
            .collect()
    };
    Execution {
        index,
        label: format!("x{index}"),
        phase: Phase::Train,
        iteration: 0,
        n_dof: n,
        dt: 0.002,
        q_des: f(0, 0.1),
        qd_des: f(1, 0.2),
        qdd_des: f(2, 0.3),
        q: f(3, 0.4),
        qd: f(4, 0.5),
        qdd: f(5, 0.6),
        tau: f(6, 0.7),
        tau_ff: f(7, 0.8),
        version: vec![0; len],
        swaps: Vec::new(),
        deadline_misses: 0,
        feedforward_ticks: 0,
        control_overruns: 0,
        step_ns: Vec::new(),
        feedforward_ns: Vec::new(),
        wake_ns: Vec::new(),
        usage: Default::default(),
    }
}

/// Three executions of 6,000 steps: about 12 MB of JSON in several 1 MiB chunks.
fn record(path: &Path) -> Vec<Execution> {
    let exs: Vec<Execution> = (0..3).map(|i| execution(i, 6000)).collect();
    let mut r = Recorder::create(path, &BTreeMap::new()).unwrap();
    for ex in &exs {
        r.write_execution(ex).unwrap();
    }
    r.finish().unwrap();
    exs
}

fn same(r: &RecordedTrajectory, ex: &Execution) {
    assert_eq!(r.index, ex.index);
    assert_eq!(r.label, ex.label);
    assert_eq!(r.q, ex.q);
    assert_eq!(r.qd, ex.qd);
    assert_eq!(r.qdd, ex.qdd);
    assert_eq!(r.tau, ex.tau);
    assert_eq!(r.tau_ff, ex.tau_ff);
}

/// (offset, length) of every top-level record with `opcode`.
fn records(buf: &[u8], opcode: u8) -> Vec<(usize, usize)> {
    let mut pos = 8;
    let mut out = Vec::new();
    while pos + 9 <= buf.len() {
        let len = u64::from_le_bytes(buf[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if buf[pos] == opcode {
            out.push((pos, 9 + len));
        }
        if buf[pos] == 0x02 {
            break; // footer
        }
        pos += 9 + len;
    }
    out
}

const CHUNK: u8 = 0x06;
const DATA_END: u8 = 0x0F;

fn shared_recording() -> (Vec<u8>, Vec<Execution>) {
    use std::sync::OnceLock;
    static R: OnceLock<(Vec<u8>, Vec<Execution>)> = OnceLock::new();
    R.get_or_init(|| {
        let p = tmp("shared.mcap");
        let exs = record(&p);
        (std::fs::read(&p).unwrap(), exs)
    })
    .clone()
}

#[test]
fn complete_recording_round_trips() {
    let (buf, exs) = shared_recording();
    let p = tmp("complete.mcap");
    std::fs::write(&p, &buf).unwrap();
    let rec = read_recording(&p).unwrap();
    assert_eq!(rec.recovery, None);
    assert_eq!(rec.trajectories.len(), 3);
    for (r, ex) in rec.trajectories.iter().zip(&exs) {
        same(r, ex);
    }
    assert!(records(&buf, CHUNK).len() >= 4, "want several chunks");
}

#[test]
fn a_flipped_bit_inside_any_chunk_names_the_chunk() {
    let (buf, _) = shared_recording();
    let chunks = records(&buf, CHUNK);
    let p = tmp("flipped.mcap");
    for (k, (off, len)) in chunks.iter().enumerate() {
        // Past the header, inside the compressed records, and near the chunk's end.
        for at in [off + len / 2, off + len - 3] {
            for bit in [0u8, 5] {
                let mut b = buf.clone();
                b[at] ^= 1 << bit;
                std::fs::write(&p, &b).unwrap();
                let e = read_recording(&p).unwrap_err().to_string();
                assert!(
                    e.contains(&format!("chunk {k} at byte {off}")),
                    "flip at {at} (chunk {k}): {e}"
                );
            }
        }
    }
}

#[test]
fn a_flipped_bit_outside_the_chunks_fails_a_section_crc() {
    let (buf, _) = shared_recording();
    let p = tmp("flipped_other.mcap");
    let (first, _) = records(&buf, CHUNK)[0];
    let (data_end, _) = records(&buf, DATA_END)[0];
    let cases = [
        // The first chunk's start-time field, which the chunk CRC does not cover.
        (first + 9, "data section CRC"),
        // The metadata record before the chunks.
        (first - 20, "data section CRC"),
        // The summary section.
        (data_end + 40, "summary section"),
    ];
    for (at, want) in cases {
        let mut b = buf.clone();
        b[at] ^= 0x10;
        std::fs::write(&p, &b).unwrap();
        let e = read_recording(&p).unwrap_err().to_string();
        assert!(e.contains(want), "flip at {at}: {e}");
    }
}

/// Writes `len` into the length field of the record at `at`.
fn set_len(b: &mut [u8], at: usize, len: u64) {
    b[at + 1..at + 9].copy_from_slice(&len.to_le_bytes());
}

/// A complete recording (footer and end magic in place) whose length fields are damaged is
/// damaged, not cut short: before the fix a length running past the file's end read as a
/// truncation ("cut short (no footer)") and the data-section CRC was never reached.
#[test]
fn a_damaged_length_in_a_complete_recording_is_damage_not_a_cut() {
    let (buf, _) = shared_recording();
    let chunks = records(&buf, CHUNK);
    let (data_end, _) = records(&buf, DATA_END)[0];
    let p = tmp("bad_length.mcap");
    let read_err = |b: &[u8]| -> String {
        std::fs::write(&p, b).unwrap();
        match read_recording(&p) {
            Ok(rec) => panic!("a damaged file loaded, recovery {:?}", rec.recovery),
            Err(e) => e.to_string(),
        }
    };
    for (k, &(off, len)) in chunks.iter().enumerate() {
        let body = (len - 9) as u64;
        // Past the end of the file, the largest length, into the data end record and into
        // the summary section: each runs past the data end record, which the footer locates.
        for bad in [
            body + buf.len() as u64,
            u64::MAX,
            (data_end - off - 9 + 5) as u64,
            (data_end - off - 9 + 20) as u64,
        ] {
            let mut b = buf.clone();
            set_len(&mut b, off, bad);
            let e = read_err(&b);
            assert!(!e.contains("cut short"), "chunk {k}, length {bad}: {e}");
            assert!(
                e.contains(&format!("chunk {k} at byte {off}"))
                    && e.contains(&format!("claims {bad} bytes"))
                    && e.contains("damaged")
                    && e.contains("bad_length.mcap")
                    && e.contains("data section CRC"),
                "chunk {k}, length {bad}: {e}"
            );
        }
        // Shorter: the next record would start inside this chunk's compressed data.
        for bad in [body - 100, body / 2, 0] {
            let mut b = buf.clone();
            set_len(&mut b, off, bad);
            let e = read_err(&b);
            assert!(
                !e.contains("cut short") && e.contains("data section CRC"),
                "chunk {k}, length {bad}: {e}"
            );
        }
    }
    // The records before the chunks (header, schemas, metadata) and the data end record.
    let mut pos = 8;
    while pos < chunks[0].0 {
        let len = u64::from_le_bytes(buf[pos + 1..pos + 9].try_into().unwrap());
        let mut b = buf.clone();
        set_len(&mut b, pos, len + buf.len() as u64);
        let e = read_err(&b);
        assert!(
            !e.contains("cut short")
                && e.contains(&format!("at byte {pos}"))
                && e.contains("data section CRC"),
            "record 0x{:02x} at {pos}: {e}",
            buf[pos]
        );
        pos += 9 + len as usize;
    }
    let mut b = buf.clone();
    set_len(&mut b, data_end, 1 << 40);
    let e = read_err(&b);
    assert!(
        !e.contains("cut short") && e.contains(&format!("{data_end}")),
        "{e}"
    );
    // The summary section's records must end at the footer: the first one's length made
    // huge or one short is damage too (before, the first read as "only the summary is cut"
    // and the file loaded with its summary CRC unchecked).
    let summary = data_end + 13;
    assert_ne!(buf[summary], 0x02, "the recorder writes a summary section");
    let len = u64::from_le_bytes(buf[summary + 1..summary + 9].try_into().unwrap());
    for bad in [len + buf.len() as u64, len - 1] {
        let mut b = buf.clone();
        set_len(&mut b, summary, bad);
        let e = read_err(&b);
        assert!(!e.contains("cut short") && e.contains("damaged"), "{e}");
        if bad > len {
            assert!(
                e.contains(&format!("at byte {summary} claims {bad} bytes"))
                    && e.contains("running past the footer record"),
                "{e}"
            );
        }
    }
    // A writer may store 0 for "no data-section CRC": the damage is still named, and no
    // CRC is claimed to fail.
    let mut zero = buf.clone();
    zero[data_end + 9..data_end + 13].copy_from_slice(&[0; 4]);
    std::fs::write(&p, &zero).unwrap();
    assert_eq!(read_recording(&p).unwrap().recovery, None);
    let (off, _) = chunks[1];
    set_len(&mut zero, off, u64::MAX);
    let e = read_err(&zero);
    assert!(
        !e.contains("cut short")
            && e.contains(&format!("chunk 1 at byte {off}"))
            && e.contains("damaged")
            && !e.contains("CRC"),
        "{e}"
    );
}

#[test]
fn a_recording_cut_short_recovers_its_complete_chunks() {
    let (buf, exs) = shared_recording();
    let chunks = records(&buf, CHUNK);
    let (data_end, _) = records(&buf, DATA_END)[0];
    let p = tmp("cut.mcap");
    let mut seen_partial = false;
    for k in 1..=12 {
        let cut = buf.len() * k / 13;
        std::fs::write(&p, &buf[..cut]).unwrap();
        let whole_chunks = chunks.iter().filter(|(o, l)| o + l <= cut).count();
        match read_recording(&p) {
            Ok(rec) if cut > data_end => {
                // Only the summary is cut: all data is there and verified.
                assert_eq!(rec.recovery, None, "cut {cut}");
                assert_eq!(rec.trajectories.len(), 3);
            }
            Ok(rec) => {
                let r = rec.recovery.expect("a cut file reports its recovery");
                assert_eq!(r.file_bytes, cut as u64);
                assert_eq!(r.chunks, whole_chunks, "cut {cut}");
                assert!(r.kept_bytes <= cut as u64 && r.kept_bytes > 0);
                assert_eq!(r.trajectories, rec.trajectories.len());
                // The recovered trajectories are exactly the first executions, sample for
                // sample; the one in progress at the cut is left out.
                for (t, ex) in rec.trajectories.iter().zip(&exs) {
                    same(t, ex);
                }
                if !r.dropped.is_empty() {
                    seen_partial = true;
                    assert_eq!(r.dropped, vec![rec.trajectories.len()]);
                }
                let msg = r.to_string();
                assert!(
                    msg.contains(&format!("{whole_chunks} complete chunks"))
                        && msg.contains(&format!("of {cut} bytes")),
                    "{msg}"
                );
            }
            Err(e) => {
                // Cut before the first trajectory was complete.
                let e = e.to_string();
                assert!(
                    e.contains("cut short") && e.contains("nothing usable"),
                    "{e}"
                );
                assert!(cut < chunks[chunks.len() / 2].0, "cut {cut}: {e}");
            }
        }
    }
    assert!(seen_partial, "no cut fell inside a trajectory");
    // The dataset reader hands the recovery on.
    std::fs::write(&p, &buf[..buf.len() * 3 / 4]).unwrap();
    let (ds, recovery) = read_dataset(&p).unwrap();
    assert!(recovery.is_some());
    assert!(!ds.trajectories.is_empty());
    // Cut inside the header: not an MCAP at all.
    std::fs::write(&p, &buf[..5]).unwrap();
    assert!(read_recording(&p).is_err());
}

#[test]
fn the_recording_replaces_the_target_only_when_finished() {
    let p = tmp("atomic.mcap");
    std::fs::write(&p, "old").unwrap();
    let dir = p.parent().unwrap().to_path_buf();
    let temps = || -> Vec<PathBuf> {
        std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|q| {
                q.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with(".atomic.tmp-")
            })
            .collect()
    };
    {
        let mut r = Recorder::create(&p, &BTreeMap::new()).unwrap();
        r.write_execution(&execution(0, 3000)).unwrap();
        r.write_execution(&execution(1, 3000)).unwrap();
        // Meanwhile the target is the old file, and a second recorder is refused.
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old");
        let e = Recorder::create(&p, &BTreeMap::new())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("being written by pid"), "{e}");
        // What a crash now would leave: the partial recording, recoverable.
        let t = temps();
        assert_eq!(t.len(), 1, "{t:?}");
        assert!(t[0].extension().is_some_and(|e| e == "mcap"));
        let copy = tmp("crashed.mcap");
        std::fs::copy(&t[0], &copy).unwrap();
        let rec = read_recording(&copy).unwrap();
        let r = rec.recovery.unwrap();
        assert!(r.chunks >= 1 && rec.trajectories.len() <= 2, "{r}");
        // Dropped without finish (a failed run): the target stays, the temp goes.
    }
    assert_eq!(std::fs::read_to_string(&p).unwrap(), "old");
    assert!(temps().is_empty());
    let mut r = Recorder::create(&p, &BTreeMap::new()).unwrap();
    r.write_execution(&execution(0, 100)).unwrap();
    r.finish().unwrap();
    assert!(temps().is_empty());
    let rec = read_recording(&p).unwrap();
    same(&rec.trajectories[0], &execution(0, 100));
}
