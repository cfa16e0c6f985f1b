//! `delan.Dataset`: trajectories of (q, qd, qdd, tau), read by the CLI's loaders.
use crate::arrays::{self, check_finite, value_error_shape};
use crate::errors::{value_error, OrPy};
use delan_core::dataset::csv::{ColumnMap, CsvOptions, Delimiter};
use delan_core::dataset::estimate::{
    self, EstimateOptions, RateSpec, RawTrajectory, DEFAULT_ORDER,
};
use delan_core::dataset::{self as ds, GroundTruth, Samples, TrajectoryDataset};
use delan_core::Trajectory;
use numpy::{PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use std::path::PathBuf;

/// Trajectories of joint positions q, velocities qd, accelerations qdd and torques tau,
/// each (len, n_dof); the attributes `q`, `qd`, `qdd`, `tau` concatenate them, (N, n_dof),
/// as new read-only arrays (copies: the dataset itself never changes). `lengths` and
/// `trajectory(label)` give the trajectories one by one, `truth` the ground-truth
/// components where the data holds them. Picklable.
#[pyclass(module = "delan", frozen)]
pub struct Dataset {
    pub inner: TrajectoryDataset,
    /// Where it came from (a path, or `<arrays>`), recorded in a checkpoint's `meta.data`.
    pub source: String,
}

impl Dataset {
    /// The samples of every trajectory, in order.
    pub fn samples(&self) -> PyResult<Samples> {
        let all: Vec<&Trajectory> = self.inner.trajectories.iter().collect();
        Samples::from_trajectories(&all).py()
    }

    /// One field of every trajectory, concatenated, as a new read-only (N, n_dof) array: a
    /// copy, so writing into it could change nothing here, and numpy says so ("assignment
    /// destination is read-only") instead of letting the write vanish.
    fn field<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&Trajectory) -> &[f64],
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.inner.n_dof;
        let data: Vec<f64> = self
            .inner
            .trajectories
            .iter()
            .flat_map(|t| f(t).iter().copied())
            .collect();
        let rows = data.len() / n;
        arrays::read_only(arrays::array(py, data, &[rows, n])?)
    }

    /// The ground truth of every trajectory, or None when one has none.
    fn truths(&self) -> Option<Vec<&GroundTruth>> {
        self.inner
            .trajectories
            .iter()
            .map(|t| t.truth.as_ref())
            .collect()
    }

    fn of(&self, trajectories: Vec<Trajectory>, what: &str) -> PyResult<Dataset> {
        Ok(Dataset {
            inner: TrajectoryDataset::new(trajectories).py()?,
            source: format!("{}[{what}]", self.source),
        })
    }
}

/// A warning of the loaders (an estimated derivative that agrees poorly, ...) through
/// Python's `warnings.warn` (a UserWarning), so filters and `pytest.warns` see it.
fn warn(py: Python<'_>, msg: String) -> PyResult<()> {
    let msg = crate::errors::in_python_words(&msg);
    py.import("warnings")?.call_method1("warn", (msg,))?;
    Ok(())
}

/// One array argument as a list of (len, n) blocks: a 2-D array is one trajectory, a list or
/// tuple of 2-D arrays several.
fn blocks(
    py: Python<'_>,
    obj: &Bound<'_, PyAny>,
    name: &str,
) -> PyResult<Vec<(Vec<f64>, usize, usize)>> {
    let items: Vec<Bound<'_, PyAny>> =
        if obj.is_instance_of::<PyList>() || obj.is_instance_of::<pyo3::types::PyTuple>() {
            obj.try_iter()?.collect::<PyResult<_>>()?
        } else {
            vec![obj.clone()]
        };
    items
        .iter()
        .enumerate()
        .map(|(i, it)| {
            let a = arrays::f64_array(py, it)?;
            let shape = a.shape().to_vec();
            let &[len, n] = shape.as_slice() else {
                return Err(value_error_shape(name, i, &shape));
            };
            let data = a
                .readonly()
                .as_slice()
                .map_err(|e| value_error(e.to_string()))?
                .to_vec();
            check_finite(name, &data)?;
            Ok((data, len, n))
        })
        .collect()
}

#[pymethods]
impl Dataset {
    /// Reads a dataset as `delan train --data` does: an `.npz` of `<label>/<field>.npy`
    /// members (q, tau required; qd, qdd estimated when missing) or an `.mcap` recording of
    /// `delan online --record`.
    #[staticmethod]
    fn from_npz(path: PathBuf) -> PyResult<Dataset> {
        delan_core::io::preflight::check_input_file(&path).py()?;
        let loaded = delan_core::dataset::load(
            std::slice::from_ref(&path),
            &delan_core::dataset::LoadOptions::default(),
        )
        .py()?;
        // The CLI's warnings (estimated derivatives, a recording cut short), as Python ones.
        Python::attach(|py| -> PyResult<()> {
            for r in &loaded.reports {
                for w in &r.warnings {
                    warn(py, format!("trajectory '{}': {w}", r.label))?;
                }
            }
            if let Some(r) = &loaded.recovery {
                warn(py, format!("{}: {r}", path.display()))?;
            }
            Ok(())
        })?;
        let inner = loaded.dataset;
        Ok(Dataset {
            inner,
            source: path.display().to_string(),
        })
    }

    /// Reads CSV logs as `delan import` does, one trajectory per file labelled by its stem:
    /// `columns` maps fields to zero-based half-open column ranges
    /// (`q=A:B,tau=C:D[,qd=..][,qdd=..][,t=COL]`), missing qd and qdd are estimated by
    /// Savitzky-Golay filters at the rate found (`rate="auto"`) or given in Hz.
    #[staticmethod]
    #[pyo3(signature = (paths, columns, header=false, delimiter="auto", rate="auto", sg_window=None, sg_order=DEFAULT_ORDER, qdd_from="q"))]
    #[allow(clippy::too_many_arguments)]
    fn from_csv(
        py: Python<'_>,
        paths: &Bound<'_, PyAny>,
        columns: &str,
        header: bool,
        delimiter: &str,
        rate: &str,
        sg_window: Option<usize>,
        sg_order: usize,
        qdd_from: &str,
    ) -> PyResult<Dataset> {
        let paths: Vec<PathBuf> = match paths.extract::<PathBuf>() {
            Ok(p) => vec![p],
            Err(_) => paths.extract()?,
        };
        let csv = CsvOptions {
            columns: columns.parse::<ColumnMap>().py()?,
            header,
            delimiter: delimiter.parse::<Delimiter>().py()?,
        };
        let estimate = EstimateOptions {
            rate: rate.parse::<RateSpec>().py()?,
            window: sg_window,
            order: sg_order,
            qdd_from: qdd_from.parse::<estimate::QddFrom>().py()?,
        };
        let (inner, reports) = ds::import_csv(&paths, &csv, &estimate).py()?;
        for r in &reports {
            for w in &r.warnings {
                warn(py, format!("trajectory '{}': {w}", r.label))?;
            }
        }
        let source = paths
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(",");
        Ok(Dataset { inner, source })
    }

    /// A dataset from arrays: each of q, qd, tau (and qdd) is one (len, n) array or a list
    /// of them (one per trajectory, labelled by `labels`, default "0", "1", ...). A missing
    /// qdd is estimated as `delan import` does: a Savitzky-Golay derivative of q at `rate_hz`
    /// (inferred from q and qd when None).
    #[staticmethod]
    #[pyo3(signature = (q, qd, tau, qdd=None, labels=None, rate_hz=None))]
    fn from_arrays(
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        qd: &Bound<'_, PyAny>,
        tau: &Bound<'_, PyAny>,
        qdd: Option<&Bound<'_, PyAny>>,
        labels: Option<Vec<String>>,
        rate_hz: Option<f64>,
    ) -> PyResult<Dataset> {
        let q = blocks(py, q, "q")?;
        let qd = blocks(py, qd, "qd")?;
        let tau = blocks(py, tau, "tau")?;
        let qdd = qdd.map(|a| blocks(py, a, "qdd")).transpose()?;
        let k = q.len();
        let labels = labels.unwrap_or_else(|| (0..k).map(|i| i.to_string()).collect());
        for (name, len) in [
            ("qd", qd.len()),
            ("tau", tau.len()),
            ("labels", labels.len()),
        ]
        .into_iter()
        .chain(qdd.as_ref().map(|v| ("qdd", v.len())))
        {
            if len != k {
                return Err(value_error(format!(
                    "'{name}' has {len} trajectories, 'q' has {k}"
                )));
            }
        }
        let rate = match rate_hz {
            None => RateSpec::Auto,
            Some(h) => format!("{h}").parse::<RateSpec>().py()?,
        };
        let opts = EstimateOptions {
            rate,
            ..Default::default()
        };
        let mut trajectories = Vec::with_capacity(k);
        for i in 0..k {
            let (n, len) = (q[i].2, q[i].1);
            let check = |name: &str, b: &(Vec<f64>, usize, usize)| {
                if (b.1, b.2) != (len, n) {
                    return Err(value_error(format!(
                        "trajectory '{}': '{name}' has shape ({}, {}), 'q' has ({len}, {n})",
                        labels[i], b.1, b.2
                    )));
                }
                Ok(())
            };
            check("qd", &qd[i])?;
            check("tau", &tau[i])?;
            if let Some(a) = &qdd {
                check("qdd", &a[i])?;
            }
            let raw = RawTrajectory {
                label: labels[i].clone(),
                n_dof: n,
                t: None,
                q: q[i].0.clone(),
                qd: Some(qd[i].0.clone()),
                qdd: qdd.as_ref().map(|a| a[i].0.clone()),
                tau: tau[i].0.clone(),
                truth: None,
            };
            let (t, report) = estimate::complete(raw, &opts).py()?;
            for w in &report.warnings {
                warn(py, format!("trajectory '{}': {w}", report.label))?;
            }
            trajectories.push(t);
        }
        Ok(Dataset {
            inner: TrajectoryDataset::new(trajectories).py()?,
            source: "<arrays>".into(),
        })
    }

    /// (train, test): the trajectories labelled `test` against the rest (`delan train
    /// --test`), or the last fraction `test_tail` of every trajectory (`--test-tail`).
    #[pyo3(signature = (test=None, test_tail=None))]
    fn split(
        &self,
        test: Option<Vec<String>>,
        test_tail: Option<f64>,
    ) -> PyResult<(Dataset, Dataset)> {
        match (test, test_tail) {
            (Some(labels), None) => {
                let l: Vec<&str> = labels.iter().map(String::as_str).collect();
                let (train, test) = self.inner.split_by_labels(&l).py()?;
                let own = |v: Vec<&Trajectory>| v.into_iter().cloned().collect::<Vec<_>>();
                Ok((self.of(own(train), "train")?, self.of(own(test), "test")?))
            }
            (None, Some(f)) => {
                let all: Vec<&Trajectory> = self.inner.trajectories.iter().collect();
                let s = ds::time_split(&all, 0.0, f).py()?;
                Ok((self.of(s.train, "train")?, self.of(s.test, "test")?))
            }
            _ => Err(value_error(
                "split takes exactly one of test=[labels] and test_tail=fraction",
            )),
        }
    }

    /// The trajectory labels, in order.
    #[getter]
    fn labels(&self) -> Vec<String> {
        self.inner
            .trajectories
            .iter()
            .map(|t| t.label.clone())
            .collect()
    }

    /// Degrees of freedom.
    #[getter]
    fn n_dof(&self) -> usize {
        self.inner.n_dof
    }

    /// The samples of every trajectory, in order: (len, n_dof) each.
    #[getter]
    fn lengths(&self) -> Vec<usize> {
        self.inner.trajectories.iter().map(|t| t.len()).collect()
    }

    /// The trajectory labelled `label` as a Dataset of its own (a copy; its `q`, `tau`,
    /// `truth`, ... are that trajectory's); KeyError for a label the dataset lacks.
    fn trajectory(&self, label: &str) -> PyResult<Dataset> {
        let Some(t) = self.inner.get(label) else {
            return Err(pyo3::exceptions::PyKeyError::new_err(format!(
                "no trajectory '{label}' (labels: {})",
                self.inner.labels().join(", ")
            )));
        };
        self.of(vec![t.clone()], label)
    }

    /// The ground-truth torque components where the data holds them (an `.npz` with
    /// `<label>/m`, `c`, `g` and optionally `H` members, as simulated data has): a dict of
    /// new read-only arrays named as `Model.decompose` names its parts, `inertial` (H(q)
    /// qdd, the npz's `m`), `coriolis` (`c`), `gravity` (`g`), each (N, n_dof), and
    /// `mass_matrix` (`H`, (N, n_dof, n_dof)) when every trajectory records it. None when
    /// a trajectory has no ground truth (`trajectory(label).truth` gives each one's).
    #[getter]
    fn truth<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(truths) = self.truths() else {
            return Ok(None);
        };
        let n = self.inner.n_dof;
        let d = PyDict::new(py);
        let cat = |f: &dyn Fn(&GroundTruth) -> &[f64]| -> Vec<f64> {
            truths.iter().flat_map(|g| f(g).iter().copied()).collect()
        };
        let rows = self.__len__();
        for (key, data) in [
            ("inertial", cat(&|g| &g.m[..])),
            ("coriolis", cat(&|g| &g.c[..])),
            ("gravity", cat(&|g| &g.g[..])),
        ] {
            d.set_item(
                key,
                arrays::read_only(arrays::array(py, data, &[rows, n])?)?,
            )?;
        }
        if truths.iter().all(|g| g.h.is_some()) {
            let h = cat(&|g| g.h.as_deref().unwrap_or_default());
            d.set_item(
                "mass_matrix",
                arrays::read_only(arrays::array(py, h, &[rows, n, n])?)?,
            )?;
        }
        Ok(Some(d))
    }

    /// Joint positions, (N, n_dof).
    #[getter]
    fn q<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, |t| &t.q)
    }

    /// Joint velocities, (N, n_dof).
    #[getter]
    fn qd<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, |t| &t.qd)
    }

    /// Joint accelerations, (N, n_dof).
    #[getter]
    fn qdd<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, |t| &t.qdd)
    }

    /// Joint torques, (N, n_dof).
    #[getter]
    fn tau<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, |t| &t.tau)
    }

    /// Writes the dataset as an `.npz` (`compress`: deflated, as np.savez_compressed). An
    /// existing file is replaced only with `force=True`, and never when it is the file this
    /// dataset was read from, a directory, a link, a device or a FIFO (`delan import`'s
    /// rules; the file is written whole or not at all).
    #[pyo3(signature = (path, compress=false, force=false))]
    fn save_npz(&self, path: PathBuf, compress: bool, force: bool) -> PyResult<()> {
        use delan_core::io::preflight::{lock_output_target, TargetKind};
        let source = PathBuf::from(&self.source);
        let inputs: Vec<&std::path::Path> = if source.is_file() {
            vec![source.as_path()]
        } else {
            Vec::new()
        };
        let _lock = lock_output_target(&path, force, TargetKind::File, &inputs).py()?;
        self.inner.save_npz(&path, compress).py()
    }

    /// Number of samples.
    fn __len__(&self) -> usize {
        self.inner.trajectories.iter().map(|t| t.len()).sum()
    }

    /// Pickling (and `copy.deepcopy`): every trajectory's label, values (float64 bytes,
    /// bit for bit) and ground truth with the source, restored by `delan._restore_dataset`
    /// through the same validation as any dataset.
    fn __reduce__<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyAny>,))> {
        let bytes = |v: &[f64]| -> Bound<'py, PyBytes> {
            let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            PyBytes::new(py, &b)
        };
        let trajectories = PyList::empty(py);
        for t in &self.inner.trajectories {
            let d = PyDict::new(py);
            d.set_item("label", &t.label)?;
            d.set_item("n_dof", t.n_dof)?;
            d.set_item("t", t.t.as_deref().map(bytes))?;
            for (key, v) in [("q", &t.q), ("qd", &t.qd), ("qdd", &t.qdd), ("tau", &t.tau)] {
                d.set_item(key, bytes(v))?;
            }
            if let Some(g) = &t.truth {
                let gt = PyDict::new(py);
                gt.set_item("m", bytes(&g.m))?;
                gt.set_item("c", bytes(&g.c))?;
                gt.set_item("g", bytes(&g.g))?;
                gt.set_item("h", g.h.as_deref().map(bytes))?;
                d.set_item("truth", gt)?;
            }
            trajectories.append(d)?;
        }
        let state = PyDict::new(py);
        state.set_item("format", STATE_FORMAT)?;
        state.set_item("version", STATE_VERSION)?;
        state.set_item("source", &self.source)?;
        state.set_item("trajectories", trajectories)?;
        let restore = py.import("delan")?.getattr("_restore_dataset")?;
        Ok((restore, (state.into_any(),)))
    }

    fn __repr__(&self) -> String {
        format!(
            "Dataset({} trajectories, {} samples, {} joints, from {})",
            self.inner.trajectories.len(),
            self.__len__(),
            self.inner.n_dof,
            self.source
        )
    }
}

/// The `format` of a pickled [`Dataset`]'s state.
const STATE_FORMAT: &str = "delan-dataset";
/// The state's layout version (this one writes and reads 1).
const STATE_VERSION: u32 = 1;

/// The float64 values of little-endian bytes; a length that is not a multiple of 8 is a
/// ValueError naming `what`.
fn f64s(what: &str, b: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    let b = b.cast::<PyBytes>()?.as_bytes();
    if b.len() % 8 != 0 {
        return Err(value_error(format!(
            "pickled dataset: '{what}' holds {} bytes, not whole float64 values",
            b.len()
        )));
    }
    Ok(b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect())
}

/// The dataset a pickle of [`Dataset`] holds (the state `Dataset.__reduce__` gave),
/// validated as every dataset is ([`TrajectoryDataset::new`]).
#[pyfunction]
pub fn _dataset_from_state(state: &Bound<'_, PyDict>) -> PyResult<Dataset> {
    fn get<'py>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<Bound<'py, PyAny>> {
        d.get_item(key)?
            .ok_or_else(|| value_error(format!("pickled dataset: no '{key}'")))
    }
    let format: String = get(state, "format")?.extract()?;
    let version: u32 = get(state, "version")?.extract()?;
    if format != STATE_FORMAT || version != STATE_VERSION {
        return Err(value_error(format!(
            "pickled dataset: format '{format}' version {version}, this build reads '{STATE_FORMAT}' version {STATE_VERSION}"
        )));
    }
    let source: String = get(state, "source")?.extract()?;
    let mut trajectories = Vec::new();
    for item in get(state, "trajectories")?.try_iter()? {
        let item = item?;
        let d = item.cast::<PyDict>()?;
        let label: String = get(d, "label")?.extract()?;
        let opt = |key: &str| -> PyResult<Option<Vec<f64>>> {
            match d.get_item(key)? {
                Some(v) if !v.is_none() => Ok(Some(f64s(key, &v)?)),
                _ => Ok(None),
            }
        };
        let truth = match d.get_item("truth")? {
            Some(g) if !g.is_none() => {
                let g = g.cast::<PyDict>()?;
                let h = match g.get_item("h")? {
                    Some(v) if !v.is_none() => Some(f64s("h", &v)?),
                    _ => None,
                };
                Some(GroundTruth {
                    m: f64s("m", &get(g, "m")?)?,
                    c: f64s("c", &get(g, "c")?)?,
                    g: f64s("g", &get(g, "g")?)?,
                    h,
                })
            }
            _ => None,
        };
        trajectories.push(Trajectory {
            n_dof: get(d, "n_dof")?.extract()?,
            t: opt("t")?,
            q: f64s("q", &get(d, "q")?)?,
            qd: f64s("qd", &get(d, "qd")?)?,
            qdd: f64s("qdd", &get(d, "qdd")?)?,
            tau: f64s("tau", &get(d, "tau")?)?,
            truth,
            label,
        });
    }
    Ok(Dataset {
        inner: TrajectoryDataset::new(trajectories).py()?,
        source,
    })
}
