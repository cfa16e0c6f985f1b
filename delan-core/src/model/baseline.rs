//! A fitted model of a registered kind behind the common interface, and the fitting of one
//! by name.
use super::dynamics::{Decomposition, InverseDynamics};
use crate::error::{Error, Result};
use crate::nn::params::Params;
use candle_core::{DType, Tensor};

/// A fitted model of a registered kind ([`crate::learners::kinds::Baseline`]) behind the common
/// interface: tau row by row through the kind's one-sample prediction, no decomposition,
/// no trainable candle parameters (it was fitted, not trained by gradient).
#[derive(Debug)]
pub struct BaselineModel {
    pub(super) inner: std::sync::Mutex<Box<dyn crate::learners::kinds::Baseline>>,
    pub(super) kind: String,
    pub(super) n_dof: usize,
    pub(super) params: Params,
}

impl BaselineModel {
    /// Wraps a fitted model.
    pub fn new(model: Box<dyn crate::learners::kinds::Baseline>) -> Result<Self> {
        Ok(Self {
            kind: model.kind().to_string(),
            n_dof: model.n_dof(),
            inner: std::sync::Mutex::new(model),
            params: Params::new(DType::F64)?,
        })
    }

    /// The kind's name.
    pub fn kind(&self) -> &str {
        &self.kind
    }

    /// A copy of the fitted model.
    pub fn fitted(&self) -> Box<dyn crate::learners::kinds::Baseline> {
        self.lock().boxed_clone()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Box<dyn crate::learners::kinds::Baseline>> {
        // A panic inside a prediction leaves no partial state worth refusing.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The kind's settings as fitted.
    pub fn config(&self) -> serde_json::Value {
        self.lock().config()
    }

    /// Everything prediction needs, as bytes.
    pub fn state(&self) -> Result<Vec<u8>> {
        self.lock().state()
    }

    /// Facts about the fitted model (support vectors, receptive fields, ...).
    pub fn report(&self) -> serde_json::Value {
        self.lock().report()
    }
}

impl InverseDynamics for BaselineModel {
    fn n_dof(&self) -> usize {
        self.n_dof
    }

    /// tau_s = f(q_s, qd_s, qdd_s) for every row s, in the inputs' dtype.
    fn inverse(&self, q: &Tensor, qd: &Tensor, qdd: &Tensor) -> Result<Tensor> {
        let n = self.n_dof;
        let host = |t: &Tensor| -> Result<Vec<f64>> {
            Ok(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?)
        };
        let (vq, vqd, vqdd) = (host(q)?, host(qd)?, host(qdd)?);
        let rows = vq.len() / n.max(1);
        if vq.len() != rows * n || vqd.len() != vq.len() || vqdd.len() != vq.len() {
            return Err(Error::Length {
                name: "q, qd, qdd",
                expected: rows * n,
                got: vqd.len().min(vqdd.len()),
            });
        }
        let mut out = vec![0.0; rows * n];
        let mut x = vec![0.0; 3 * n];
        let mut m = self.lock();
        for s in 0..rows {
            let r = s * n..(s + 1) * n;
            x[..n].copy_from_slice(&vq[r.clone()]);
            x[n..2 * n].copy_from_slice(&vqd[r.clone()]);
            x[2 * n..].copy_from_slice(&vqdd[r.clone()]);
            m.predict(&x, &mut out[r]);
        }
        Ok(Tensor::from_vec(out, (rows, n), q.device())?.to_dtype(q.dtype())?)
    }

    fn decompose(&self, _q: &Tensor, _qd: &Tensor, _qdd: &Tensor) -> Result<Decomposition> {
        Err(Error::NoDecomposition {
            kind: self.kind.clone(),
            what: "torque decomposition (inertial, Coriolis, gravity)",
        })
    }

    fn has_decomposition(&self) -> bool {
        false
    }

    fn params(&self) -> &Params {
        &self.params
    }
}
