//! Trajectory datasets: per trajectory q, qd, qdd, tau and optional ground truth, read from
//! `.npz` files whose members are `<trajectory>/<field>.npy` (the character dataset's
//! layout), split by label or at random, flattened into [`Samples`] for training.
use crate::error::{Error, Result};
use candle_core::{DType, Tensor};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::Path;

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

    /// Checks shapes and finiteness, naming the trajectory and field on failure.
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
            if data.len() != len * per {
                return Err(bad(
                    name,
                    format!(
                        "{} samples, but q has {len}",
                        data.len() as f64 / per as f64
                    ),
                ));
            }
            if let Some(i) = data.iter().position(|v| !v.is_finite()) {
                return Err(bad(
                    name,
                    format!("non-finite value {} at sample {}", data[i], i / per),
                ));
            }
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

    /// Reads an `.npz` with members `<label>/<field>.npy`: required q, qd, qdd, tau (N, n);
    /// optional t (N), ground truth m, c, g (N, n) (all three or none) and H (N, n, n).
    /// Trajectories keep the order of the archive.
    pub fn load_npz(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        if !path.exists() {
            return Err(Error::Io {
                path: path.to_path_buf(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
            });
        }
        let members = Tensor::read_npz(path).map_err(|e| Error::Npz {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        let mut order: Vec<String> = Vec::new();
        let mut by_label: BTreeMap<String, BTreeMap<String, Tensor>> = BTreeMap::new();
        for (name, tensor) in members {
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
                .insert(field.to_string(), tensor);
        }
        if order.is_empty() {
            return Err(Error::Dataset {
                path: path.to_path_buf(),
                reason: "archive holds no arrays".into(),
            });
        }
        let mut trajectories = Vec::with_capacity(order.len());
        for label in order {
            let fields = &by_label[&label];
            trajectories.push(trajectory_from_fields(&label, fields)?);
        }
        Self::new(trajectories).map_err(|e| match e {
            Error::Config(reason) => Error::Dataset {
                path: path.to_path_buf(),
                reason,
            },
            other => other,
        })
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

fn trajectory_from_fields(label: &str, fields: &BTreeMap<String, Tensor>) -> Result<Trajectory> {
    let err = |field: &str, reason: String| Error::Trajectory {
        trajectory: label.to_string(),
        field: field.to_string(),
        reason,
    };
    let get = |field: &str, required: bool| -> Result<Option<(Vec<usize>, Vec<f64>)>> {
        let Some(t) = fields.get(field) else {
            return if required {
                Err(err(field, "missing".into()))
            } else {
                Ok(None)
            };
        };
        let dims = t.dims().to_vec();
        let v: Vec<f64> = t
            .to_dtype(DType::F64)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1())
            .map_err(|e| err(field, format!("not a numeric array: {e}")))?;
        Ok(Some((dims, v)))
    };
    let (qdims, q) = get("q", true)?.expect("required");
    let n_dof = match qdims.as_slice() {
        [_, n] if *n > 0 => *n,
        other => return Err(err("q", format!("shape {other:?}, expected (N, n_dof)"))),
    };
    let len = qdims[0];
    let matrix = |field: &str, required: bool| -> Result<Option<Vec<f64>>> {
        match get(field, required)? {
            None => Ok(None),
            Some((dims, v)) => {
                if dims.len() != 2 || dims[1] != n_dof {
                    return Err(err(
                        field,
                        format!("shape {dims:?}, expected ({len}, {n_dof})"),
                    ));
                }
                if dims[0] != len {
                    return Err(err(field, format!("{} samples, but q has {len}", dims[0])));
                }
                Ok(Some(v))
            }
        }
    };
    let qd = matrix("qd", true)?.expect("required");
    let qdd = matrix("qdd", true)?.expect("required");
    let tau = matrix("tau", true)?.expect("required");
    let t = match get("t", false)? {
        None => None,
        Some((dims, v)) => {
            if dims.iter().product::<usize>() != len || dims.len() > 2 {
                return Err(err("t", format!("shape {dims:?}, expected ({len},)")));
            }
            Some(v)
        }
    };
    let (m, c, g) = (
        matrix("m", false)?,
        matrix("c", false)?,
        matrix("g", false)?,
    );
    let truth = match (m, c, g) {
        (Some(m), Some(c), Some(g)) => {
            let h = match get("H", false)? {
                None => None,
                Some((dims, v)) => {
                    if dims != [len, n_dof, n_dof] {
                        return Err(err(
                            "H",
                            format!("shape {dims:?}, expected ({len}, {n_dof}, {n_dof})"),
                        ));
                    }
                    Some(v)
                }
            };
            Some(GroundTruth { m, c, g, h })
        }
        (None, None, None) => None,
        _ => {
            return Err(err(
                "m",
                "ground truth needs all of m, c, g or none of them".into(),
            ))
        }
    };
    let traj = Trajectory {
        label: label.to_string(),
        n_dof,
        t,
        q,
        qd,
        qdd,
        tau,
        truth,
    };
    traj.validate()?;
    Ok(traj)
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
        let mut s = Samples {
            n_dof,
            q: Vec::new(),
            qd: Vec::new(),
            qdd: Vec::new(),
            tau: Vec::new(),
            truth: trajs
                .iter()
                .all(|t| t.truth.is_some())
                .then(|| (Vec::new(), Vec::new(), Vec::new())),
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

    /// Checks that every array holds `len` rows of `n_dof` values (samples built by hand
    /// can disagree), naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.n_dof == 0 {
            return Err(Error::Config("samples have 0 joints".into()));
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
                return Err(Error::Config(format!(
                    "samples: '{name}' has {got} values, expected {len} x {} = {}",
                    self.n_dof,
                    len * self.n_dof
                )));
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
