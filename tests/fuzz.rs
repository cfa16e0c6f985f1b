//! Fuzzing as bounded property tests (issue 11 item 12): random and mutated bytes into the
//! URDF loader, the MCAP reader and the `delan dynamics` case parser. Every case must end in
//! an error or a valid result: no panic, no abort, no stack overflow, and a bounded peak of
//! live heap memory.
//!
//! The bound is enforced by this test binary's global allocator: it counts the live heap
//! bytes of each thread, records their peak, and refuses (returns null, which aborts the
//! binary with "memory allocation of N bytes failed") any allocation that would take the
//! thread above [`HARD_CAP`] while a fuzz case runs. After each case the peak is checked
//! against the target's stated bound, `PER_BYTE * input length + BASE`.
//!
//! Case counts per target are the `CASES_*` constants (PROPTEST_CASES overrides them). The
//! seed is fixed so CI runs the same cases every time; `FUZZ_SEED=<u64>` explores others
//! (e.g. a long local run: `FUZZ_SEED=$RANDOM PROPTEST_CASES=100000 cargo test --test
//! fuzz`).
use proptest::prelude::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

// ---- the counting allocator ----

struct Counting;

thread_local! {
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
    static CAP: Cell<usize> = const { Cell::new(usize::MAX) };
}

/// No single fuzz case may hold more than this at once (the process aborts if it tries).
const HARD_CAP: usize = 512 << 20;

fn grow(by: usize) -> bool {
    LIVE.try_with(|live| {
        let now = live.get().saturating_add(by);
        if now > CAP.try_with(Cell::get).unwrap_or(usize::MAX) {
            return false;
        }
        live.set(now);
        let _ = PEAK.try_with(|p| p.set(p.get().max(now)));
        true
    })
    .unwrap_or(true)
}

fn shrink(by: usize) {
    let _ = LIVE.try_with(|live| live.set(live.get().saturating_sub(by)));
}

// SAFETY: every call is forwarded to the system allocator unchanged; the bookkeeping only
// touches const-initialised thread-locals without destructors, which never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !grow(layout.size()) {
            return std::ptr::null_mut();
        }
        let p = System.alloc(layout);
        if p.is_null() {
            shrink(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if !grow(layout.size()) {
            return std::ptr::null_mut();
        }
        let p = System.alloc_zeroed(layout);
        if p.is_null() {
            shrink(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout);
        shrink(layout.size());
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let old = layout.size();
        if new_size > old && !grow(new_size - old) {
            return std::ptr::null_mut();
        }
        let p = System.realloc(ptr, layout, new_size);
        if p.is_null() {
            if new_size > old {
                shrink(new_size - old);
            }
        } else if new_size < old {
            shrink(old - new_size);
        }
        p
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// Runs `f` with the hard cap in force and returns its result and the peak of live heap
/// bytes it added on this thread.
fn measured<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let base = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(base));
    CAP.with(|c| c.set(base.saturating_add(HARD_CAP)));
    let out = f();
    CAP.with(|c| c.set(usize::MAX));
    let peak = PEAK.with(Cell::get) - base;
    (out, peak)
}

fn config(cases: u32) -> ProptestConfig {
    fn env<T: std::str::FromStr>(k: &str) -> Option<T> {
        std::env::var(k).ok().and_then(|s| s.parse().ok())
    }
    ProptestConfig {
        cases: env("PROPTEST_CASES").unwrap_or(cases),
        failure_persistence: None,
        rng_seed: proptest::test_runner::RngSeed::Fixed(env("FUZZ_SEED").unwrap_or(11)),
        ..ProptestConfig::default()
    }
}

/// The accounting sees allocations, frees and growth, and the cap refuses what exceeds it.
#[test]
fn the_counting_allocator_counts_and_caps() {
    let (_, peak) = measured(|| {
        let mut v: Vec<u8> = Vec::with_capacity(1 << 20);
        v.resize(3 << 20, 1);
        drop(v);
        Vec::<u8>::with_capacity(1 << 10)
    });
    assert!((3 << 20..4 << 20).contains(&peak), "{peak}");
    let (p, _) = measured(|| {
        // Through the allocator object itself: a request via std::alloc::alloc whose result
        // is only tested for null may be optimised away.
        let layout = Layout::from_size_align(HARD_CAP + 1, 8).unwrap();
        // SAFETY: a plain allocation request, freed below if it succeeded.
        let p = unsafe { ALLOC.alloc(layout) };
        if !p.is_null() {
            // SAFETY: allocated just above with this layout.
            unsafe { ALLOC.dealloc(p, layout) };
        }
        p.is_null()
    });
    assert!(p, "an allocation above the cap was granted");
}

// ---- mutations ----

/// One edit of a byte string.
#[derive(Clone, Debug)]
enum Edit {
    Flip(usize, u8),
    Set(usize, u8),
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    Truncate(usize),
    /// Copies a range elsewhere (duplicates tags, records, nesting).
    Splice(usize, usize, usize),
    /// Writes a little-endian u64 (MCAP lengths) at a position.
    U64(usize, u64),
}

fn edit() -> impl Strategy<Value = Edit> {
    let at = any::<usize>();
    prop_oneof![
        (at, 0u8..8).prop_map(|(i, b)| Edit::Flip(i, b)),
        (at, any::<u8>()).prop_map(|(i, v)| Edit::Set(i, v)),
        (at, prop::collection::vec(any::<u8>(), 1..16)).prop_map(|(i, v)| Edit::Insert(i, v)),
        (at, 1usize..64).prop_map(|(i, n)| Edit::Delete(i, n)),
        at.prop_map(Edit::Truncate),
        (at, at, 1usize..512).prop_map(|(a, b, n)| Edit::Splice(a, b, n)),
        (
            at,
            prop_oneof![
                Just(u64::MAX),
                Just(1u64 << 40),
                Just(1u64 << 31),
                any::<u64>(),
                0u64..64
            ]
        )
            .prop_map(|(i, v)| Edit::U64(i, v)),
    ]
}

fn apply(mut b: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        if b.is_empty() {
            break;
        }
        let n = b.len();
        match *e {
            Edit::Flip(i, bit) => b[i % n] ^= 1 << bit,
            Edit::Set(i, v) => b[i % n] = v,
            Edit::Insert(i, ref v) => {
                let i = i % (n + 1);
                b.splice(i..i, v.iter().copied());
            }
            Edit::Delete(i, k) => {
                let i = i % n;
                b.drain(i..(i + k).min(n));
            }
            Edit::Truncate(i) => b.truncate(i % n),
            Edit::Splice(from, to, k) => {
                let from = from % n;
                let piece: Vec<u8> = b[from..(from + k).min(n)].to_vec();
                let to = to % (n + 1);
                b.splice(to..to, piece);
            }
            Edit::U64(i, v) => {
                if n >= 8 {
                    let i = i % (n - 7);
                    b[i..i + 8].copy_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    b
}

// ---- targets ----

/// Peak heap of a URDF load: at most 400 bytes per input byte + 8 MiB (quick-xml's pass,
/// RustyXML's tree and its re-serialisation, serde-xml-rs; the bundled panda, 15 KB, peaks
/// near 1.3 MB).
const URDF_PER_BYTE: usize = 400;
const URDF_BASE: usize = 8 << 20;
const CASES_URDF: u32 = 2000;

fn urdf_case(bytes: &[u8]) -> Result<(), TestCaseError> {
    let text = String::from_utf8_lossy(bytes);
    let (res, peak) = measured(|| {
        delan_sim::model_from_str(&text, &delan_sim::UrdfOptions::new()).map(|m| m.nv())
    });
    let bound = URDF_PER_BYTE * bytes.len() + URDF_BASE;
    prop_assert!(peak <= bound, "peak {peak} B > {bound} B ({res:?})");
    if let Ok(nv) = res {
        prop_assert!(nv <= 64);
    }
    Ok(())
}

fn bundled_urdf() -> impl Strategy<Value = Vec<u8>> {
    prop::sample::select(vec![
        delan_sim::robots::TWO_LINK_URDF,
        delan_sim::robots::WAM7_URDF,
        delan_sim::robots::PANDA_URDF,
    ])
    .prop_map(|s| s.as_bytes().to_vec())
}

proptest! {
    #![proptest_config(config(CASES_URDF))]
    #[test]
    fn urdf_mutated(base in bundled_urdf(), edits in prop::collection::vec(edit(), 1..6)) {
        urdf_case(&apply(base, &edits))?;
    }

    #[test]
    fn urdf_random(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        urdf_case(&bytes)?;
    }

    #[test]
    fn urdf_random_tags(parts in prop::collection::vec(prop::sample::select(vec![
        "<robot name='r'>", "</robot>", "<link name='a'>", "<link name='b'>", "</link>",
        "<joint name='j' type='revolute'>", "<joint name='k' type='mimic'>", "</joint>",
        "<parent link='a'/>", "<child link='b'/>", "<mimic joint='j'/>", "<x>", "</x>",
        "<inertial><mass value='1'/><inertia ixx='1' iyy='1' izz='1' ixy='0' ixz='0' iyz='0'/></inertial>",
        "<axis xyz='0 0 1'/>", "<origin xyz='1e308 0 0'/>", "<!--", "-->", "<![CDATA[", "]]>", "&amp;", "&x;",
    ]), 0..400)) {
        urdf_case(parts.concat().as_bytes())?;
    }
}

/// Peak heap of reading a recording held in memory: at most 64 bytes per input byte +
/// 64 MiB (a chunk is decompressed whole, at most MAX_CHUNK_BYTES but in practice the
/// recorder's 1 MiB, plus zstd's window of at most 16 MiB, plus the parsed messages).
const MCAP_PER_BYTE: usize = 64;
const MCAP_BASE: usize = 64 << 20;
const CASES_MCAP: u32 = 2000;

fn mcap_case(bytes: &[u8]) -> Result<(), TestCaseError> {
    let (res, peak) = measured(|| {
        delan_control::mcap_log::parse_recording(bytes, Path::new("fuzz.mcap")).map(|r| {
            // A valid result is consistent: every trajectory's arrays have n_dof columns.
            r.trajectories
                .iter()
                .all(|t| t.n_dof > 0 && t.q.len() % t.n_dof == 0 && t.q.len() == t.tau.len())
        })
    });
    let bound = MCAP_PER_BYTE * bytes.len() + MCAP_BASE;
    prop_assert!(
        peak <= bound,
        "peak {peak} B > {bound} B ({:?})",
        res.as_ref().err()
    );
    if let Ok(consistent) = res {
        prop_assert!(consistent);
    }
    Ok(())
}

/// A small complete recording: two executions of 400 steps of a 2-joint arm.
fn recording() -> Vec<u8> {
    use std::sync::OnceLock;
    static R: OnceLock<Vec<u8>> = OnceLock::new();
    R.get_or_init(|| {
        use delan_control::controller::{Execution, Phase};
        let dir = std::env::temp_dir().join(format!("delan-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("corpus.mcap");
        let mut rec =
            delan_control::mcap_log::Recorder::create(&path, &Default::default()).unwrap();
        for index in 0..2 {
            let len = 400;
            let v = |c: f64| (0..2 * len).map(|i| (i as f64 * 0.01 + c).sin()).collect();
            rec.write_execution(&Execution {
                index,
                label: format!("t{index}"),
                phase: Phase::Train,
                iteration: 0,
                n_dof: 2,
                dt: 0.002,
                q_des: v(0.0),
                qd_des: v(0.1),
                qdd_des: v(0.2),
                q: v(0.3),
                qd: v(0.4),
                qdd: v(0.5),
                tau: v(0.6),
                tau_ff: v(0.7),
                version: vec![0; len],
                swaps: Vec::new(),
                deadline_misses: 0,
                feedforward_ticks: 0,
                control_overruns: 0,
                step_ns: Vec::new(),
                feedforward_ns: Vec::new(),
                wake_ns: Vec::new(),
                usage: Default::default(),
            })
            .unwrap();
        }
        rec.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        bytes
    })
    .clone()
}

#[test]
fn the_mcap_corpus_reads_back() {
    let (r, peak) = measured(|| {
        delan_control::mcap_log::parse_recording(&recording(), Path::new("c.mcap")).unwrap()
    });
    assert_eq!(r.trajectories.len(), 2);
    assert!(peak < MCAP_BASE, "{peak}");
}

proptest! {
    #![proptest_config(config(CASES_MCAP))]
    #[test]
    fn mcap_mutated(edits in prop::collection::vec(edit(), 1..5)) {
        mcap_case(&apply(recording(), &edits))?;
    }

    #[test]
    fn mcap_random(tail in prop::collection::vec(any::<u8>(), 0..4096)) {
        // With the magic, so the reader gets past the first check.
        let mut b = b"\x89MCAP0\r\n".to_vec();
        b.extend(tail);
        mcap_case(&b)?;
    }
}

/// Peak heap of parsing a case file: at most 64 bytes per input byte + 1 MiB
/// (serde_json's Value tree, then the cases).
const CASES_PER_BYTE: usize = 64;
const CASES_BASE: usize = 1 << 20;
const CASES_JSON: u32 = 2000;

fn cases_case(bytes: &[u8]) -> Result<(), TestCaseError> {
    let text = String::from_utf8_lossy(bytes);
    let (res, peak) = measured(|| delan_sim::cases::parse_cases(&text));
    let bound = CASES_PER_BYTE * bytes.len() + CASES_BASE;
    prop_assert!(peak <= bound, "peak {peak} B > {bound} B");
    if let Ok(cases) = res {
        for c in cases {
            prop_assert!(c
                .q
                .iter()
                .chain(&c.v)
                .chain(&c.a)
                .chain(&c.tau_in)
                .all(|x| x.is_finite()));
        }
    }
    Ok(())
}

const CASES_DOC: &str = r#"{"robot": "wam7", "cases": [
 {"q": [0.1, -0.2, 0.3, 1.0, 0, 0, 0], "v": [1, 2, 3, 4, 5, 6, 7], "a": [0, 0, 0, 0, 0, 0, 0],
  "tau_in": [1e-3, 2, -3, 4, 5, 6, 7], "tau_rnea": [1, 2, 3, 4, 5, 6, 7]},
 {"q": [0, 0, 0, 0, 0, 0, 0], "v": [0, 0, 0, 0, 0, 0, 0], "a": [1, 1, 1, 1, 1, 1, 1],
  "tau_in": [0, 0, 0, 0, 0, 0, 0]}]}"#;

proptest! {
    #![proptest_config(config(CASES_JSON))]
    #[test]
    fn cases_mutated(edits in prop::collection::vec(edit(), 1..6)) {
        cases_case(&apply(CASES_DOC.as_bytes().to_vec(), &edits))?;
    }

    #[test]
    fn cases_random(bytes in prop::collection::vec(any::<u8>(), 0..1024)) {
        cases_case(&bytes)?;
    }

    #[test]
    fn cases_random_tokens(parts in prop::collection::vec(prop::sample::select(vec![
        "{", "}", "[", "]", ",", ":", "\"cases\"", "\"q\"", "\"v\"", "\"a\"", "\"tau_in\"",
        "1", "-2.5e3", "1e400", "null", "true", "\"x\"",
    ]), 0..600)) {
        cases_case(parts.concat().as_bytes())?;
    }
}

// ---- loaders that read files: scratch space per thread (the tests run in parallel) ----

/// A directory of this thread's own, in memory where the system has /dev/shm (a case then
/// costs microseconds instead of a disk write).
fn scratch_dir(tag: &str) -> std::path::PathBuf {
    let shm = Path::new("/dev/shm");
    let base = if shm.is_dir() {
        shm.to_path_buf()
    } else {
        std::env::temp_dir()
    };
    let d = base.join(format!(
        "delan-fuzz-{}-{tag}-{:?}",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Peak heap of `delan_core::dataset::load` on an `.npz`: at most 4 MiB plus 8192 bytes per
/// input byte. A deflated member may claim up to 1040 bytes per compressed byte (more is
/// refused before reading), float32 members double as f64, and a trajectory without qd/qdd
/// gets both estimated (two more arrays of q's size plus the Savitzky-Golay scratch).
const NPZ_PER_BYTE: usize = 8192;
const NPZ_BASE: usize = 4 << 20;
const CASES_NPZ: u32 = 5000;

fn npz_case(bytes: &[u8]) -> Result<(), TestCaseError> {
    let dir = scratch_dir("npz");
    let path = dir.join("case.npz");
    std::fs::write(&path, bytes).unwrap();
    let (res, peak) = measured(|| {
        delan_core::dataset::load(std::slice::from_ref(&path), &Default::default()).map(|l| {
            // A valid result: every trajectory passes the dataset's own checks, with
            // arrays of len x n_dof finite values.
            let d = &l.dataset;
            d.n_dof > 0
                && d.trajectories.iter().all(|t| {
                    t.validate().is_ok()
                        && t.n_dof == d.n_dof
                        && [&t.q, &t.qd, &t.qdd, &t.tau].iter().all(|a| {
                            a.len() == t.len() * t.n_dof && a.iter().all(|x| x.is_finite())
                        })
                })
        })
    });
    let _ = std::fs::remove_dir_all(&dir);
    let bound = NPZ_PER_BYTE * bytes.len() + NPZ_BASE;
    prop_assert!(
        peak <= bound,
        "peak {peak} B > {bound} B ({:?})",
        res.as_ref().err()
    );
    if let Ok(valid) = res {
        prop_assert!(valid);
    }
    Ok(())
}

/// numpy-written archives of delan-core's npz tests (make_fixtures.py): stored, deflated,
/// and deflated without qdd (estimated on load).
fn numpy_npz() -> impl Strategy<Value = Vec<u8>> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/delan-core/tests/data/npz/");
    let files: Vec<Vec<u8>> = [
        "numpy_savez.npz",
        "numpy_savez_compressed.npz",
        "numpy_no_qdd.npz",
    ]
    .iter()
    .map(|f| std::fs::read(format!("{dir}{f}")).unwrap())
    .collect();
    prop::sample::select(files)
}

#[test]
fn the_npz_corpus_loads() {
    for f in [
        "numpy_savez.npz",
        "numpy_savez_compressed.npz",
        "numpy_no_qdd.npz",
    ] {
        let path = std::path::PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/delan-core/tests/data/npz/"
        ))
        .join(f);
        let (l, peak) = measured(|| {
            delan_core::dataset::load(std::slice::from_ref(&path), &Default::default()).unwrap()
        });
        assert!(!l.dataset.trajectories.is_empty());
        let len = std::fs::metadata(&path).unwrap().len() as usize;
        assert!(peak <= NPZ_PER_BYTE * len + NPZ_BASE, "{f}: {peak}");
    }
}

proptest! {
    #![proptest_config(config(CASES_NPZ))]
    #[test]
    fn npz_mutated(base in numpy_npz(), edits in prop::collection::vec(edit(), 1..5)) {
        npz_case(&apply(base, &edits))?;
    }

    #[test]
    fn npz_random(tail in prop::collection::vec(any::<u8>(), 0..2048)) {
        // Behind a local file header's magic, so the zip reader looks further.
        let mut b = b"PK\x03\x04".to_vec();
        b.extend(tail);
        npz_case(&b)?;
    }
}

// ---- checkpoints: config.json (with its integrity hashes) + model.safetensors ----

/// Peak heap of `checkpoint::load` (prior through the core registry): at most 256
/// bytes per input byte + 8 MiB. The model is rebuilt before its weights are read, so the
/// bound holds only because a configuration whose network the weights file cannot hold is
/// refused before anything is built.
const CK_PER_BYTE: usize = 256;
const CK_BASE: usize = 8 << 20;
const CASES_CK: u32 = 4000;

fn sha256_hex(b: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(b)
        .iter()
        .map(|x| format!("{x:02x}"))
        .collect()
}

/// A checkpoint's two files, in memory.
#[derive(Clone, Debug)]
struct Ck {
    config: Vec<u8>,
    weights: Vec<u8>,
}

/// A version-2 checkpoint of a tiny DeLaN (energy prior, width 4, depth 1) trained 3 epochs
/// on numpy_savez.npz, and the first edition's version-1 checkpoints
/// (delan-core/tests/data/checkpoint_v1: no hashes, so mutations reach every check).
fn checkpoints() -> &'static [Ck] {
    use std::sync::OnceLock;
    static C: OnceLock<Vec<Ck>> = OnceLock::new();
    C.get_or_init(|| {
        use delan_core::io::checkpoint;
        use delan_core::*;
        let npz = std::path::PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/delan-core/tests/data/npz/numpy_savez.npz"
        ));
        let data = dataset::load(&[npz], &Default::default()).unwrap().dataset;
        let trajs: Vec<&Trajectory> = data.trajectories.iter().collect();
        let samples = Samples::from_trajectories(&trajs).unwrap();
        let cfg = ModelConfig::Delan {
            network: NetworkConfig {
                n_dof: 2,
                width: 4,
                depth: 1,
                activation: Activation::SOFTPLUS,
            },
            features: Features::Raw,
            prior: PriorConfig::energy(Default::default()),
        };
        let model = Model::new(
            &cfg,
            &delan_core::Registry::core(),
            candle_core::DType::F32,
            1,
        )
        .unwrap();
        let tc = TrainConfig {
            epochs: 3,
            batch_size: 16,
            lr: 1e-2,
            ..TrainConfig::default()
        };
        train(&model, &samples, None, &tc, &mut |_| {}).unwrap();
        let dir = scratch_dir("ck-corpus");
        checkpoint::save(
            &dir,
            &model,
            checkpoint::Normalisation {
                tau_variance: samples.tau_variance(),
            },
            serde_json::json!({"fuzz": true}),
        )
        .unwrap();
        let read = |d: &Path| Ck {
            config: std::fs::read(d.join(checkpoint::CONFIG_FILE)).unwrap(),
            weights: std::fs::read(d.join(checkpoint::WEIGHTS_FILE)).unwrap(),
        };
        let mut out = vec![read(&dir)];
        let _ = std::fs::remove_dir_all(&dir);
        for v1 in ["energy", "thesis", "ffnn"] {
            out.push(read(
                &Path::new(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/delan-core/tests/data/checkpoint_v1"
                ))
                .join(v1),
            ));
        }
        out
    })
}

/// Recomputes a version-2 config's hashes as `save` writes them, where the (edited) JSON
/// still is a checkpoint configuration; otherwise leaves it as it is.
fn reseal(config: &[u8], weights: &[u8]) -> Vec<u8> {
    let Ok(mut v) = serde_json::from_slice::<serde_json::Value>(config) else {
        return config.to_vec();
    };
    if !v.get("integrity").is_some_and(|i| i.is_object()) {
        return config.to_vec();
    }
    v["integrity"]["weights_sha256"] = sha256_hex(weights).into();
    if let Ok(mut c) =
        serde_json::from_value::<delan_core::io::checkpoint::CheckpointConfig>(v.clone())
    {
        c.integrity = None;
        v["integrity"]["config_sha256"] =
            sha256_hex(serde_json::to_string(&c).unwrap().as_bytes()).into();
    }
    serde_json::to_vec(&v).unwrap()
}

fn ck_case(ck: &Ck) -> Result<(), TestCaseError> {
    use delan_core::io::checkpoint;
    let dir = scratch_dir("ck");
    std::fs::write(dir.join(checkpoint::CONFIG_FILE), &ck.config).unwrap();
    std::fs::write(dir.join(checkpoint::WEIGHTS_FILE), &ck.weights).unwrap();
    let registry = delan_core::Registry::core();
    let (res, peak) = measured(|| {
        checkpoint::load(&dir, &registry).map(|c| {
            // A valid result: the model is the configured one, with finite weights no
            // larger than the file.
            use delan_core::InverseDynamics;
            let p = c.model.params();
            // Compared as JSON with every number as f64: a stored 0 and the model's 0.0 are
            // the same setting.
            let same = |a: &delan_core::ModelConfig, b: &delan_core::ModelConfig| {
                as_f64(serde_json::to_value(a).unwrap()) == as_f64(serde_json::to_value(b).unwrap())
            };
            let checks = (
                same(&c.model.config(), &c.config.model),
                p.all_finite().unwrap_or(false),
                p.count() * 4 <= ck.weights.len(),
            );
            (
                checks == (true, true, true),
                format!("{checks:?}: {:?} vs {:?}", c.model.config(), c.config.model),
            )
        })
    });
    let _ = std::fs::remove_dir_all(&dir);
    let bound = CK_PER_BYTE * (ck.config.len() + ck.weights.len()) + CK_BASE;
    prop_assert!(
        peak <= bound,
        "peak {peak} B > {bound} B ({:?})",
        res.as_ref().err()
    );
    if let Ok((valid, why)) = res {
        prop_assert!(valid, "{}", why);
    }
    Ok(())
}

/// `v` with every number replaced by its f64 value.
fn as_f64(v: serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    match v {
        Value::Number(n) => n.as_f64().map(Value::from).unwrap_or(Value::Null),
        Value::Array(a) => Value::Array(a.into_iter().map(as_f64).collect()),
        Value::Object(m) => Value::Object(m.into_iter().map(|(k, x)| (k, as_f64(x))).collect()),
        other => other,
    }
}

/// A value a fuzzed configuration field takes: boundaries of the rules, absurd sizes, wrong
/// types.
fn json_value() -> impl Strategy<Value = serde_json::Value> {
    use serde_json::json;
    prop_oneof![
        prop::sample::select(vec![
            json!(0),
            json!(1),
            json!(2),
            json!(3),
            json!(32),
            json!(33),
            json!(64),
            json!(65),
            json!(4096),
            json!(4097),
            json!(u64::MAX),
            json!(-1),
            json!(-1.0),
            json!(0.0),
            json!(1e-300),
            json!(1e308),
            json!("f64"),
            json!("f32"),
            json!("thesis"),
            json!("blackbox-lagrangian"),
            json!("residual"),
            json!("friction"),
            json!("trig"),
            json!(null),
            json!([]),
            json!({}),
            json!([1.0, 2.0, 3.0]),
            json!({"kind": "relu"}),
        ]),
        any::<i64>().prop_map(|v| json!(v)),
        any::<f64>().prop_map(|v| json!(v)),
    ]
}

/// Sets the `pick`-th scalar or container of `v` (depth first) to `new`; true if set.
fn set_nth(v: &mut serde_json::Value, pick: &mut usize, new: &serde_json::Value) -> bool {
    if *pick == 0 {
        *v = new.clone();
        return true;
    }
    *pick -= 1;
    match v {
        serde_json::Value::Object(m) => m.values_mut().any(|x| set_nth(x, pick, new)),
        serde_json::Value::Array(a) => a.iter_mut().any(|x| set_nth(x, pick, new)),
        _ => false,
    }
}

fn count_nodes(v: &serde_json::Value) -> usize {
    1 + match v {
        serde_json::Value::Object(m) => m.values().map(count_nodes).sum(),
        serde_json::Value::Array(a) => a.iter().map(count_nodes).sum(),
        _ => 0,
    }
}

/// `field_edits` applied to the config as JSON (a node, leaving out the free-form `meta`,
/// set to a value; or a key added), then resealed.
fn edit_fields(ck: &Ck, field_edits: &[(usize, serde_json::Value, Option<String>)]) -> Ck {
    let mut v: serde_json::Value = serde_json::from_slice(&ck.config).unwrap();
    let meta = v.as_object_mut().unwrap().remove("meta");
    for (pick, new, key) in field_edits {
        let mut p = pick % count_nodes(&v).max(1);
        match key {
            Some(k) => {
                // A key added to the p-th node where that is an object.
                if let Some(o) = nth_object(&mut v, p) {
                    o.insert(k.clone(), new.clone());
                }
            }
            _ => {
                set_nth(&mut v, &mut p, new);
            }
        }
    }
    if let (Some(m), Some(o)) = (meta, v.as_object_mut()) {
        o.insert("meta".into(), m);
    }
    let config = serde_json::to_vec(&v).unwrap();
    Ck {
        config: reseal(&config, &ck.weights),
        weights: ck.weights.clone(),
    }
}

/// The `n`-th node (depth first) if it is an object.
fn nth_object(
    v: &mut serde_json::Value,
    n: usize,
) -> Option<&mut serde_json::Map<String, serde_json::Value>> {
    fn walk<'a>(v: &'a mut serde_json::Value, n: &mut usize) -> Option<&'a mut serde_json::Value> {
        if *n == 0 {
            return Some(v);
        }
        *n -= 1;
        match v {
            serde_json::Value::Object(m) => m.values_mut().find_map(|x| walk(x, n)),
            serde_json::Value::Array(a) => a.iter_mut().find_map(|x| walk(x, n)),
            _ => None,
        }
    }
    let mut n = n;
    walk(v, &mut n).and_then(|x| x.as_object_mut())
}

#[test]
fn the_checkpoint_corpus_loads() {
    for (i, ck) in checkpoints().iter().enumerate() {
        let dir = scratch_dir("ck-load");
        std::fs::write(dir.join("config.json"), &ck.config).unwrap();
        std::fs::write(dir.join("model.safetensors"), &ck.weights).unwrap();
        let (r, peak) =
            measured(|| delan_core::io::checkpoint::load(&dir, &delan_core::Registry::core()));
        let _ = std::fs::remove_dir_all(&dir);
        assert!(r.is_ok(), "{i}: {:?}", r.err());
        assert!(peak < CK_BASE, "{i}: {peak}");
        // The reseal is save's own: resealing an unedited config changes nothing.
        let again = reseal(&ck.config, &ck.weights);
        let a: serde_json::Value = serde_json::from_slice(&again).unwrap();
        let b: serde_json::Value = serde_json::from_slice(&ck.config).unwrap();
        assert_eq!(a, b, "{i}");
    }
}

fn corpus_ck() -> impl Strategy<Value = Ck> {
    prop::sample::select(checkpoints().to_vec())
}

proptest! {
    #![proptest_config(config(CASES_CK))]
    /// Bytes of either file mutated; the hashes left as they are.
    #[test]
    fn checkpoint_mutated(ck in corpus_ck(), which in 0..2u8, edits in prop::collection::vec(edit(), 1..5)) {
        let mut ck = ck;
        if which == 0 {
            ck.config = apply(ck.config, &edits);
        } else {
            ck.weights = apply(ck.weights, &edits);
        }
        ck_case(&ck)?;
    }

    /// Bytes of either file mutated, then the hashes recomputed, so the content checks
    /// behind them must refuse what is wrong.
    #[test]
    fn checkpoint_mutated_resealed(ck in corpus_ck(), which in 0..2u8, edits in prop::collection::vec(edit(), 1..5)) {
        let mut ck = ck;
        if which == 0 {
            ck.config = apply(ck.config, &edits);
        } else {
            ck.weights = apply(ck.weights, &edits);
        }
        ck.config = reseal(&ck.config, &ck.weights);
        ck_case(&ck)?;
    }

    /// Configuration fields set to boundary and absurd values (or keys added), resealed.
    #[test]
    fn checkpoint_fields(ck in corpus_ck(), edits in prop::collection::vec(
        (any::<usize>(), json_value(), prop::option::weighted(0.1, "[a-z_]{1,8}")), 1..4)) {
        ck_case(&edit_fields(&ck, &edits))?;
    }

    /// Random bytes as either file, the other one intact.
    #[test]
    fn checkpoint_random(ck in corpus_ck(), which in 0..2u8, bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        let mut ck = ck;
        if which == 0 {
            ck.config = bytes;
        } else {
            ck.weights = bytes;
        }
        ck_case(&ck)?;
    }
}

/// A small config.json claiming the largest network the rules allow (width 4096, depth 32:
/// half a billion weights per MLP) over a weights file of a few hundred bytes is refused
/// from the file's size, before the model is built (which would take gigabytes).
#[test]
fn a_config_larger_than_its_weights_is_refused_before_building() {
    let v2 = &checkpoints()[0];
    let mut v: serde_json::Value = serde_json::from_slice(&v2.config).unwrap();
    v["model"]["network"]["width"] = 4096.into();
    v["model"]["network"]["depth"] = 32.into();
    let ck = Ck {
        config: reseal(&serde_json::to_vec(&v).unwrap(), &v2.weights),
        weights: v2.weights.clone(),
    };
    ck_case(&ck).unwrap();
    let dir = scratch_dir("ck-large");
    std::fs::write(dir.join("config.json"), &ck.config).unwrap();
    std::fs::write(dir.join("model.safetensors"), &ck.weights).unwrap();
    let e = delan_core::io::checkpoint::load(&dir, &delan_core::Registry::core())
        .unwrap_err()
        .to_string();
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        e.contains("cannot hold the weights of the configured network (width 4096, depth 32)"),
        "{e}"
    );
}
