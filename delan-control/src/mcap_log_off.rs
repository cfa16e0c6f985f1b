//! Stand-in for `mcap_log` in a build without the `mcap` feature: there is no
//! recorder and no reader, and asking for either is an error that names the feature (a
//! configuration with `record` is refused by its checks, before anything runs).
use crate::controller::Execution;
use crate::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// Why `record` cannot be honoured in this build.
pub const NO_MCAP: &str =
    "this build has no MCAP support: enable the `mcap` feature of delan-control";

fn unavailable(path: &Path) -> Error {
    Error::Mcap {
        path: path.to_path_buf(),
        reason: NO_MCAP.into(),
    }
}

/// Always the error [`NO_MCAP`] for the recording `path`.
pub fn available(path: &Path) -> Result<()> {
    Err(unavailable(path))
}

/// The MCAP writer; no value exists in this build ([`Recorder::create`] is an error).
pub enum Recorder {}

impl Recorder {
    /// Always the error [`NO_MCAP`].
    pub fn create(path: impl AsRef<Path>, _metadata: &BTreeMap<String, String>) -> Result<Self> {
        Err(unavailable(path.as_ref()))
    }

    /// Always the error [`NO_MCAP`].
    pub fn create_locked(
        path: impl AsRef<Path>,
        _lock: delan_core::io::artifact::ArtifactLock,
        _metadata: &BTreeMap<String, String>,
    ) -> Result<Self> {
        Err(unavailable(path.as_ref()))
    }

    pub fn write_execution(&mut self, _ex: &Execution) -> Result<()> {
        match *self {}
    }

    pub fn finish(self) -> Result<()> {
        match self {}
    }
}
