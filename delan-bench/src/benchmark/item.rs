//! What one (row, task) item of the benchmark is given ([`Env`]) and what it returns
//! ([`ItemResult`]), apart from the code that runs it: the task suite ([`super::tasks`])
//! and the online tasks ([`super::online`]) both use them, and the suite calls the online
//! tasks, so they sit below both.
use super::profile::BenchProfile;
use super::rows::{SeedRun, TunePoint};
use delan_control::Catalog;
use delan_core::TrajectoryDataset;
use serde::{Deserialize, Serialize};

/// Everything one item needs.
pub struct Env<'a> {
    pub profile: &'a BenchProfile,
    pub catalog: &'a Catalog,
    pub characters: Option<&'a TrajectoryDataset>,
    /// The character dataset's path (the online runs read it themselves).
    pub data_path: &'a std::path::Path,
}

/// The result of one (row, task) item.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ItemResult {
    pub row: String,
    pub task: String,
    /// The validation scores of the grid (empty for a row that fits its own
    /// hyperparameters).
    pub tuning: Vec<TunePoint>,
    /// The rate chosen on them (`None`: not tuned, see `tuning`).
    pub lr: Option<f64>,
    pub runs: Vec<SeedRun>,
}
