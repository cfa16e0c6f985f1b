//! Evaluation metrics, each as the public DeLaN code defines them: the squared error summed
//! over joints, averaged over samples.
use crate::dataset::Samples;
use crate::error::Result;
use crate::model::InverseDynamics;
use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};

/// Errors of a model on a set of samples. Decomposition errors are `None` without ground truth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub samples: usize,
    /// mean_s sum_j (tau_hat - tau)^2.
    pub torque_mse: f64,
    /// Per joint: mean_s (tau_hat_j - tau_j)^2.
    pub torque_mse_per_joint: Vec<f64>,
    /// mean_s sum_j (H qdd_hat - m)^2.
    pub inertial_mse: Option<f64>,
    /// mean_s sum_j (c_hat - c)^2.
    pub coriolis_mse: Option<f64>,
    /// mean_s sum_j (g_hat - g)^2.
    pub gravity_mse: Option<f64>,
    /// mean_s (qd^T tau_hat - qd^T tau)^2: the error of the predicted power dE/dt.
    pub power_mse: f64,
}

/// Predictions of a model for samples, (len, n_dof) row-major, f64.
#[derive(Clone, Debug)]
pub struct Predictions {
    pub torque: Vec<f64>,
    pub inertial: Vec<f64>,
    pub coriolis: Vec<f64>,
    pub gravity: Vec<f64>,
}

/// Runs the model's decomposition over `samples` in chunks, in the model's dtype.
pub fn predict(model: &dyn InverseDynamics, samples: &Samples) -> Result<Predictions> {
    let n = samples.n_dof;
    let dtype = model.params().dtype();
    let mut out = Predictions {
        torque: Vec::with_capacity(samples.q.len()),
        inertial: Vec::with_capacity(samples.q.len()),
        coriolis: Vec::with_capacity(samples.q.len()),
        gravity: Vec::with_capacity(samples.q.len()),
    };
    const CHUNK: usize = 2048;
    let len = samples.len();
    let tensor = |v: &[f64], a: usize, b: usize| -> Result<Tensor> {
        Ok(
            Tensor::from_slice(&v[a * n..b * n], (b - a, n), model.params().device())?
                .to_dtype(dtype)?,
        )
    };
    let host =
        |t: &Tensor| -> Result<Vec<f64>> { Ok(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?) };
    let mut a = 0;
    while a < len {
        let b = (a + CHUNK).min(len);
        let d = model.decompose(
            &tensor(&samples.q, a, b)?,
            &tensor(&samples.qd, a, b)?,
            &tensor(&samples.qdd, a, b)?,
        )?;
        out.torque.extend(host(&d.torque)?);
        out.inertial.extend(host(&d.inertial)?);
        out.coriolis.extend(host(&d.coriolis)?);
        out.gravity.extend(host(&d.gravity)?);
        a = b;
    }
    Ok(out)
}

/// mean over samples of the squared error summed over joints.
pub fn mse(pred: &[f64], truth: &[f64], n_dof: usize) -> f64 {
    let len = truth.len() / n_dof;
    let s: f64 = pred.iter().zip(truth).map(|(p, t)| (p - t).powi(2)).sum();
    s / len as f64
}

/// Metrics of predictions against samples.
pub fn metrics(pred: &Predictions, samples: &Samples) -> Metrics {
    let n = samples.n_dof;
    let len = samples.len();
    let per_joint = (0..n)
        .map(|j| {
            (0..len)
                .map(|s| (pred.torque[s * n + j] - samples.tau[s * n + j]).powi(2))
                .sum::<f64>()
                / len as f64
        })
        .collect();
    let power_mse = (0..len)
        .map(|s| {
            let r = s * n..(s + 1) * n;
            let qd = &samples.qd[r.clone()];
            let p_hat: f64 = qd
                .iter()
                .zip(&pred.torque[r.clone()])
                .map(|(a, b)| a * b)
                .sum();
            let p: f64 = qd.iter().zip(&samples.tau[r]).map(|(a, b)| a * b).sum();
            (p_hat - p).powi(2)
        })
        .sum::<f64>()
        / len as f64;
    let truth = samples.truth.as_ref();
    Metrics {
        samples: len,
        torque_mse: mse(&pred.torque, &samples.tau, n),
        torque_mse_per_joint: per_joint,
        inertial_mse: truth.map(|(m, _, _)| mse(&pred.inertial, m, n)),
        coriolis_mse: truth.map(|(_, c, _)| mse(&pred.coriolis, c, n)),
        gravity_mse: truth.map(|(_, _, g)| mse(&pred.gravity, g, n)),
        power_mse,
    }
}

/// [`predict`] then [`metrics`].
pub fn evaluate(model: &dyn InverseDynamics, samples: &Samples) -> Result<Metrics> {
    Ok(metrics(&predict(model, samples)?, samples))
}
