//! Trajectory datasets: per trajectory q, qd, qdd, tau and optional ground truth, read from
//! `.npz` files whose members are `<trajectory>/<field>.npy` (the character dataset's
//! layout, as numpy's `np.savez` and `np.savez_compressed` write it) or from CSV logs, split
//! by label, at random or in time (contiguous tails), flattened into [`Samples`] for
//! training. [`load`] is the one entry point that dispatches by format.
pub mod csv;
pub mod estimate;
pub mod npz;
#[cfg(feature = "mcap")]
pub mod recording;

/// Without the `mcap` feature there is no MCAP reader: an `.mcap` dataset is an error that
/// names the feature, never an empty or partial dataset, and a recovery never happens.
#[cfg(not(feature = "mcap"))]
pub mod recording {
    use crate::error::{Error, Result};
    use crate::TrajectoryDataset;
    use std::path::Path;

    /// What an `.mcap` needs in a build without MCAP support.
    pub const NO_MCAP: &str =
        "this build has no MCAP support: enable the `mcap` feature of delan-core";

    /// What a recording cut short would recover; no value exists in this build.
    #[derive(Clone, Debug, PartialEq, Eq)]
    pub enum Recovery {}

    impl std::fmt::Display for Recovery {
        fn fmt(&self, _: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            match *self {}
        }
    }

    /// Always the error [`NO_MCAP`], naming the file.
    pub fn read_dataset(path: impl AsRef<Path>) -> Result<(TrajectoryDataset, Option<Recovery>)> {
        Err(Error::Recording {
            path: path.as_ref().to_path_buf(),
            reason: NO_MCAP.into(),
        })
    }
}

use crate::error::{Error, Result};
use estimate::{EstimateOptions, EstimateReport, RawTrajectory};
use npz::NpyArray;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Largest magnitude a dataset value may have. Metrics square differences and the power
/// qd^T tau; above 1e60 the square of a power, (n * 1e60 * 1e60)^2, could overflow f64
/// (1.8e308) for realistic sizes, and no robot measures anything near it.
pub const MAX_ABS: f64 = 1e60;

/// Checks that `data` holds `len * per` values, all finite and within [`MAX_ABS`], naming
/// the trajectory, field and sample of the first that is not.
pub(crate) fn check_field(
    label: &str,
    field: &str,
    data: &[f64],
    per: usize,
    len: usize,
) -> Result<()> {
    let bad = |reason: String| Error::Trajectory {
        trajectory: label.to_string(),
        field: field.to_string(),
        reason,
    };
    if data.len() != len * per {
        return Err(bad(format!(
            "{} samples, but q has {len}",
            data.len() as f64 / per.max(1) as f64
        )));
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(bad(format!(
            "non-finite value {} at sample {}",
            data[i],
            i / per
        )));
    }
    if let Some(i) = data.iter().position(|v| v.abs() > MAX_ABS) {
        return Err(bad(format!(
            "value {:e} at sample {} exceeds {MAX_ABS:e} in magnitude (its square would overflow the metrics)",
            data[i],
            i / per
        )));
    }
    Ok(())
}

/// Ground-truth torque components of a simulated trajectory, each (len, n_dof) row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    /// H(q) qdd.
    pub m: Vec<f64>,
    /// c(q, qd).
    pub c: Vec<f64>,
    /// g(q).
    pub g: Vec<f64>,
    /// H(q), (len, n_dof, n_dof), where recorded.
    pub h: Option<Vec<f64>>,
}

/// One recorded trajectory; arrays are (len, n_dof) row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    pub label: String,
    pub n_dof: usize,
    /// Time stamps, where recorded.
    pub t: Option<Vec<f64>>,
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    pub qdd: Vec<f64>,
    pub tau: Vec<f64>,
    pub truth: Option<GroundTruth>,
}

impl Trajectory {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.q.len() / self.n_dof.max(1)
    }

    /// True for a trajectory without samples.
    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }

    /// Samples `range` of the trajectory, labelled `label[a:b]`.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Trajectory {
        let n = self.n_dof;
        let rows = |v: &[f64], per: usize| v[range.start * per..range.end * per].to_vec();
        Trajectory {
            label: format!("{}[{}:{}]", self.label, range.start, range.end),
            n_dof: n,
            t: self.t.as_ref().map(|t| rows(t, 1)),
            q: rows(&self.q, n),
            qd: rows(&self.qd, n),
            qdd: rows(&self.qdd, n),
            tau: rows(&self.tau, n),
            truth: self.truth.as_ref().map(|gt| GroundTruth {
                m: rows(&gt.m, n),
                c: rows(&gt.c, n),
                g: rows(&gt.g, n),
                h: gt.h.as_ref().map(|h| rows(h, n * n)),
            }),
        }
    }

    /// The trajectory of some joints only (0-based `joints`, distinct, each below `n_dof`):
    /// their columns of q, qd, qdd, tau and of the ground truth, and H's rows and columns
    /// of them. Where the other joints are still (qd = qdd = 0 there, as the WAM's wrist in
    /// the thesis' cosines), the selected rows of tau = H qdd + c + g are the smaller
    /// system's own, H_ss qdd_s + c_s + g_s (see [`Samples::select_joints`]).
    pub fn select_joints(&self, joints: &[usize]) -> Result<Trajectory> {
        let n = self.n_dof;
        let mut seen = vec![false; n];
        for &j in joints {
            if j >= n || std::mem::replace(&mut seen[j], true) {
                return Err(Error::Config(format!(
                    "joint selection {joints:?} of trajectory '{}': joint {j} is outside 0..{n} or named twice",
                    self.label
                )));
            }
        }
        if joints.is_empty() {
            return Err(Error::Config("joint selection is empty".into()));
        }
        let cols = |v: &[f64]| joint_columns(v, n, joints);
        let sub = |h: &[f64]| -> Vec<f64> {
            h.chunks(n * n)
                .flat_map(|m| {
                    joints
                        .iter()
                        .flat_map(move |&r| joints.iter().map(move |&c| m[r * n + c]))
                })
                .collect()
        };
        Ok(Trajectory {
            label: self.label.clone(),
            n_dof: joints.len(),
            t: self.t.clone(),
            q: cols(&self.q),
            qd: cols(&self.qd),
            qdd: cols(&self.qdd),
            tau: cols(&self.tau),
            truth: self.truth.as_ref().map(|gt| GroundTruth {
                m: cols(&gt.m),
                c: cols(&gt.c),
                g: cols(&gt.g),
                h: gt.h.as_deref().map(sub),
            }),
        })
    }

    /// Checks shapes, finiteness and magnitude ([`MAX_ABS`]), naming the trajectory, field
    /// and sample on failure.
    pub fn validate(&self) -> Result<()> {
        let n = self.n_dof;
        let len = self.len();
        let bad = |field: &str, reason: String| Error::Trajectory {
            trajectory: self.label.clone(),
            field: field.to_string(),
            reason,
        };
        if len == 0 {
            return Err(bad("q", "no samples".into()));
        }
        let mut fields: Vec<(&str, &[f64], usize)> = vec![
            ("q", &self.q, n),
            ("qd", &self.qd, n),
            ("qdd", &self.qdd, n),
            ("tau", &self.tau, n),
        ];
        if let Some(t) = &self.t {
            fields.push(("t", t, 1));
        }
        if let Some(gt) = &self.truth {
            fields.push(("m", &gt.m, n));
            fields.push(("c", &gt.c, n));
            fields.push(("g", &gt.g, n));
            if let Some(h) = &gt.h {
                fields.push(("H", h, n * n));
            }
        }
        for (name, data, per) in fields {
            check_field(&self.label, name, data, per, len)?;
        }
        Ok(())
    }
}

/// A set of trajectories of one robot.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryDataset {
    pub n_dof: usize,
    pub trajectories: Vec<Trajectory>,
}

/// The public code's default test characters.
pub const DEFAULT_TEST_LABELS: [&str; 3] = ["e", "q", "v"];

impl TrajectoryDataset {
    /// A dataset from trajectories, validated (same n_dof, distinct labels, shapes, values).
    pub fn new(trajectories: Vec<Trajectory>) -> Result<Self> {
        let Some(first) = trajectories.first() else {
            return Err(Error::Config(
                "a dataset needs at least one trajectory".into(),
            ));
        };
        let n_dof = first.n_dof;
        let mut seen = std::collections::BTreeSet::new();
        for t in &trajectories {
            if t.n_dof != n_dof {
                return Err(Error::Trajectory {
                    trajectory: t.label.clone(),
                    field: "q".into(),
                    reason: format!("{} joints, but the dataset has {n_dof}", t.n_dof),
                });
            }
            if !seen.insert(t.label.clone()) {
                return Err(Error::Config(format!(
                    "duplicate trajectory label '{}'",
                    t.label
                )));
            }
            t.validate()?;
        }
        Ok(Self {
            n_dof,
            trajectories,
        })
    }

    /// Every trajectory restricted to `joints` ([`Trajectory::select_joints`]): the data a
    /// learner of those joints trains on (`delan train --learned-joints`).
    pub fn select_joints(&self, joints: &[usize]) -> Result<Self> {
        Self::new(
            self.trajectories
                .iter()
                .map(|t| t.select_joints(joints))
                .collect::<Result<_>>()?,
        )
    }

    /// Reads an `.npz` with members `<label>/<field>.npy`: required q, tau (N, n); qd, qdd
    /// (N, n), estimated when missing (see [`estimate::complete`], default options); optional
    /// t (N), ground truth m, c, g (N, n) (all three or none) and H (N, n, n). Trajectories
    /// keep the order of the archive.
    pub fn load_npz(path: impl AsRef<Path>) -> Result<Self> {
        Ok(Self::load_npz_with(path, &EstimateOptions::default())?.0)
    }

    /// [`Self::load_npz`] with the estimation options for missing qd/qdd, and a report for
    /// each trajectory that needed an estimate.
    pub fn load_npz_with(
        path: impl AsRef<Path>,
        opts: &EstimateOptions,
    ) -> Result<(Self, Vec<EstimateReport>)> {
        let path = path.as_ref();
        let members = npz::read_npz(path)?;
        let mut order: Vec<String> = Vec::new();
        let mut by_label: BTreeMap<String, BTreeMap<String, NpyArray>> = BTreeMap::new();
        for (name, array) in members {
            let Some((label, field)) = name.rsplit_once('/') else {
                return Err(Error::Dataset {
                    path: path.to_path_buf(),
                    reason: format!("member '{name}' is not named <trajectory>/<field>"),
                });
            };
            if !by_label.contains_key(label) {
                order.push(label.to_string());
            }
            by_label
                .entry(label.to_string())
                .or_default()
                .insert(field.to_string(), array);
        }
        if order.is_empty() {
            return Err(Error::Dataset {
                path: path.to_path_buf(),
                reason: "archive holds no arrays".into(),
            });
        }
        let mut trajectories = Vec::with_capacity(order.len());
        let mut reports = Vec::new();
        for label in order {
            let mut fields = by_label.remove(&label).expect("label was collected");
            let raw = raw_from_fields(&label, &mut fields)?;
            match raw {
                RawTrajectory {
                    label,
                    n_dof,
                    t,
                    q,
                    qd: Some(qd),
                    qdd: Some(qdd),
                    tau,
                    truth,
                } => {
                    let traj = Trajectory {
                        label,
                        n_dof,
                        t,
                        q,
                        qd,
                        qdd,
                        tau,
                        truth,
                    };
                    traj.validate()?;
                    trajectories.push(traj);
                }
                raw => {
                    let (traj, report) = estimate::complete(raw, opts)?;
                    trajectories.push(traj);
                    reports.push(report);
                }
            }
        }
        let data = Self::new(trajectories).map_err(|e| match e {
            Error::Config(reason) => Error::Dataset {
                path: path.to_path_buf(),
                reason,
            },
            other => other,
        })?;
        Ok((data, reports))
    }

    /// Writes the dataset as an `.npz` that [`Self::load_npz`] and numpy's `np.load` read:
    /// `<label>/{q,qd,qdd,tau}` (N, n), t (N) and the ground truth where present; deflated
    /// (as `np.savez_compressed`) or stored (as `np.savez`).
    pub fn save_npz(&self, path: impl AsRef<Path>, compress: bool) -> Result<()> {
        let n = self.n_dof;
        let mut members: Vec<(String, Vec<usize>, &[f64])> = Vec::new();
        for tr in &self.trajectories {
            let len = tr.len();
            let name = |field: &str| format!("{}/{field}", tr.label);
            if let Some(t) = &tr.t {
                members.push((name("t"), vec![len], t));
            }
            let mut fields: Vec<(&str, &[f64])> = vec![
                ("q", &tr.q),
                ("qd", &tr.qd),
                ("qdd", &tr.qdd),
                ("tau", &tr.tau),
            ];
            if let Some(gt) = &tr.truth {
                fields.extend([("m", &gt.m[..]), ("c", &gt.c[..]), ("g", &gt.g[..])]);
            }
            for (field, v) in fields {
                members.push((name(field), vec![len, n], v));
            }
            if let Some(h) = tr.truth.as_ref().and_then(|gt| gt.h.as_ref()) {
                members.push((name("H"), vec![len, n, n], h));
            }
        }
        npz::write_npz(path, &members, compress)
    }

    /// Labels in dataset order.
    pub fn labels(&self) -> Vec<&str> {
        self.trajectories.iter().map(|t| t.label.as_str()).collect()
    }

    /// A trajectory by label.
    pub fn get(&self, label: &str) -> Option<&Trajectory> {
        self.trajectories.iter().find(|t| t.label == label)
    }

    /// (train, test): the named labels form the test set, the rest the training set. A name
    /// also selects its repetitions `name#k` (recordings label each execution that way).
    pub fn split_by_labels(&self, test: &[&str]) -> Result<(Vec<&Trajectory>, Vec<&Trajectory>)> {
        let named = |t: &Trajectory, l: &str| {
            t.label == l || t.label.split_once('#').is_some_and(|(base, _)| base == l)
        };
        for l in test {
            if !self.trajectories.iter().any(|t| named(t, l)) {
                return Err(Error::Config(format!(
                    "test trajectory '{l}' not in the dataset (labels: {})",
                    self.labels().join(",")
                )));
            }
        }
        let (te, tr): (Vec<&Trajectory>, Vec<&Trajectory>) = self
            .trajectories
            .iter()
            .partition(|t| test.iter().any(|l| named(t, l)));
        if tr.is_empty() {
            return Err(Error::Config(
                "the split leaves no training trajectory".into(),
            ));
        }
        Ok((tr, te))
    }

    /// (train, test): `n_train` trajectories drawn with `seed`, the rest for testing.
    pub fn split_random(
        &self,
        n_train: usize,
        seed: u64,
    ) -> Result<(Vec<&Trajectory>, Vec<&Trajectory>)> {
        let total = self.trajectories.len();
        if n_train == 0 || n_train >= total {
            return Err(Error::Config(format!(
                "train count must be in 1..{total}, got {n_train}"
            )));
        }
        let mut idx: Vec<usize> = (0..total).collect();
        idx.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
        let mut train: Vec<usize> = idx[..n_train].to_vec();
        train.sort_unstable();
        let (tr, te) = (0..total).partition::<Vec<usize>, _>(|i| train.contains(i));
        Ok((
            tr.iter().map(|&i| &self.trajectories[i]).collect(),
            te.iter().map(|&i| &self.trajectories[i]).collect(),
        ))
    }
}

/// The file formats [`load`] reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// numpy `.npz`, `<label>/<field>` members.
    Npz,
    /// One CSV log per trajectory (needs [`LoadOptions::csv`]).
    Csv,
    /// An MCAP recording of `delan online --record` ([`recording`]), one trajectory per
    /// executed trajectory.
    Mcap,
}

impl Format {
    /// The format a file name's extension says (`.npz`, `.csv`/`.txt`/`.tsv`), if any.
    pub fn from_path(path: &Path) -> Option<Format> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "npz" => Some(Format::Npz),
            "csv" | "tsv" | "txt" => Some(Format::Csv),
            "mcap" => Some(Format::Mcap),
            _ => None,
        }
    }
}

/// How [`load`] reads a dataset.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoadOptions {
    /// The format; `None`: from the first file's extension.
    pub format: Option<Format>,
    /// Column map, header and delimiter of CSV logs.
    pub csv: Option<csv::CsvOptions>,
    /// Rate and Savitzky-Golay settings for what a log lacks.
    pub estimate: EstimateOptions,
}

/// A loaded dataset and what was estimated for it.
#[derive(Clone, Debug, PartialEq)]
pub struct Loaded {
    pub dataset: TrajectoryDataset,
    /// One report per trajectory that needed an estimate (every CSV log gets one).
    pub reports: Vec<EstimateReport>,
    /// For a recording cut short (its writer died), what was recovered; the caller should
    /// warn with it.
    pub recovery: Option<recording::Recovery>,
}

/// Loads a dataset from one `.npz`, one `.mcap` recording of an online run, or CSV logs (one
/// trajectory per file, labelled by the file stem): the single entry point below the CLI,
/// the control crate and the Python package.
pub fn load(paths: &[PathBuf], opts: &LoadOptions) -> Result<Loaded> {
    let Some(first) = paths.first() else {
        return Err(Error::Config("no dataset file given".into()));
    };
    let format = match opts.format.or_else(|| Format::from_path(first)) {
        Some(f) => f,
        None => {
            return Err(Error::Dataset {
                path: first.clone(),
                reason: "unknown format (extension .npz, .csv or .mcap)".into(),
            })
        }
    };
    if format != Format::Csv && paths.len() != 1 {
        return Err(Error::Config(format!(
            "an .npz or .mcap dataset is one file, got {}",
            paths.len()
        )));
    }
    match format {
        Format::Npz => {
            let (dataset, reports) = TrajectoryDataset::load_npz_with(first, &opts.estimate)?;
            Ok(Loaded {
                dataset,
                reports,
                recovery: None,
            })
        }
        Format::Mcap => {
            let (dataset, recovery) = recording::read_dataset(first)?;
            Ok(Loaded {
                dataset,
                reports: Vec::new(),
                recovery,
            })
        }
        Format::Csv => {
            let Some(csv_opts) = &opts.csv else {
                return Err(Error::Dataset {
                    path: first.clone(),
                    reason: "a CSV log needs a column map (delan import --columns q=..,tau=..)"
                        .into(),
                });
            };
            let (dataset, reports) = import_csv(paths, csv_opts, &opts.estimate)?;
            Ok(Loaded {
                dataset,
                reports,
                recovery: None,
            })
        }
    }
}

/// CSV logs as a dataset, one trajectory per file labelled by its file stem, with missing
/// qd/qdd estimated ([`estimate::complete`]) and a report per file. Two files with the
/// same stem are an error naming both.
pub fn import_csv(
    paths: &[PathBuf],
    csv_opts: &csv::CsvOptions,
    opts: &EstimateOptions,
) -> Result<(TrajectoryDataset, Vec<EstimateReport>)> {
    let mut seen: BTreeMap<String, &PathBuf> = BTreeMap::new();
    let mut trajectories = Vec::with_capacity(paths.len());
    let mut reports = Vec::with_capacity(paths.len());
    for path in paths {
        let label = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .filter(|s| !s.is_empty())
            .ok_or_else(|| Error::Dataset {
                path: path.clone(),
                reason: "no file name to label the trajectory with".into(),
            })?;
        if let Some(other) = seen.insert(label.clone(), path) {
            return Err(Error::Dataset {
                path: path.clone(),
                reason: format!(
                    "label '{label}' is also the stem of {}; rename one",
                    other.display()
                ),
            });
        }
        let raw = csv::read_csv(path, &label, csv_opts)?;
        let (traj, report) = estimate::complete(raw, opts).map_err(|e| match e {
            Error::Config(reason) => Error::Dataset {
                path: path.clone(),
                reason,
            },
            other => other,
        })?;
        trajectories.push(traj);
        reports.push(report);
    }
    Ok((TrajectoryDataset::new(trajectories)?, reports))
}

/// Train, validation and test trajectories of a time-contiguous split.
#[derive(Clone, Debug, PartialEq)]
pub struct TimeSplit {
    pub train: Vec<Trajectory>,
    pub validation: Vec<Trajectory>,
    pub test: Vec<Trajectory>,
}

/// Splits every trajectory in time: the last `test_tail` of its samples for testing, the
/// `val_tail` before them for validation, the rest for training (fractions of each
/// trajectory's length, rounded to whole samples; 0 leaves a set empty). Never a random
/// split of samples, which would put neighbours of every test sample into training.
/// Pieces are labelled `label[a:b]` by their sample range. qd/qdd estimated before the
/// split used windows that may reach a few samples across a cut; the targets (tau) do not.
pub fn time_split(trajs: &[&Trajectory], val_tail: f64, test_tail: f64) -> Result<TimeSplit> {
    let frac_ok = |f: f64| f.is_finite() && (0.0..1.0).contains(&f);
    if !frac_ok(val_tail) || !frac_ok(test_tail) || val_tail + test_tail >= 1.0 {
        return Err(Error::Config(format!(
            "tail fractions must be in [0, 1) and leave training samples (validation {val_tail}, test {test_tail})"
        )));
    }
    let mut out = TimeSplit {
        train: Vec::new(),
        validation: Vec::new(),
        test: Vec::new(),
    };
    for tr in trajs {
        let len = tr.len();
        let n_test = (test_tail * len as f64).round() as usize;
        let n_val = (val_tail * len as f64).round() as usize;
        let short = |what: &str| Error::Trajectory {
            trajectory: tr.label.clone(),
            field: "q".into(),
            reason: format!(
                "{len} samples are too few for a {what} tail of {} (validation) + {} (test)",
                val_tail, test_tail
            ),
        };
        if (test_tail > 0.0 && n_test == 0) || (val_tail > 0.0 && n_val == 0) {
            return Err(short("non-empty"));
        }
        if n_test + n_val >= len {
            return Err(short("training part and a"));
        }
        let cut_val = len - n_test - n_val;
        let cut_test = len - n_test;
        out.train.push(tr.slice(0..cut_val));
        if n_val > 0 {
            out.validation.push(tr.slice(cut_val..cut_test));
        }
        if n_test > 0 {
            out.test.push(tr.slice(cut_test..len));
        }
    }
    Ok(out)
}

/// Columns `joints` of the rows of `n` values in `v` (row-major), row by row: what
/// [`Trajectory::select_joints`] and [`Samples::select_joints`] keep of each field.
fn joint_columns(v: &[f64], n: usize, joints: &[usize]) -> Vec<f64> {
    v.chunks(n)
        .flat_map(|row| joints.iter().map(move |&j| row[j]))
        .collect()
}

/// The fields a trajectory's npz members are read from.
const NPZ_FIELDS: [&str; 9] = ["q", "qd", "qdd", "tau", "t", "m", "c", "g", "H"];

/// The fields of one trajectory's members, shapes checked against q's (N, n). Members of
/// other names are ignored (the character data also holds p and pdot), except one that
/// reads as a field once lower-cased and stripped of everything but letters and digits
/// (`qdd `, `QDD`, `qdd_`, `q-dd`): a misspelt field would otherwise be dropped and, for qd
/// or qdd, estimated instead without a word.
fn raw_from_fields(label: &str, fields: &mut BTreeMap<String, NpyArray>) -> Result<RawTrajectory> {
    let err = |field: &str, reason: String| Error::Trajectory {
        trajectory: label.to_string(),
        field: field.to_string(),
        reason,
    };
    for name in fields.keys() {
        let bare: String = name.chars().filter(char::is_ascii_alphanumeric).collect();
        let near = NPZ_FIELDS
            .iter()
            .find(|f| **f != name.as_str() && f.eq_ignore_ascii_case(&bare));
        if let Some(f) = near {
            return Err(err(
                f,
                format!(
                    "member '{label}/{name}.npy' reads as '{f}' but is not named so; rename it \
                     (fields: {})",
                    NPZ_FIELDS.join(", ")
                ),
            ));
        }
    }
    let Some(q) = fields.remove("q") else {
        return Err(err("q", "missing".into()));
    };
    let (len, n_dof) = match q.shape.as_slice() {
        [len, n] if *n > 0 => (*len, *n),
        other => return Err(err("q", format!("shape {other:?}, expected (N, n_dof)"))),
    };
    // Time is (N,) as numpy saves a vector; (N, 1) is accepted too.
    let t = match fields.remove("t") {
        None => None,
        Some(a) if a.shape == [len] || a.shape == [len, 1] => Some(a.data),
        Some(a) => return Err(err("t", format!("shape {:?}, expected ({len},)", a.shape))),
    };
    let mut take = |field: &str, shape: &[usize]| -> Result<Option<Vec<f64>>> {
        match fields.remove(field) {
            None => Ok(None),
            Some(a) if a.shape == shape => Ok(Some(a.data)),
            Some(a) if a.shape.len() == shape.len() && a.shape[1..] == shape[1..] => Err(err(
                field,
                format!("{} samples, but q has {len}", a.shape[0]),
            )),
            Some(a) => Err(err(
                field,
                format!("shape {:?}, expected {shape:?}", a.shape),
            )),
        }
    };
    let tau = take("tau", &[len, n_dof])?.ok_or_else(|| err("tau", "missing".into()))?;
    let qd = take("qd", &[len, n_dof])?;
    let qdd = take("qdd", &[len, n_dof])?;
    let (m, c, g) = (
        take("m", &[len, n_dof])?,
        take("c", &[len, n_dof])?,
        take("g", &[len, n_dof])?,
    );
    let h = take("H", &[len, n_dof, n_dof])?;
    let truth = match (m, c, g) {
        (Some(m), Some(c), Some(g)) => Some(GroundTruth { m, c, g, h }),
        (None, None, None) => None,
        _ => {
            return Err(err(
                "m",
                "ground truth needs all of m, c, g or none of them".into(),
            ))
        }
    };
    Ok(RawTrajectory {
        label: label.to_string(),
        n_dof,
        t,
        q: q.data,
        qd,
        qdd,
        tau,
        truth,
    })
}

/// Per-column population variance of a (len, n) row-major array:
/// var_j = 1/len sum_i (x_ij - mean_j)^2.
pub fn column_variance(x: &[f64], n: usize) -> Vec<f64> {
    let len = (x.len() / n.max(1)) as f64;
    (0..n)
        .map(|j| {
            let col = x.iter().skip(j).step_by(n);
            let mean = col.clone().sum::<f64>() / len;
            col.map(|v| (v - mean).powi(2)).sum::<f64>() / len
        })
        .collect()
}

/// Samples of several trajectories, concatenated: (len, n_dof) row-major arrays.
#[derive(Clone, Debug, PartialEq)]
pub struct Samples {
    pub n_dof: usize,
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    pub qdd: Vec<f64>,
    pub tau: Vec<f64>,
    /// Ground truth (m, c, g) where every trajectory has it.
    pub truth: Option<(Vec<f64>, Vec<f64>, Vec<f64>)>,
}

impl Samples {
    /// Concatenates trajectories (in the given order).
    pub fn from_trajectories(trajs: &[&Trajectory]) -> Result<Self> {
        let Some(first) = trajs.first() else {
            return Err(Error::Config("no trajectories to take samples from".into()));
        };
        let n_dof = first.n_dof;
        // Reserved whole and fallibly: the sizes come from the input (a dataset near the npz
        // bound is 1 GiB, and this is a second copy of it), so a process under a memory limit
        // refuses it instead of aborting.
        let values: usize = trajs.iter().map(|t| t.q.len()).sum();
        let field = |name: &str| {
            crate::bounds::try_vec::<f64>(values, || {
                format!(
                    "the {name} of {} samples ({} trajectories)",
                    values / n_dof.max(1),
                    trajs.len()
                )
            })
        };
        let truth = trajs.iter().all(|t| t.truth.is_some());
        let mut s = Samples {
            n_dof,
            q: field("q")?,
            qd: field("qd")?,
            qdd: field("qdd")?,
            tau: field("tau")?,
            truth: if truth {
                Some((
                    field("true inertial torques")?,
                    field("true Coriolis torques")?,
                    field("true gravity torques")?,
                ))
            } else {
                None
            },
        };
        for t in trajs {
            if t.n_dof != n_dof {
                return Err(Error::Config(format!(
                    "trajectory '{}' has {} joints, expected {n_dof}",
                    t.label, t.n_dof
                )));
            }
            s.q.extend_from_slice(&t.q);
            s.qd.extend_from_slice(&t.qd);
            s.qdd.extend_from_slice(&t.qdd);
            s.tau.extend_from_slice(&t.tau);
            if let (Some((m, c, g)), Some(gt)) = (s.truth.as_mut(), t.truth.as_ref()) {
                m.extend_from_slice(&gt.m);
                c.extend_from_slice(&gt.c);
                g.extend_from_slice(&gt.g);
            }
        }
        Ok(s)
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.q.len() / self.n_dof.max(1)
    }

    /// The samples of some joints only (0-based `joints`, each below `n_dof`): their columns
    /// of q, qd, qdd, tau and of the ground-truth torque parts (inertial, Coriolis, gravity).
    /// Where the other joints are still (qd = qdd = 0 there), the selected rows of
    /// tau = H qdd + c + g are the smaller system's own: H_ss qdd_s + c_s + g_s.
    pub fn select_joints(&self, joints: &[usize]) -> Result<Samples> {
        let n = self.n_dof;
        if joints.is_empty() || joints.iter().any(|&j| j >= n) {
            return Err(Error::Config(format!(
                "joint selection {joints:?} is empty or outside the samples' joints 0..{n}"
            )));
        }
        let cols = |v: &[f64]| joint_columns(v, n, joints);
        let truth = self
            .truth
            .as_ref()
            .map(|(m, c, g)| (cols(m), cols(c), cols(g)));
        Ok(Samples {
            n_dof: joints.len(),
            q: cols(&self.q),
            qd: cols(&self.qd),
            qdd: cols(&self.qdd),
            tau: cols(&self.tau),
            truth,
        })
    }

    /// Checks that every array holds `len` rows of `n_dof` values (samples built by hand
    /// can disagree), naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.n_dof == 0 {
            return Err(Error::Shape {
                what: "samples".into(),
                reason: "0 joints".into(),
            });
        }
        let len = self.q.len() / self.n_dof;
        let mut fields: Vec<(&str, usize)> = vec![
            ("q", self.q.len()),
            ("qd", self.qd.len()),
            ("qdd", self.qdd.len()),
            ("tau", self.tau.len()),
        ];
        if let Some((m, c, g)) = &self.truth {
            fields.extend([("m", m.len()), ("c", c.len()), ("g", g.len())]);
        }
        for (name, got) in fields {
            if got != len * self.n_dof {
                return Err(Error::Shape {
                    what: format!("samples: '{name}'"),
                    reason: format!(
                        "{got} values, expected {len} x {} = {}",
                        self.n_dof,
                        len * self.n_dof
                    ),
                });
            }
        }
        Ok(())
    }

    /// True without samples.
    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }

    /// Appends `other`'s samples. The ground truth survives only where both sides have it.
    pub fn append(&mut self, other: &Samples) -> Result<()> {
        if other.n_dof != self.n_dof {
            return Err(Error::Config(format!(
                "samples have {} joints, expected {}",
                other.n_dof, self.n_dof
            )));
        }
        self.q.extend_from_slice(&other.q);
        self.qd.extend_from_slice(&other.qd);
        self.qdd.extend_from_slice(&other.qdd);
        self.tau.extend_from_slice(&other.tau);
        self.truth = match (self.truth.take(), &other.truth) {
            (Some((mut m, mut c, mut g)), Some((om, oc, og))) => {
                m.extend_from_slice(om);
                c.extend_from_slice(oc);
                g.extend_from_slice(og);
                Some((m, c, g))
            }
            _ => None,
        };
        Ok(())
    }

    /// Per-joint variance of tau (population variance, as numpy's default).
    pub fn tau_variance(&self) -> Vec<f64> {
        column_variance(&self.tau, self.n_dof)
    }

    /// The samples at `idx`, in that order.
    pub fn select(&self, idx: &[usize]) -> Samples {
        let n = self.n_dof;
        let pick = |v: &[f64]| -> Vec<f64> {
            idx.iter()
                .flat_map(|&i| v[i * n..(i + 1) * n].iter().copied())
                .collect()
        };
        Samples {
            n_dof: n,
            q: pick(&self.q),
            qd: pick(&self.qd),
            qdd: pick(&self.qdd),
            tau: pick(&self.tau),
            truth: self
                .truth
                .as_ref()
                .map(|(m, c, g)| (pick(m), pick(c), pick(g))),
        }
    }
}
