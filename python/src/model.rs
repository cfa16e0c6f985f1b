//! `delan.Model` (a trained or loaded model, the CLI's checkpoint format both ways) and
//! `delan.Predictor` (its allocation-free real-time predictor for single samples).
use crate::arrays::{self, like_rows, rows, same_rows, Rows};
use crate::data::Dataset;
use crate::errors::{value_error, OrPy};
use candle_core::Tensor;
use delan_core::io::checkpoint::{self, Normalisation};
use delan_core::{InverseDynamics, Model as CoreModel};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use std::path::PathBuf;

/// Rows per candle call: the chunk `delan eval` predicts in, so batch results are the CLI's
/// to the last bit.
const CHUNK: usize = 2048;

/// A DeLaN, FF-NN or fitted baseline with what its checkpoint stores besides the weights.
#[pyclass(module = "delan", frozen)]
pub struct Model {
    pub inner: CoreModel,
    pub normalisation: Normalisation,
    pub meta: serde_json::Value,
    /// `delan train --json`'s object for a model trained here or loaded with a result.json.
    pub result: Option<serde_json::Value>,
}

impl Model {
    fn n(&self) -> usize {
        self.inner.n_dof()
    }

    /// A rollout's torques: (T, B, n) for `first` of B rows, (T, n) for one state; the
    /// values and the shape of the rollout's outputs, (T + 1, B, n) or (T + 1, n).
    fn torque_sequence(
        &self,
        py: Python<'_>,
        tau: &Bound<'_, PyAny>,
        first: &Rows,
    ) -> PyResult<(Vec<f64>, Vec<usize>)> {
        let n = self.n();
        let t = arrays::f64_array(py, tau)?;
        let shape = t.shape().to_vec();
        let b = first.rows;
        let steps = match (first.single, shape.as_slice()) {
            (true, [s, m]) if *m == n => *s,
            (false, [s, bb, m]) if *m == n && *bb == b => *s,
            _ => {
                return Err(value_error(format!(
                    "'tau' must have shape (T, {b}, {n}) for q0 of {b} rows, or (T, {n}) for one state; got {shape:?}",
                )))
            }
        };
        let data = t
            .readonly()
            .as_slice()
            .map_err(|e| value_error(e.to_string()))?
            .to_vec();
        arrays::check_finite("tau", &data)?;
        let out = if first.single {
            vec![steps + 1, n]
        } else {
            vec![steps + 1, b, n]
        };
        Ok((data, out))
    }

    /// The predictor of a model of H(q, p), or a ValueError saying the model has none.
    fn canonical_predictor(&self) -> PyResult<delan_core::predictor::Predictor<f64>> {
        let p = delan_core::predictor::Predictor::<f64>::new(&self.inner).py()?;
        if !p.is_canonical() {
            return Err(value_error(format!(
                "{} has no Hamiltonian H(q, p): momentum, velocity and rollout_canonical need \
                 a DeLaN with the hamiltonian or blackbox-hamiltonian prior",
                self.inner.describe()
            )));
        }
        Ok(p)
    }

    /// `f(predictor, a_row, b_row, out_row)` on every row of two (N, n) inputs.
    fn per_row<'py>(
        &self,
        py: Python<'py>,
        a: (&str, &Bound<'py, PyAny>),
        b: (&str, &Bound<'py, PyAny>),
        f: impl Fn(
                &mut delan_core::predictor::Predictor<f64>,
                &[f64],
                &[f64],
                &mut [f64],
            ) -> delan_core::Result<()>
            + Sync,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.n();
        let r = self.inputs(py, &[a, b])?;
        let mut pred = self.canonical_predictor()?;
        let mut out = vec![0.0; r[0].rows * n];
        py.detach(|| -> delan_core::Result<()> {
            for (i, o) in out.chunks_exact_mut(n).enumerate() {
                let s = i * n..(i + 1) * n;
                f(&mut pred, &r[0].data[s.clone()], &r[1].data[s], o)?;
            }
            Ok(())
        })
        .py()?;
        like_rows(py, out, &r[0], &[n])
    }

    /// `f` on every chunk of the inputs (rows of n values), its outputs concatenated per
    /// output; the GIL is released meanwhile.
    fn chunked(
        &self,
        py: Python<'_>,
        inputs: &[&Rows],
        f: &(dyn Fn(&[Tensor]) -> delan_core::Result<Vec<Tensor>> + Sync),
    ) -> PyResult<Vec<Vec<f64>>> {
        let n = self.n();
        let dtype = self.inner.params().dtype();
        let device = self.inner.params().device().clone();
        let rows = inputs[0].rows;
        if rows == 0 {
            // Zero rows in, zero rows out: one evaluation at a single zero state tells how
            // many outputs `f` gives (a prior's named parts), each then empty.
            let zero = Tensor::zeros((1, n), dtype, &device).py()?;
            let outs = f(&vec![zero; inputs.len()]).py()?;
            return Ok(vec![Vec::new(); outs.len()]);
        }
        py.detach(|| -> delan_core::Result<Vec<Vec<f64>>> {
            let mut out: Vec<Vec<f64>> = Vec::new();
            let mut a = 0;
            while a < rows {
                let b = (a + CHUNK).min(rows);
                let ts = inputs
                    .iter()
                    .map(|r| {
                        Tensor::from_slice(&r.data[a * n..b * n], (b - a, n), &device)?
                            .to_dtype(dtype)
                    })
                    .collect::<candle_core::Result<Vec<_>>>()?;
                let outs = f(&ts)?;
                out.resize_with(outs.len(), Vec::new);
                for (o, t) in out.iter_mut().zip(outs) {
                    let v: Vec<f64> = t
                        .to_dtype(candle_core::DType::F64)?
                        .flatten_all()?
                        .to_vec1()?;
                    o.extend(v);
                }
                a = b;
            }
            Ok(out)
        })
        .py()
    }

    fn delan(&self, what: &str) -> PyResult<&delan_core::Delan> {
        self.inner.as_delan().ok_or_else(|| {
            value_error(format!(
                "model '{}' has no {what}: only a DeLaN has one",
                self.inner.config().label()
            ))
        })
    }

    /// Ok for a DeLaN; for any other kind the ValueError that it has no decomposition.
    ///
    /// Only a DeLaN's parts are its own structure (H qdd, c, g, tau_nc summing to its
    /// torque). delan-core's FF-NN answers `decompose` with the public code's three
    /// evaluations (g = f(q, 0, 0), ...), which are not a decomposition of a network that is
    /// neither affine in qdd nor quadratic in qd: their sum missed its torque by up to 0.105
    /// on the character data (issue 31). The core keeps that answer, which `delan eval` and
    /// the benchmark report for the FF-NN; Python refuses it, as the core does for the
    /// baseline kinds.
    fn require_decomposition(&self) -> PyResult<()> {
        if self.inner.as_delan().is_some() {
            return Ok(());
        }
        Err(value_error(format!(
            "model kind '{}' has no torque decomposition (inertial, Coriolis, gravity): it \
             predicts the torque only; only a DeLaN (model=\"delan\") has one",
            self.inner.config().kind()
        )))
    }

    /// The inputs as rows of n_dof values with equal row counts.
    fn inputs(&self, py: Python<'_>, named: &[(&str, &Bound<'_, PyAny>)]) -> PyResult<Vec<Rows>> {
        let n = self.n();
        let rs = named
            .iter()
            .map(|(name, a)| rows(py, a, name, n))
            .collect::<PyResult<Vec<_>>>()?;
        let pairs: Vec<(&str, &Rows)> = named.iter().map(|(n, _)| *n).zip(rs.iter()).collect();
        same_rows(&pairs)?;
        // An f32 model would see values beyond f32's range as infinities and answer
        // finite-looking nonsense from them.
        if self.inner.params().dtype() == candle_core::DType::F32 {
            for (name, r) in &pairs {
                if let Some(i) = r.data.iter().position(|x| x.abs() > f32::MAX as f64) {
                    return Err(value_error(format!(
                        "input '{name}' holds {:e} at index {i}, beyond the f32 model's range \
                         (|x| <= {:e})",
                        r.data[i],
                        f32::MAX
                    )));
                }
            }
        }
        Ok(rs)
    }
}

#[pymethods]
impl Model {
    /// Inverse dynamics tau = f^-1(q, qd, qdd): (N, n_dof) arrays in, (N, n_dof) out (or one
    /// sample as (n_dof,) arrays).
    fn inverse<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        qdd: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let r = self.inputs(py, &[("q", q), ("qd", qd), ("qdd", qdd)])?;
        let m = &self.inner;
        let mut out = self.chunked(py, &[&r[0], &r[1], &r[2]], &|t| {
            Ok(vec![m.inverse(&t[0], &t[1], &t[2])?])
        })?;
        like_rows(py, out.remove(0), &r[0], &[self.n()])
    }

    /// The torque's decomposition tau = H(q) qdd + c(q, qd) + g(q) + tau_nc of a DeLaN: a
    /// dict of (N, n_dof) arrays `torque`, `inertial`, `coriolis`, `gravity`, and where the
    /// prior has a non-conservative term, `non_conservative` (their sum) and each named part
    /// (`friction`, ...). Any other kind (the FF-NN, GPR, SVR, LWPR, ...) has no
    /// decomposition: ValueError naming the kind.
    fn decompose<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        qdd: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        self.require_decomposition()?;
        let r = self.inputs(py, &[("q", q), ("qd", qd), ("qdd", qdd)])?;
        let m = &self.inner;
        // The part names come from the prior's decomposition (the same in every chunk).
        let names = std::sync::Mutex::new(Vec::<&'static str>::new());
        let out = self.chunked(py, &[&r[0], &r[1], &r[2]], &|t| {
            let d = m.decompose(&t[0], &t[1], &t[2])?;
            let mut v = vec![d.torque, d.inertial, d.coriolis, d.gravity];
            let mut ns = names.lock().expect("not poisoned");
            ns.clear();
            for (name, part) in d.non_conservative {
                ns.push(name);
                v.push(part);
            }
            Ok(v)
        })?;
        let names = names.into_inner().expect("not poisoned");
        let dict = PyDict::new(py);
        let n = self.n();
        let mut it = out.into_iter();
        for key in ["torque", "inertial", "coriolis", "gravity"] {
            dict.set_item(
                key,
                like_rows(py, it.next().expect("four parts"), &r[0], &[n])?,
            )?;
        }
        let parts: Vec<Vec<f64>> = it.collect();
        if !parts.is_empty() {
            let mut sum = vec![0.0; parts[0].len()];
            for p in &parts {
                for (s, x) in sum.iter_mut().zip(p) {
                    *s += x;
                }
            }
            dict.set_item("non_conservative", like_rows(py, sum, &r[0], &[n])?)?;
            for (name, p) in names.iter().zip(parts) {
                dict.set_item(*name, like_rows(py, p, &r[0], &[n])?)?;
            }
        }
        Ok(dict)
    }

    /// Forward dynamics qdd = H(q)^-1 (tau - c(q, qd) - g(q) - tau_nc) (a DeLaN whose torque
    /// is affine in qdd).
    fn forward<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        tau: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let d = self.delan("forward dynamics")?;
        let r = self.inputs(py, &[("q", q), ("qd", qd), ("tau", tau)])?;
        let mut out = self.chunked(py, &[&r[0], &r[1], &r[2]], &|t| {
            Ok(vec![d.forward(&t[0], &t[1], &t[2])?])
        })?;
        like_rows(py, out.remove(0), &r[0], &[self.n()])
    }

    /// A rollout of the forward dynamics from q0, qd0 under the torques tau, tau[k] held
    /// over step k of length dt, with `integrator` "euler", "symplectic-euler" or "rk4":
    /// q0, qd0 (B, n_dof) with tau (T, B, n_dof), or one state (n_dof,) with tau
    /// (T, n_dof). Returns (q, qd), each (T + 1, B, n_dof) (or (T + 1, n_dof)), the initial
    /// state first. A rollout whose state stops being finite raises ValueError naming the
    /// step.
    #[pyo3(signature = (q0, qd0, tau, dt, integrator="rk4"))]
    fn rollout<'py>(
        &self,
        py: Python<'py>,
        q0: &Bound<'py, PyAny>,
        qd0: &Bound<'py, PyAny>,
        tau: &Bound<'py, PyAny>,
        dt: f64,
        integrator: &str,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        use delan_core::rollout::{rollout, Integrator, ModelStep};
        let integ = integrator.parse::<Integrator>().py()?;
        let r = self.inputs(py, &[("q0", q0), ("qd0", qd0)])?;
        let (data, shape) = self.torque_sequence(py, tau, &r[0])?;
        let model = &self.inner;
        let out = py
            .detach(|| -> delan_core::Result<_> {
                let mut step = ModelStep::new(model)?;
                rollout(&mut step, integ, dt, &r[0].data, &r[1].data, &data)
            })
            .py()?;
        Ok((
            arrays::array(py, out.q, &shape)?,
            arrays::array(py, out.qd, &shape)?,
        ))
    }

    /// A rollout of Hamilton's equations q' = dH/dp, p' = tau - dH/dq on the canonical
    /// state (q, p), for a model of H(q, p) (the hamiltonian and blackbox-hamiltonian
    /// priors), through the real-time predictor; shapes and integrators as `rollout`, with
    /// p0 for qd0 (`momentum(q, qd)` gives it from a measured state). Returns (q, p).
    /// ValueError for a model without H(q, p).
    #[pyo3(signature = (q0, p0, tau, dt, integrator="rk4"))]
    fn rollout_canonical<'py>(
        &self,
        py: Python<'py>,
        q0: &Bound<'py, PyAny>,
        p0: &Bound<'py, PyAny>,
        tau: &Bound<'py, PyAny>,
        dt: f64,
        integrator: &str,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        use delan_core::rollout::{rollout_canonical, Integrator};
        let integ = integrator.parse::<Integrator>().py()?;
        let r = self.inputs(py, &[("q0", q0), ("p0", p0)])?;
        let (data, shape) = self.torque_sequence(py, tau, &r[0])?;
        let mut pred = self.canonical_predictor()?;
        let out = py
            .detach(|| rollout_canonical(&mut pred, integ, dt, &r[0].data, &r[1].data, &data))
            .py()?;
        Ok((
            arrays::array(py, out.q, &shape)?,
            arrays::array(py, out.p, &shape)?,
        ))
    }

    /// The momentum p = dL/dqd (q, qd), (N, n_dof), of a model of H(q, p), as its (q, qd)
    /// predictions define it (the structured prior's M(q) qd, the black-box one's
    /// solution of dH/dp(q, p) = qd).
    fn momentum<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        self.per_row(py, ("q", q), ("qd", qd), |p, a, b, out| {
            p.momentum(a, b, out)
        })
    }

    /// The velocity qd = dH/dp (q, p), (N, n_dof), of a model of H(q, p): the inverse of
    /// `momentum`.
    fn velocity<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        p: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        self.per_row(py, ("q", q), ("p", p), |pr, a, b, out| {
            pr.velocity(a, b, out)
        })
    }

    /// The mass matrix H(q), (N, n_dof, n_dof) (a DeLaN).
    fn mass_matrix<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let d = self.delan("mass matrix")?;
        let r = self.inputs(py, &[("q", q)])?;
        let n = self.n();
        let mut out = self.chunked(py, &[&r[0]], &|t| Ok(vec![d.mass_matrix(&t[0])?]))?;
        like_rows(py, out.remove(0), &r[0], &[n, n])
    }

    /// Energies of a DeLaN: `kinetic` T = 1/2 qd^T H(q) qd, and where the prior has a
    /// potential, `potential` V(q) and `total` T + V; each (N,).
    fn energy<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let d = self.delan("energy")?;
        let r = self.inputs(py, &[("q", q), ("qd", qd)])?;
        let out = self.chunked(py, &[&r[0], &r[1]], &|t| {
            let mut v = vec![d.kinetic_energy(&t[0], &t[1])?];
            v.extend(d.potential_energy(&t[0])?);
            Ok(v)
        })?;
        let dict = PyDict::new(py);
        let mut it = out.into_iter();
        let kinetic = it.next().unwrap_or_default();
        if let Some(potential) = it.next() {
            let total: Vec<f64> = kinetic.iter().zip(&potential).map(|(a, b)| a + b).collect();
            dict.set_item("potential", like_rows(py, potential, &r[0], &[])?)?;
            dict.set_item("total", like_rows(py, total, &r[0], &[])?)?;
        }
        dict.set_item("kinetic", like_rows(py, kinetic, &r[0], &[])?)?;
        Ok(dict)
    }

    /// The metrics of every trajectory of `dataset`: the dict of `delan eval --json`'s
    /// `test`. `torque_mse` is the mean over samples of the squared error *summed over
    /// joints* (n_dof times sklearn's `mean_squared_error` of the torques, as in the public
    /// DeLaN code); `torque_mse_per_joint[j]` is joint j's mean squared error (their sum is
    /// `torque_mse`); `power_mse` is the error of qd^T tau. `inertial_mse`, `coriolis_mse`
    /// and `gravity_mse` (also summed over joints) are None without ground truth in the
    /// data and for every kind without a decomposition (the FF-NN and the baseline kinds;
    /// `delan eval` reports the FF-NN's three-evaluation parts, see `decompose`).
    fn evaluate<'py>(&self, py: Python<'py>, dataset: &Dataset) -> PyResult<Bound<'py, PyAny>> {
        let samples = dataset.samples()?;
        let model = &self.inner;
        let m = py
            .detach(|| {
                if model.as_delan().is_some() {
                    delan_core::train::metrics::evaluate(model, &samples)
                } else {
                    delan_core::train::metrics::evaluate(&TorqueOnly(model), &samples)
                }
            })
            .py()?;
        crate::to_py(
            py,
            &serde_json::to_value(&m).map_err(|e| value_error(e.to_string()))?,
        )
    }

    /// Writes the model as `delan train --out` does (config.json, the weights, result.json
    /// when it was trained or loaded with one); an existing checkpoint is replaced only with
    /// `force`, and the directory is locked while written.
    #[pyo3(signature = (path, force=false))]
    fn save(&self, path: PathBuf, force: bool) -> PyResult<()> {
        let _lock = delan_core::io::preflight::lock_output_target(
            &path,
            force,
            delan_core::io::preflight::TargetKind::Dir(&checkpoint::FILES),
            &[],
        )
        .py()?;
        let mut extra = Vec::new();
        if let Some(r) = &self.result {
            let mut r = r.clone();
            r["checkpoint"] = serde_json::json!(path);
            extra.push((
                "result.json",
                serde_json::to_vec_pretty(&r).map_err(|e| value_error(e.to_string()))?,
            ));
        }
        checkpoint::save_with(
            &path,
            &self.inner,
            self.normalisation.clone(),
            self.meta.clone(),
            &extra,
        )
        .py()?;
        Ok(())
    }

    /// The real-time predictor of this model (f64, allocation-free per call): single
    /// samples as 1-D arrays.
    fn predictor(&self) -> PyResult<Predictor> {
        Ok(Predictor {
            inner: delan_core::predictor::Predictor::<f64>::new(&self.inner).py()?,
            tau: vec![0.0; self.n()],
            input: vec![0.0; 3 * self.n()],
        })
    }

    /// Degrees of freedom.
    #[getter]
    fn n_dof(&self) -> usize {
        self.n()
    }

    /// `delan`, `ffnn` or the baseline kind.
    #[getter]
    fn kind(&self) -> String {
        self.inner.config().kind().to_string()
    }

    /// `f32` or `f64`.
    #[getter]
    fn dtype(&self) -> &'static str {
        if self.inner.params().dtype() == candle_core::DType::F64 {
            "f64"
        } else {
            "f32"
        }
    }

    /// The model configuration as stored in config.json (`model`).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::to_py(
            py,
            &serde_json::to_value(self.inner.config()).map_err(|e| value_error(e.to_string()))?,
        )
    }

    /// `delan train --json`'s object for this model (None when loaded without result.json).
    #[getter]
    fn result<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.result
            .as_ref()
            .map(|r| crate::to_py(py, r))
            .transpose()
    }

    /// Pickling (and `copy.deepcopy`): the model as its checkpoint's files in memory
    /// (config.json with its hashes, the weights or a baseline's state, result.json when
    /// there is a result), restored by `delan._restore_model` through the checkpoint loader,
    /// which checks them as it checks a directory. Weights are stored bit for bit, so the
    /// restored model's predictions equal this one's exactly.
    fn __reduce__<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let files = PyDict::new(py);
        for (name, bytes) in
            checkpoint::encode(&self.inner, self.normalisation.clone(), self.meta.clone()).py()?
        {
            files.set_item(name, PyBytes::new(py, &bytes))?;
        }
        if let Some(r) = &self.result {
            let bytes = serde_json::to_vec_pretty(r).map_err(|e| value_error(e.to_string()))?;
            files.set_item(RESULT_FILE, PyBytes::new(py, &bytes))?;
        }
        let restore = py.import("delan")?.getattr("_restore_model")?;
        Ok((restore, (files,)))
    }

    fn __repr__(&self) -> String {
        format!(
            "Model({}, {} joints, {})",
            self.inner.config().label(),
            self.n(),
            self.dtype()
        )
    }
}

/// A checkpoint's training report beside its config.json and weights.
const RESULT_FILE: &str = "result.json";

/// Loads a checkpoint directory written by `delan train` (or `Model.save`).
#[pyfunction]
pub fn load(path: PathBuf) -> PyResult<Model> {
    let ck = checkpoint::load(&path, crate::registry()).py()?;
    let result_file = path.join(RESULT_FILE);
    let result = match std::fs::read(&result_file) {
        Ok(bytes) => Some(
            serde_json::from_slice(&bytes)
                .map_err(|e| value_error(format!("{}: {e}", result_file.display())))?,
        ),
        Err(_) => None,
    };
    Ok(Model {
        inner: ck.model,
        normalisation: ck.config.normalisation,
        meta: ck.config.meta,
        result,
    })
}

/// The model a pickle of [`Model`] holds: `files` maps checkpoint file names to their bytes
/// (what `Model.__reduce__` gave). They are written to a fresh private directory under the
/// system's temporary directory, loaded by [`load`] (so the hashes and every tensor are
/// checked as for a checkpoint on disk) and removed. Names other than a checkpoint's files
/// are refused, so a crafted pickle cannot write elsewhere through them.
#[pyfunction]
pub fn _model_from_files(files: &Bound<'_, PyDict>) -> PyResult<Model> {
    let dir = ScratchDir::new()?;
    for (name, bytes) in files.iter() {
        let name: String = name.extract()?;
        if !checkpoint::FILES.contains(&name.as_str()) {
            return Err(value_error(format!(
                "a pickled model holds the files of a checkpoint ({}), not '{name}'",
                checkpoint::FILES.join(", ")
            )));
        }
        let bytes = bytes.cast_into::<PyBytes>()?;
        let path = dir.0.join(&name);
        std::fs::write(&path, bytes.as_bytes()).map_err(|e| {
            crate::errors::from_anyhow(
                anyhow::Error::from(e).context(format!("writing {}", path.display())),
            )
        })?;
    }
    load(dir.0.clone())
}

/// A directory of its own under the system's temporary directory, removed with everything
/// in it when dropped (also when a load from it failed).
struct ScratchDir(PathBuf);

impl ScratchDir {
    fn new() -> PyResult<ScratchDir> {
        use std::sync::atomic::{AtomicU64, Ordering};
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let base = std::env::temp_dir();
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let mut last = None;
        // Creating fails on an existing path, so the directory is new and ours; a name
        // taken by someone else is skipped.
        for _ in 0..16 {
            let name = format!(
                "delan-unpickle-{}-{nanos}-{}",
                std::process::id(),
                NEXT.fetch_add(1, Ordering::Relaxed)
            );
            let path = base.join(name);
            let mut builder = std::fs::DirBuilder::new();
            // Private to this user: the weights are the user's.
            #[cfg(unix)]
            std::os::unix::fs::DirBuilderExt::mode(&mut builder, 0o700);
            match builder.create(&path) {
                Ok(()) => return Ok(ScratchDir(path)),
                Err(e) => last = Some((path, e)),
            }
        }
        let (path, e) = last.expect("at least one attempt");
        Err(crate::errors::from_anyhow(
            anyhow::Error::from(e).context(format!("creating {}", path.display())),
        ))
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A model seen as one without a decomposition, for [`Model::evaluate`] of every kind but
/// a DeLaN: the core's metrics then report `inertial_mse`, `coriolis_mse` and
/// `gravity_mse` as absent (as they do for a baseline kind) and evaluate the torque alone.
struct TorqueOnly<'a>(&'a CoreModel);

impl InverseDynamics for TorqueOnly<'_> {
    fn n_dof(&self) -> usize {
        self.0.n_dof()
    }

    fn inverse(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> delan_core::Result<Tensor> {
        self.0.inverse(q, qd, qdd)
    }

    fn params(&self) -> &delan_core::nn::params::Params {
        self.0.params()
    }

    fn has_decomposition(&self) -> bool {
        false
    }

    fn has_inverse(&self) -> bool {
        self.0.has_inverse()
    }

    fn describe(&self) -> String {
        self.0.describe()
    }
}

/// The real-time predictor: inverse dynamics of one sample, f64, no allocation in Rust.
#[pyclass(module = "delan")]
pub struct Predictor {
    inner: delan_core::predictor::Predictor<f64>,
    tau: Vec<f64>,
    /// q, qd and qdd of the call, copied in.
    input: Vec<f64>,
}

/// Copies the float64 values of `obj` into `buf`, refusing another length with the core's
/// message. No numpy borrow is registered: registering and releasing one per array cost
/// about as much as a 2-dof prediction. The GIL is held for the whole call and no Rust
/// reference into the array outlives the copy, so no Python code and no Rust borrow can
/// write the array while it is read. What neither this nor a registered borrow excludes is
/// native code that writes the array with the GIL released (a numpy ufunc on another
/// thread with `out=` this array): numpy's borrow tracking does not see it either.
fn copy_values(
    py: Python<'_>,
    obj: &Bound<'_, PyAny>,
    name: &str,
    buf: &mut [f64],
) -> PyResult<()> {
    let a = slice_of(py, obj)?;
    // SAFETY: see above; `f64_array` returned a C-contiguous float64 array.
    let s = unsafe { a.as_slice() }.map_err(|e| value_error(e.to_string()))?;
    if s.len() != buf.len() {
        return Err(value_error(format!(
            "input '{name}': expected length {}, got {}",
            buf.len(),
            s.len()
        )));
    }
    buf.copy_from_slice(s);
    Ok(())
}

/// A 1-D float64 array's values (fast path: a contiguous float64 array, no copy).
fn slice_of<'py>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, numpy::PyArrayDyn<f64>>> {
    arrays::f64_array(py, obj)
}

/// `out` as the 1-D float64 array it must be, or a TypeError saying what it is instead
/// (PyO3's own extraction error names only Rust types).
fn out_array<'py>(o: &Bound<'py, PyAny>, n: usize) -> PyResult<Bound<'py, PyArray1<f64>>> {
    if let Ok(a) = o.cast::<PyArray1<f64>>() {
        return Ok(a.clone());
    }
    let what = match (o.getattr("dtype"), o.getattr("shape")) {
        (Ok(d), Ok(s)) => format!("an array of dtype {d} and shape {s}"),
        _ => format!("a {}", o.get_type().name()?),
    };
    Err(pyo3::exceptions::PyTypeError::new_err(format!(
        "'out' must be a writeable float64 array of shape ({n},), got {what}"
    )))
}

#[pymethods]
impl Predictor {
    /// tau = f^-1(q, qd, qdd) for one sample of (n_dof,) arrays; into `out` (an (n_dof,)
    /// float64 array) when given, else a new array. ValueError on wrong lengths or
    /// non-finite values.
    #[pyo3(signature = (q, qd, qdd, out=None))]
    fn inverse<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        qdd: &Bound<'py, PyAny>,
        out: Option<Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.tau.len();
        let out = out.map(|o| out_array(&o, n)).transpose()?;
        let (q_in, rest) = self.input.split_at_mut(n);
        let (qd_in, qdd_in) = rest.split_at_mut(n);
        copy_values(py, q, "q", q_in)?;
        copy_values(py, qd, "qd", qd_in)?;
        copy_values(py, qdd, "qdd", qdd_in)?;
        match out {
            Some(o) => {
                // A read-only `out` (a read-only memmap, np.frombuffer of bytes) would be
                // written through its pointer: a segfault, or a silently changed immutable
                // object. numpy's WRITEABLE flag says which.
                if arrays::flags(&o) & numpy::npyffi::NPY_ARRAY_WRITEABLE == 0 {
                    return Err(value_error(
                        "'out' is read-only: pass a writeable float64 array of shape (n_dof,)",
                    ));
                }
                // A misaligned `out` (np.frombuffer(buf, offset=1)) cannot be written as a
                // `&mut [f64]` (undefined behaviour); it is refused like a read-only one.
                if !arrays::is_aligned(&o) {
                    return Err(value_error(
                        "'out' is not aligned for float64: pass an array numpy allocated (np.zeros(n_dof))",
                    ));
                }
                if !o.is_c_contiguous() {
                    return Err(value_error(
                        "'out' is not contiguous (a strided view): pass np.zeros(n_dof) or a contiguous slice",
                    ));
                }
                if o.len() != n {
                    return Err(value_error(format!(
                        "'out' has length {}, the model {n} joints",
                        o.len()
                    )));
                }
                // SAFETY: as in `copy_values`: the GIL is held and the inputs were copied
                // out, so writing `out` cannot race or alias a read (a non-contiguous `out`
                // is refused by as_slice_mut).
                let t = unsafe { o.as_slice_mut() }.map_err(|e| value_error(e.to_string()))?;
                self.inner.inverse(q_in, qd_in, qdd_in, t).py()?;
                Ok(o.into_any())
            }
            None => {
                self.inner
                    .inverse(q_in, qd_in, qdd_in, &mut self.tau)
                    .py()?;
                Ok(PyArray1::from_slice(py, &self.tau).into_any())
            }
        }
    }

    /// Degrees of freedom.
    #[getter]
    fn n_dof(&self) -> usize {
        self.inner.n_dof()
    }
}
