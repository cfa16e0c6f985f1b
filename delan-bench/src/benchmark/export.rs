//! `delan benchmark --export-data --out DIR`: each cosine task's trajectories as `.npz` files, so
//! that outside code (the public JAX DeLaN, a researcher's own training script) and
//! `delan train` see exactly the data the scorecard scores.
//!
//! Per task two files, split so that nothing outside the scored set can leak into a fit:
//! - `<task>.npz`: the validation trajectories first, then the training ones, then the test
//!   ones at velocity scale 1, so `delan train --data <task>.npz --test <test labels>
//!   --val-count <validation count>` reproduces the task's split (`--val-count` takes the
//!   first trajectories of the training set);
//! - `<task>-scales.npz`: the test trajectories at the task's other scales (`test-00@2`), for
//!   `delan eval` only; absent when the task scores scale 1 alone.
//!
//! and `<task>.json`, which lists the labels of each set and gives those two command lines.
use super::data::CosinePlant;
use super::profile::{BenchProfile, CosineTask};
use anyhow::{Context, Result};
use delan_control::Catalog;
use delan_core::io::preflight::OutputDir;
use delan_core::{Trajectory, TrajectoryDataset};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What `<task>.json` says of the exported files.
#[derive(Serialize)]
struct Description<'a> {
    task: &'a str,
    robot: &'a str,
    plant: &'a str,
    profile: &'a str,
    profile_sha256: &'a str,
    /// Sample period, s, and samples per trajectory.
    dt: f64,
    samples_per_trajectory: usize,
    validation: &'a [String],
    train: &'a [String],
    /// Scale -> the test labels at that scale (scale 1 in `<task>.npz`, the rest in
    /// `<task>-scales.npz`).
    test: BTreeMap<String, Vec<String>>,
    /// The task's split in `delan train` flags, and the extrapolation test in `delan eval`'s.
    train_command: String,
    eval_scales_command: Option<String>,
}

/// Writes every cosine task of `profile` into `dir` (created if needed; the files of this
/// export are replaced). Returns the files written.
pub fn export(
    loaded: &super::profile::Loaded,
    catalog: &Catalog,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    let p: &BenchProfile = &loaded.profile;
    let out = OutputDir::open(dir)?;
    let mut written = Vec::new();
    for (name, task) in &p.cosines {
        let plant = CosinePlant::new(catalog, task).with_context(|| format!("task {name}"))?;
        let at = |labels: &[String], scale: f64| -> Result<Vec<Trajectory>> {
            labels
                .iter()
                .map(|l| plant.trajectory(task, l, scale))
                .collect()
        };
        let mut main = at(&task.validation, 1.0)?;
        main.extend(at(&task.train, 1.0)?);
        main.extend(at(&task.test, 1.0)?);
        let samples = main.first().map_or(0, Trajectory::len);
        let file = out.path().join(format!("{name}.npz"));
        TrajectoryDataset::new(main)?
            .save_npz(&file, true)
            .with_context(|| format!("writing {}", file.display()))?;
        written.push(file.clone());

        let mut test = BTreeMap::new();
        test.insert(scale_key(1.0), task.test.clone());
        let mut scaled = Vec::new();
        for &s in task.scales.iter().filter(|&&s| s != 1.0) {
            let t = at(&task.test, s)?;
            test.insert(scale_key(s), t.iter().map(|t| t.label.clone()).collect());
            scaled.extend(t);
        }
        let scales_file = out.path().join(format!("{name}-scales.npz"));
        let eval_scales_command = if scaled.is_empty() {
            None
        } else {
            let scaled = TrajectoryDataset::new(scaled)?;
            let labels = scaled.labels();
            scaled
                .save_npz(&scales_file, true)
                .with_context(|| format!("writing {}", scales_file.display()))?;
            written.push(scales_file.clone());
            Some(format!(
                "delan eval --checkpoint CHECKPOINT --data {} --test {}",
                scales_file.display(),
                labels.join(",")
            ))
        };
        let description = Description {
            task: name,
            robot: &task.robot,
            plant: &task.plant,
            profile: &loaded.origin,
            profile_sha256: &loaded.sha256,
            dt: task.dt,
            samples_per_trajectory: samples,
            validation: &task.validation,
            train: &task.train,
            test,
            train_command: train_command(&file, task),
            eval_scales_command,
        };
        let json = out.path().join(format!("{name}.json"));
        crate::reproduce::write_json(&json, &description)?;
        written.push(json);
    }
    Ok(written)
}

/// `1`, `2`, `2.5`: the scale as the labels write it.
fn scale_key(s: f64) -> String {
    format!("{s}")
}

/// The `delan train` flags that give `task`'s split of the exported `<task>.npz`.
fn train_command(file: &Path, task: &CosineTask) -> String {
    let mut c = format!(
        "delan train --data {} --test {}",
        file.display(),
        task.test.join(",")
    );
    if !task.validation.is_empty() {
        c.push_str(&format!(" --val-count {}", task.validation.len()));
    }
    c.push_str(" --out CHECKPOINT");
    c
}
