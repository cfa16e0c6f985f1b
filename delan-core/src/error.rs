//! The one error type of delan-core.
//!
//! This file sits below every other module of the crate (they all return its [`Error`]), so
//! it names none of them: what a variant carries from above (the conformance kit's report)
//! it holds through a trait defined here.
use std::any::Any;
use std::fmt;
use std::path::PathBuf;

/// Everything delan-core can refuse: bad files, bad data, bad configuration, failed training.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A long call stopped at the caller's request ([`crate::learners::FitControl::cancel`]:
    /// Ctrl-C in Python); nothing it would have returned exists.
    #[error("cancelled")]
    Cancelled,

    /// An allocation sized by input that this process cannot make now (a memory limit, or
    /// too little memory left): the input is refused instead of the process aborting.
    #[error(
        "not enough memory: {what} needs {bytes} bytes, more than this process can allocate now"
    )]
    OutOfMemory { what: String, bytes: usize },

    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),

    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("{path}: cannot read as .npz: {reason}")]
    Npz { path: PathBuf, reason: String },

    #[error("recording {path}: {reason}")]
    Recording { path: PathBuf, reason: String },

    #[error("dataset {path}: {reason}")]
    Dataset { path: PathBuf, reason: String },

    #[error("trajectory '{trajectory}', field '{field}': {reason}")]
    Trajectory {
        trajectory: String,
        field: String,
        reason: String,
    },

    /// A configuration that does not fit together (a combination of settings, a missing
    /// part); a single setting out of range is [`Error::Invalid`].
    #[error("invalid configuration: {0}")]
    Config(String),

    /// One setting or argument outside what it may be, naming it and the value given.
    #[error("{field} = {value}: {reason}")]
    Invalid {
        field: String,
        value: String,
        reason: String,
    },

    /// A name that is none of the known choices (an optimiser, a loss, an activation).
    #[error("unknown {what} '{name}' ({known})")]
    UnknownName {
        what: &'static str,
        name: String,
        known: String,
    },

    /// Arrays whose lengths or shapes do not fit together.
    #[error("{what}: {reason}")]
    Shape { what: String, reason: String },

    /// An API called out of order: a model used before it was fitted, a prior's parameters
    /// read before they were registered.
    #[error("{0}")]
    Usage(String),

    #[error("unknown prior '{name}' (registered: {known})")]
    UnknownPrior { name: String, known: String },

    #[error("unknown model kind '{name}' (known: {known})")]
    UnknownModel { name: String, known: String },

    #[error("model kind '{kind}' has no {what}: it predicts the torque only")]
    NoDecomposition { kind: String, what: &'static str },

    #[error("{model} has no forward model (qdd from tau): train a DeLaN whose prior is affine in qdd, or a forward FF-NN (`--fit forward`)")]
    NoForwardModel { model: String },

    #[error("{model} is a forward model (qdd from q, qd, tau): it has no inverse model (torque from the motion)")]
    NoInverseModel { model: String },

    #[error("prior '{prior}' settings: {reason}")]
    PriorConfig { prior: String, reason: String },

    #[error("{what}: {reason}")]
    Numerical { what: String, reason: String },

    #[error("a trainable variable of shape {shape:?} ({dtype}) reaches the loss but is not in the model's parameter store, so the optimiser would never update it; create it through the prior's ParamStore (Prior::register){hint}")]
    StrayParameter {
        shape: Vec<usize>,
        dtype: String,
        hint: String,
    },

    #[error("checkpoint {path}: {reason}")]
    Checkpoint { path: PathBuf, reason: String },

    #[error("training diverged: non-finite loss at epoch {epoch} (step {step})")]
    NonFiniteLoss { epoch: usize, step: usize },

    #[error("parameter '{0}' received no gradient; the graph is broken")]
    MissingGradient(String),

    #[error("input '{name}': expected length {expected}, got {got}")]
    Length {
        name: &'static str,
        expected: usize,
        got: usize,
    },

    #[error("input '{name}' contains a non-finite value at index {index}")]
    NonFinite { name: &'static str, index: usize },

    #[error("{path} is being written by {holder}")]
    Locked { path: PathBuf, holder: String },

    /// A path a command would write that it must not (a device, a symlink, an input of
    /// the same run, an existing artifact without `--force`).
    #[error("output {path}: {reason}")]
    Target { path: PathBuf, reason: String },

    /// A path a command reads that cannot serve (a directory where a file is expected, a
    /// symlink loop): named as an input, so it is not mistaken for an output.
    #[error("input {path}: {reason}")]
    Input { path: PathBuf, reason: String },

    /// A prior that fails the conformance kit (`prior::check`): the failed checks by name,
    /// then the report (every check, with each failure's case, state and numbers). The
    /// report is the kit's `CheckReport`, which `report` dereferences to.
    #[error("prior '{prior}' fails conformance check(s) {failed}\n{report}")]
    Conformance {
        prior: String,
        failed: String,
        report: Box<dyn ConformanceReport>,
    },

    /// A step of a run failed (`what`: "training", "fitting gpr"): nothing was written.
    #[error("{what} failed; nothing written: {cause}")]
    Failed { what: String, cause: Box<Error> },

    /// A baseline learner could not be fitted (a kernel matrix that is not positive
    /// definite, a solver that failed); `learner` names it.
    #[error("{learner}: {reason}")]
    Fit {
        learner: &'static str,
        reason: String,
    },
}

/// The report [`Error::Conformance`] carries. The kit's report type builds models, so it lives
/// above this file; the variant holds it through this trait, which only that type implements
/// (the trait is sealed), and `dyn ConformanceReport` dereferences to it where the kit is
/// defined (so `report.failed()` and `report.rows` read as on the report itself).
pub trait ConformanceReport: fmt::Display + fmt::Debug + Send + Sync + sealed::Sealed {
    /// The report as `Any`, for the dereference to its one concrete type.
    fn as_any(&self) -> &dyn Any;
}

/// Keeps [`ConformanceReport`] to the crate's one implementation.
pub(crate) mod sealed {
    /// Implemented by the conformance kit's report only.
    pub trait Sealed {}
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

pub(crate) fn config_err<T>(msg: impl Into<String>) -> Result<T> {
    Err(Error::Config(msg.into()))
}

/// `Err(Error::Invalid)` for setting `field` given `value`.
pub(crate) fn invalid<T>(
    field: impl Into<String>,
    value: impl std::fmt::Display,
    reason: impl Into<String>,
) -> Result<T> {
    Err(Error::Invalid {
        field: field.into(),
        value: value.to_string(),
        reason: reason.into(),
    })
}
