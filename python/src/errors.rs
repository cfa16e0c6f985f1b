//! Rust errors as Python exceptions: `OSError` (with the errno where there is one, so a
//! missing file is a `FileNotFoundError`) for files that cannot be read, written or locked,
//! `ValueError` for everything else a user gave (values, shapes, settings). The message is
//! the CLI's: the error and its causes, joined by ": ".
use pyo3::exceptions::{PyMemoryError, PyOSError, PyValueError};
use pyo3::PyErr;

/// A `ValueError` with this message.
pub fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// Whether a delan-core error is about a file rather than a value.
fn core_is_file(e: &delan_core::Error) -> bool {
    use delan_core::Error as E;
    matches!(
        e,
        E::Io { .. }
            | E::Npz { .. }
            | E::Checkpoint { .. }
            | E::Locked { .. }
            | E::Target { .. }
            | E::Input { .. }
    )
}

/// The CLI's flags that messages name, as the keyword arguments that set the same thing
/// from Python (the functions' own names: `Model.save(force=)`, `Dataset.from_csv(columns=,
/// header=, rate=)`, `delan.train(fit=)`).
const FLAGS_AS_KEYWORDS: [(&str, &str); 6] = [
    ("pass --force", "pass force=True"),
    ("even with --force", "even with force=True"),
    ("pass --header", "pass header=True"),
    ("--columns", "columns="),
    ("--rate says", "rate= says"),
    ("(`--fit forward`)", "(fit=\"forward\")"),
];

/// `msg` in Python's words: the CLI flags it names become keyword arguments.
pub fn in_python_words(msg: &str) -> String {
    FLAGS_AS_KEYWORDS
        .iter()
        .fold(msg.to_string(), |m, (flag, kw)| m.replace(flag, kw))
}

/// The Python exception for an error of the command line's code.
pub fn from_anyhow(err: anyhow::Error) -> PyErr {
    let msg = in_python_words(&format!("{err:#}"));
    let mut file = false;
    for cause in err.chain() {
        if let Some(io) = cause.downcast_ref::<std::io::Error>() {
            return match io.raw_os_error() {
                Some(errno) => PyOSError::new_err((errno, msg)),
                None => PyOSError::new_err(msg),
            };
        }
        if let Some(e) = cause.downcast_ref::<delan_core::Error>() {
            // An input this process cannot hold in memory: Python's own exception for it.
            if matches!(e, delan_core::Error::OutOfMemory { .. }) {
                return PyMemoryError::new_err(msg);
            }
            file |= core_is_file(e);
        }
        if let Some(delan_sim::Error::Io { .. }) = cause.downcast_ref::<delan_sim::Error>() {
            file = true;
        }
    }
    if file {
        PyOSError::new_err(msg)
    } else {
        PyValueError::new_err(msg)
    }
}

/// The Python exception for a delan-core error.
pub fn from_core(err: delan_core::Error) -> PyErr {
    from_anyhow(anyhow::Error::from(err))
}

/// The Python exception for a delan-control error.
pub fn from_control(err: delan_control::Error) -> PyErr {
    from_anyhow(anyhow::Error::from(err))
}

/// `?` for anyhow results in PyO3 functions.
pub trait OrPy<T> {
    /// The value, or the error as a Python exception.
    fn py(self) -> pyo3::PyResult<T>;
}

impl<T> OrPy<T> for anyhow::Result<T> {
    fn py(self) -> pyo3::PyResult<T> {
        self.map_err(from_anyhow)
    }
}

impl<T> OrPy<T> for delan_core::Result<T> {
    fn py(self) -> pyo3::PyResult<T> {
        self.map_err(from_core)
    }
}

impl<T> OrPy<T> for Result<T, candle_core::Error> {
    fn py(self) -> pyo3::PyResult<T> {
        self.map_err(|e| from_core(delan_core::Error::from(e)))
    }
}
