//! The one error type of delan-control.
use std::path::PathBuf;

/// Everything delan-control can refuse: bad configuration, failing models or simulation,
/// unreadable recordings.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("invalid configuration: {0}")]
    Config(String),

    /// delan-core's error as it is: its messages name their subject (an output, a
    /// trajectory, a setting); a "model:" prefix misnamed the run's own files.
    #[error(transparent)]
    Core(#[from] delan_core::Error),

    #[error("simulator: {0}")]
    Sim(#[from] delan_sim::Error),

    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("recording {path}: {reason}")]
    Mcap { path: PathBuf, reason: String },

    #[error("trajectory '{label}': {reason}")]
    Trajectory { label: String, reason: String },

    #[error("trainer thread: {0}")]
    Trainer(String),

    #[error("feed-forward model: {0}")]
    FeedForward(String),

    /// The run was asked to stop ([`crate::Hooks::cancel`]): a Ctrl-C, a caller's timeout.
    #[error("the online run was interrupted")]
    Cancelled,
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

pub(crate) fn config_err<T>(msg: impl Into<String>) -> Result<T> {
    Err(Error::Config(msg.into()))
}
