//! `delan.sim.Robot`: rigid-body dynamics of a bundled robot or a URDF (delan-sim, checked
//! against Pinocchio): M(q) qdd + c(q, qd) + g(q) = tau.
use crate::arrays::{like_rows, rows, same_rows, Rows};
use crate::errors::value_error;
use delan_sim::{Data, Model, UrdfOptions};
use pyo3::prelude::*;
use std::path::PathBuf;

/// A robot's rigid-body model with its workspace; each method takes one sample as (n,)
/// arrays or a batch as (N, n) arrays.
#[pyclass(module = "delan.sim")]
pub struct Robot {
    model: Model,
    data: Data,
}

impl Robot {
    fn new(model: Model) -> Robot {
        let data = Data::new(&model);
        Robot { model, data }
    }

    fn inputs(&self, py: Python<'_>, named: &[(&str, &Bound<'_, PyAny>)]) -> PyResult<Vec<Rows>> {
        let n = self.model.nv();
        let rs = named
            .iter()
            .map(|(name, a)| rows(py, a, name, n))
            .collect::<PyResult<Vec<_>>>()?;
        let pairs: Vec<(&str, &Rows)> = named.iter().map(|(n, _)| *n).zip(rs.iter()).collect();
        same_rows(&pairs)?;
        Ok(rs)
    }

    /// `f` on every sample; its outputs (`cols` values each) concatenated.
    fn each<'py>(
        &mut self,
        py: Python<'py>,
        named: &[(&str, &Bound<'py, PyAny>)],
        cols: &[usize],
        f: impl Fn(&Model, &mut Data, &[&[f64]], &mut Vec<f64>),
    ) -> PyResult<Bound<'py, PyAny>> {
        let r = self.inputs(py, named)?;
        let n = self.model.nv();
        let mut out = Vec::with_capacity(r[0].rows * cols.iter().product::<usize>());
        for s in 0..r[0].rows {
            let args: Vec<&[f64]> = r.iter().map(|x| &x.data[s * n..(s + 1) * n]).collect();
            f(&self.model, &mut self.data, &args, &mut out);
        }
        like_rows(py, out, &r[0], cols)
    }
}

#[pymethods]
impl Robot {
    /// A robot of the shipped catalog: two-link, two-link-g3, wam7, panda (as
    /// `delan online --robot`).
    #[staticmethod]
    fn by_name(name: &str) -> PyResult<Robot> {
        let robot = crate::catalog()
            .robot(name)
            .map_err(|e| value_error(e.to_string()))?;
        Ok(Robot::new(
            robot.model().map_err(|e| value_error(e.to_string()))?,
        ))
    }

    /// A robot from a URDF file: fixed base at its root link (or `base_link`), `lock`ed
    /// joints merged into their parents, gravity `gravity` (x, y, z) in m/s^2 in the base
    /// frame (default (0, 0, -9.81): a URDF states none).
    #[staticmethod]
    #[pyo3(signature = (path, base_link=None, lock=Vec::new(), gravity=None))]
    fn from_urdf(
        path: PathBuf,
        base_link: Option<String>,
        lock: Vec<String>,
        gravity: Option<[f64; 3]>,
    ) -> PyResult<Robot> {
        let mut opts = UrdfOptions::new();
        if let Some(g) = gravity {
            if !g.iter().all(|x| x.is_finite()) {
                return Err(value_error(format!("gravity {g:?} is not finite")));
            }
            opts = opts.gravity(delan_sim::spatial::Vec3::new(g[0], g[1], g[2]));
        }
        if let Some(b) = base_link {
            opts = opts.base_link(b);
        }
        for j in lock {
            opts = opts.lock(j);
        }
        let model = delan_sim::model_from_file(&path, &opts).map_err(|e| {
            crate::errors::from_anyhow(
                anyhow::Error::from(e).context(format!("loading {}", path.display())),
            )
        })?;
        Ok(Robot::new(model))
    }

    /// Inverse dynamics tau = M(q) qdd + c(q, qd) + g(q) (RNEA).
    fn rnea<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        qdd: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.model.nv();
        self.each(
            py,
            &[("q", q), ("qd", qd), ("qdd", qdd)],
            &[n],
            |m, d, a, out| {
                out.extend_from_slice(delan_sim::rnea(m, d, a[0], a[1], a[2]).as_slice())
            },
        )
    }

    /// The joint-space mass matrix M(q) (CRBA), (n, n) per sample.
    fn crba<'py>(&mut self, py: Python<'py>, q: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let n = self.model.nv();
        self.each(py, &[("q", q)], &[n, n], |m, d, a, out| {
            let h = delan_sim::crba(m, d, a[0]);
            for r in 0..n {
                out.extend(h.row(r).iter().copied());
            }
        })
    }

    /// Forward dynamics qdd = M(q)^-1 (tau - c(q, qd) - g(q)) (ABA).
    fn aba<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        tau: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.model.nv();
        self.each(
            py,
            &[("q", q), ("qd", qd), ("tau", tau)],
            &[n],
            |m, d, a, out| out.extend_from_slice(delan_sim::aba(m, d, a[0], a[1], a[2]).as_slice()),
        )
    }

    /// The generalised gravity g(q).
    fn gravity<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.model.nv();
        self.each(py, &[("q", q)], &[n], |m, d, a, out| {
            out.extend_from_slice(delan_sim::gravity(m, d, a[0]).as_slice())
        })
    }

    /// The nonlinear effects c(q, qd) + g(q).
    fn nle<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.model.nv();
        self.each(py, &[("q", q), ("qd", qd)], &[n], |m, d, a, out| {
            out.extend_from_slice(delan_sim::nonlinear_effects(m, d, a[0], a[1]).as_slice())
        })
    }

    /// Degrees of freedom (moving joints).
    #[getter]
    fn n_dof(&self) -> usize {
        self.model.nv()
    }

    /// The moving joints' names, in coordinate order.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.model
            .joint_names()
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    /// The fixed base link.
    #[getter]
    fn base_link(&self) -> String {
        self.model.base_link().to_string()
    }

    /// Gravity in the base frame, m/s^2.
    #[getter]
    fn gravity_vector(&self) -> Vec<f64> {
        self.model.gravity().as_slice().to_vec()
    }

    fn __repr__(&self) -> String {
        format!("Robot({}, {} joints)", self.model.name(), self.model.nv())
    }
}
