//! The bounds table: the largest value delan accepts for every number a user can type (a
//! flag, a request option, a field of a profile, robot profile, prior or model settings, an
//! environment variable), each with the reason it is what it is, and the fallible
//! allocation of what the input sizes.
//!
//! A bound is checked before any work starts, so a hostile or mistyped number is an error
//! naming the field, never an allocation that aborts the process or a run that cannot end.
//! The bounds of this crate are [`TABLE`]; delan-control adds the control loop's and
//! delan-sim's (`delan_control::bounds::table`), and `delan bounds` prints them all.
//!
//! Input that sizes memory without being typed (a dataset's samples, a checkpoint's state)
//! is allocated through [`try_vec`]: an allocation the process cannot make is
//! [`Error::OutOfMemory`] naming what it was for, not an abort.
use crate::error::{Error, Result};

/// The most training epochs, online iterations and steps any budget may ask for: a budget
/// is a count of work, not an allocation (the loss history keeps at most 2^16 entries), so
/// the bound only keeps a typo from meaning "forever": 10^9 epochs of one sample each are
/// weeks of CPU.
pub const MAX_STEPS: usize = 1_000_000_000;

/// The most seeds of a profile or `--seeds`: each is a full run of every row, and results
/// are kept per seed.
pub const MAX_SEEDS: usize = 1000;

/// The widest hidden layer: its weights are width^2 values, 128 MiB as f64 at the bound,
/// and a 4096-wide layer's forward pass already takes longer than any control period.
pub const MAX_WIDTH: usize = 4096;

/// The most hidden layers: the Lagrangian layers carry a Jacobian per layer; 32 is far past
/// anything that trains on this data.
pub const MAX_DEPTH: usize = 32;

/// The most joints a network models (and the fewest, 2): the mass matrix's Cholesky head has
/// n (n + 1) / 2 outputs, 2,080 at the bound.
pub const MAX_DOF: usize = 64;

/// The largest minibatch: more samples than a dataset within [`MAX_NPZ_VALUES`] can hold (it
/// has four fields of at least two joints); a batch as large as the training set is the
/// whole set in one step.
///
/// [`MAX_NPZ_VALUES`]: crate::dataset::npz::MAX_NPZ_VALUES
pub const MAX_BATCH: usize = crate::dataset::npz::MAX_NPZ_VALUES / 8;

/// The largest CSV log or MCAP recording read, bytes: files are read whole, and a log
/// within the dataset value bound ([`crate::dataset::npz::MAX_NPZ_VALUES`], 2^27 values) as
/// text of up to 32 bytes a value is 4 GiB.
pub const MAX_LOG_BYTES: u64 = 4 << 30;

/// The most threads delan starts for one purpose, kernel threads (`--threads`,
/// RAYON_NUM_THREADS) or parallel runs (`reproduce --jobs`): 4x the logical CPUs. More only
/// oversubscribes the cores and adds a stack per thread: 300 threads on 2 CPUs made a
/// 20-epoch run take minutes, RAYON_NUM_THREADS=2000 turned a 0.3 s training into more
/// than 120 s at 720 MB.
pub fn max_threads() -> usize {
    4 * logical_cpus()
}

fn logical_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A thread or job count as typed (`--threads`, `reproduce --jobs`, RAYON_NUM_THREADS, and
/// RAYON_NUM_THREADS in Python): a whole number from 1 to [`max_threads`]; the error states
/// the bound.
pub fn parse_thread_count(s: &str) -> std::result::Result<usize, String> {
    let cpus = logical_cpus();
    let bound = || {
        format!(
            "must be 1 to {} (4x the {cpus} logical CPUs)",
            max_threads()
        )
    };
    let n: usize = s
        .parse()
        .map_err(|_| format!("'{s}' is not a whole number: {}", bound()))?;
    if n == 0 || n > max_threads() {
        return Err(format!("{}, got {n}", bound()));
    }
    Ok(n)
}

/// A maximum, with its unit for the table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Limit {
    /// A count of things (epochs, layers, rows).
    Count(u64),
    /// A size in bytes.
    Bytes(u64),
    /// A magnitude (a real number's largest absolute value or a ratio).
    Value(f64),
    /// A multiple of the machine's logical CPUs.
    PerCpu(u64),
}

impl std::fmt::Display for Limit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Limit::Count(n) => write!(f, "{}", grouped(n)),
            Limit::Bytes(b) if b >= 1 << 30 && b & ((1 << 30) - 1) == 0 => {
                write!(f, "{} GiB", b >> 30)
            }
            Limit::Bytes(b) if b >= 1 << 20 && b & ((1 << 20) - 1) == 0 => {
                write!(f, "{} MiB", b >> 20)
            }
            Limit::Bytes(b) => write!(f, "{} bytes", grouped(b)),
            // Whole numbers of a readable size as they are (1040, 10), others in exponent form.
            Limit::Value(v) if v.abs() < 1e6 && v == v.trunc() => write!(f, "{v}"),
            Limit::Value(v) => write!(f, "{v:e}"),
            Limit::PerCpu(k) => write!(f, "{k}x the logical CPUs"),
        }
    }
}

/// `1234567` as `1,234,567`.
fn grouped(n: u64) -> String {
    let s = n.to_string();
    let groups: Vec<&str> = s
        .as_bytes()
        .rchunks(3)
        .rev()
        .map(|g| std::str::from_utf8(g).expect("digits"))
        .collect();
    groups.join(",")
}

/// One row of the bounds table.
#[derive(Clone, Copy, Debug)]
pub struct Bound {
    /// The number, as it is typed (flag or field name; several where one bound serves them).
    pub field: &'static str,
    /// Where it is typed.
    pub given_in: &'static str,
    /// The largest value accepted (the smallest is stated where it is checked).
    pub max: Limit,
    /// Why the maximum is what it is.
    pub why: &'static str,
}

const fn count(n: usize) -> Limit {
    Limit::Count(n as u64)
}

/// The bounds of delan-core, checked where each value is read (the request's and the
/// configs' `validate`, the readers of files).
pub const TABLE: &[Bound] = &[
    Bound {
        field: "epochs, eval_every, patience",
        given_in: "train flags and options, robot-profile learner, profiles",
        max: count(MAX_STEPS),
        why: "a budget, not an allocation; the bound keeps a typo from meaning forever",
    },
    Bound {
        field: "seeds, seeding_seeds, --seeds",
        given_in: "reproduce and benchmark profiles, reproduce flags",
        max: count(MAX_SEEDS),
        why: "each seed is a full run of every row",
    },
    Bound {
        field: "*_steps, *_iterations (budgets)",
        given_in: "reproduce and benchmark profiles",
        max: count(MAX_STEPS),
        why: "a budget, not an allocation",
    },
    Bound {
        field: "width (network, prior heads)",
        given_in: "train and online flags, robot-profile learner, prior settings",
        max: count(MAX_WIDTH),
        why: "a layer holds width^2 weights: 128 MiB as f64 at the bound",
    },
    Bound {
        field: "depth (network, prior heads)",
        given_in: "train and online flags, robot-profile learner, prior settings",
        max: count(MAX_DEPTH),
        why: "hidden layers; far past anything that trains on this data",
    },
    Bound {
        field: "joints of a network (n_dof)",
        given_in: "datasets, --learned-joints, robots",
        max: count(MAX_DOF),
        why: "the Cholesky head has n (n + 1) / 2 outputs",
    },
    Bound {
        field: "batch",
        given_in: "train and online flags, robot-profile learner",
        max: count(MAX_BATCH),
        why: "more samples than any dataset delan reads can hold",
    },
    Bound {
        field: "gpr max_exact, hyper_subset, online_window, sparse.inducing; svr max_train, \
                online_window",
        given_in: "model settings (--model-config, --gpr-*, --svr-*)",
        max: count(crate::learners::MAX_KERNEL_ROWS),
        why: crate::learners::regressor::KERNEL_ROWS_WHY,
    },
    Bound {
        field: "gpr lbfgs_memory",
        given_in: "model settings",
        max: count(crate::learners::MAX_LBFGS_MEMORY),
        why: "history pairs the solver allocates up front; nothing improves past a few tens",
    },
    Bound {
        field: "gpr max_iters, sparse.kmeans_iters; lwpr passes",
        given_in: "model settings",
        max: count(MAX_STEPS),
        why: "a budget of work",
    },
    Bound {
        field: "lwpr max_fields",
        given_in: "model settings",
        max: count(crate::learners::lwpr::MAX_FIELDS),
        why: crate::learners::lwpr::MAX_FIELDS_WHY,
    },
    Bound {
        field: "learner input width; lwpr init_projections",
        given_in: "model kinds (3 x joints)",
        max: count(crate::learners::MAX_INPUT_DIM),
        why: "one-sample prediction keeps its input in a stack buffer",
    },
    Bound {
        field: "values in an .npz archive",
        given_in: "--data, Dataset.from_npz",
        max: count(crate::dataset::npz::MAX_NPZ_VALUES),
        why: "1 GiB as f64, checked against each member's shape before it is inflated",
    },
    Bound {
        field: "deflate ratio of an .npz member",
        given_in: "--data",
        max: Limit::Value(crate::dataset::npz::MAX_DEFLATE_RATIO as f64),
        why: "deflate cannot expand more than about 1032:1; more is a lie or a bomb",
    },
    Bound {
        field: "npy header",
        given_in: "--data",
        max: Limit::Bytes(crate::dataset::npz::MAX_HEADER as u64),
        why: "numpy itself writes headers under 10,000 bytes",
    },
    Bound {
        field: "CSV log, MCAP recording (file size)",
        given_in: "import FILES, --data, --input",
        max: Limit::Bytes(MAX_LOG_BYTES),
        why: "read whole; 2^27 values as text of up to 32 bytes each",
    },
    Bound {
        field: "values in a CSV log",
        given_in: "import FILES, Dataset.from_csv",
        max: count(crate::dataset::npz::MAX_NPZ_VALUES),
        why: "the npz bound: 1 GiB as f64",
    },
    Bound {
        field: "|value| in a dataset",
        given_in: "--data (npz, CSV, MCAP), Dataset.from_arrays",
        max: Limit::Value(crate::dataset::MAX_ABS),
        why: "metrics square powers qd^T tau; past 1e60 they could overflow f64",
    },
    #[cfg(feature = "mcap")]
    Bound {
        field: "MCAP chunk (uncompressed)",
        given_in: "--data, --input (recordings)",
        max: Limit::Bytes(crate::dataset::recording::MAX_CHUNK_BYTES),
        why: "the recorder writes 1 MiB chunks; a larger size is damage",
    },
    Bound {
        field: "checkpoint config.json",
        given_in: "--checkpoint, delan.load",
        max: Limit::Bytes(crate::io::checkpoint::MAX_CONFIG_BYTES),
        why: "a configuration is kilobytes; a hostile file must not exhaust memory",
    },
    Bound {
        field: "checkpoint model.state (a baseline's fitted state)",
        given_in: "--checkpoint, delan.load",
        max: Limit::Bytes(crate::io::checkpoint::MAX_STATE_BYTES),
        why: "a GP at the kernel-row bound holds two 3.2 GB matrices",
    },
];

/// The bytes of the file `path`, at most `max`: a larger file is [`Error::Invalid`] naming
/// it and the bound before anything is read, and the buffer is reserved fallibly
/// ([`try_vec`]), so a file this process cannot hold is [`Error::OutOfMemory`], not an abort.
pub fn read_file(path: &std::path::Path, max: u64) -> Result<Vec<u8>> {
    use std::io::Read;
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let too_large = |size: String| {
        crate::error::invalid(
            path.display().to_string(),
            size,
            format!(
                "more than the {} a log may have (delan bounds)",
                Limit::Bytes(max)
            ),
        )
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    if len > max {
        return too_large(format!("{len} bytes"));
    }
    let mut buf = try_vec::<u8>(len as usize, || format!("reading {}", path.display()))?;
    // Read at most max + 1 bytes: a file that grew since its size was taken is refused too.
    file.take(max + 1).read_to_end(&mut buf).map_err(io)?;
    if buf.len() as u64 > max {
        return too_large("a growing file".into());
    }
    Ok(buf)
}

/// `min <= v <= max` for a count, naming `field` and why the maximum is what it is: the one
/// check every bounded count goes through.
pub fn check_count(field: &str, v: usize, min: usize, max: usize, why: &str) -> Result<()> {
    if v < min {
        return crate::error::invalid(field, v, format!("must be >= {min}"));
    }
    if v > max {
        return crate::error::invalid(field, v, format!("must be <= {max} ({why})"));
    }
    Ok(())
}

/// An empty vector with room for exactly `count` values, or [`Error::OutOfMemory`] naming
/// `what` and the bytes: the allocation of anything whose size comes from input (a dataset's
/// samples, a model's predictions over them), so that a process under a memory limit refuses
/// the input instead of aborting.
pub fn try_vec<T>(count: usize, what: impl FnOnce() -> String) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(count).map_err(|_| Error::OutOfMemory {
        what: what(),
        bytes: count.saturating_mul(std::mem::size_of::<T>()),
    })?;
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_read_as_the_table_prints_them() {
        assert_eq!(count(MAX_STEPS).to_string(), "1,000,000,000");
        assert_eq!(Limit::Bytes(16 << 20).to_string(), "16 MiB");
        assert_eq!(Limit::Bytes(4 << 30).to_string(), "4 GiB");
        assert_eq!(Limit::Bytes(100_000).to_string(), "100,000 bytes");
        assert_eq!(Limit::Value(1e60).to_string(), "1e60");
        assert_eq!(Limit::Value(1040.0).to_string(), "1040");
        assert_eq!(Limit::PerCpu(4).to_string(), "4x the logical CPUs");
    }

    #[test]
    fn a_count_outside_its_bounds_is_named_with_the_reason() {
        let e = check_count("epochs", MAX_STEPS + 1, 1, MAX_STEPS, "a budget").unwrap_err();
        assert_eq!(
            e.to_string(),
            "epochs = 1000000001: must be <= 1000000000 (a budget)"
        );
        let e = check_count("batch", 0, 1, 8, "x").unwrap_err();
        assert_eq!(e.to_string(), "batch = 0: must be >= 1");
        check_count("batch", 8, 1, 8, "x").unwrap();
    }

    #[test]
    fn the_table_states_the_maxima_the_checks_apply() {
        use crate::model::NetworkConfig;
        use crate::train::TrainConfig;
        use crate::Activation;
        let net = |w, d| NetworkConfig::new(2, w, d, Activation::SOFTPLUS);
        assert!(net(MAX_WIDTH, MAX_DEPTH).is_ok());
        assert!(net(MAX_WIDTH + 1, 1).is_err() && net(1, MAX_DEPTH + 1).is_err());
        assert!(NetworkConfig::new(MAX_DOF + 1, 8, 1, Activation::SOFTPLUS).is_err());
        let train = |epochs, batch_size| TrainConfig {
            epochs,
            batch_size,
            ..Default::default()
        };
        assert!(train(MAX_STEPS, MAX_BATCH).validate().is_ok());
        assert!(train(MAX_STEPS + 1, 1).validate().is_err());
        assert!(train(1, MAX_BATCH + 1).validate().is_err());
        // Every row says why, and no field is listed twice.
        let mut fields: Vec<&str> = TABLE.iter().map(|b| b.field).collect();
        assert!(TABLE
            .iter()
            .all(|b| !b.why.is_empty() && !b.given_in.is_empty()));
        fields.sort();
        fields.dedup();
        assert_eq!(fields.len(), TABLE.len());
    }

    #[test]
    fn a_file_past_its_bound_is_refused_before_it_is_read() {
        let p = std::env::temp_dir().join(format!("delan-bounds-{}.csv", std::process::id()));
        std::fs::write(&p, b"0123456789").unwrap();
        assert_eq!(read_file(&p, 10).unwrap(), b"0123456789");
        let e = read_file(&p, 9).unwrap_err().to_string();
        assert!(
            e.contains("10 bytes: more than the 9 bytes a log may have"),
            "{e}"
        );
        std::fs::remove_file(&p).unwrap();
        assert!(matches!(read_file(&p, 9), Err(Error::Io { .. })));
    }

    #[test]
    fn an_allocation_the_process_cannot_make_is_an_error_naming_it() {
        // More bytes than any address space: the allocator refuses without trying.
        let e = try_vec::<f64>(usize::MAX / 4, || "the test's samples".into()).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("the test's samples"), "{s}");
        assert!(s.contains("bytes"), "{s}");
        assert!(try_vec::<f64>(16, || unreachable!()).unwrap().capacity() >= 16);
    }
}
