//! Evaluation metrics, each as the public DeLaN code defines them: the squared error summed
//! over joints, averaged over samples.
use crate::dataset::Samples;
use crate::error::{Error, Result};
use crate::model::InverseDynamics;
use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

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
    /// The non-conservative term, for a model that has one (absent, not zero, otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub non_conservative: Option<NonConservativeMetrics>,
    /// min over samples of the smallest eigenvalue of the mass matrix, for a model whose
    /// mass matrix is not positive definite by construction (a black-box Lagrangian).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_matrix_min_eigenvalue: Option<f64>,
}

/// The size and error of a model's non-conservative term tau_nc.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NonConservativeMetrics {
    /// mean_s sum_j tau_nc_hat^2.
    pub mean_square: f64,
    /// mean_s sum_j (tau_nc_hat - (tau - m - c - g))^2, where the data has the rigid-body
    /// ground truth m, c, g (the truth of tau_nc is what the rigid-body terms leave).
    pub mse: Option<f64>,
    /// Per named part (friction, offset, residual): mean_s sum_j part^2.
    pub parts: BTreeMap<String, f64>,
}

/// Predictions of a model for samples, (len, n_dof) row-major, f64.
#[derive(Clone, Debug)]
pub struct Predictions {
    pub torque: Vec<f64>,
    /// False for a model without a decomposition: `inertial`, `coriolis` and `gravity` are
    /// then empty and their errors absent.
    pub decomposed: bool,
    pub inertial: Vec<f64>,
    pub coriolis: Vec<f64>,
    pub gravity: Vec<f64>,
    /// The non-conservative parts by name; empty for a conservative model.
    pub non_conservative: Vec<(&'static str, Vec<f64>)>,
    /// The smallest eigenvalue of each sample's mass matrix, where it is not positive
    /// definite by construction.
    pub mass_matrix_eigenvalues: Option<Vec<f64>>,
}

/// Runs the model's decomposition over `samples` in chunks, in the model's dtype.
pub fn predict(model: &dyn InverseDynamics, samples: &Samples) -> Result<Predictions> {
    let n = samples.n_dof;
    let dtype = model.params().dtype();
    let decomposed = model.has_decomposition();
    // Sized by the input: reserved fallibly (crate::bounds::try_vec), so a dataset this
    // process cannot hold predictions for is an error, not an abort.
    let values = samples.q.len();
    let room = |part: &str, needed: bool| {
        crate::bounds::try_vec::<f64>(if needed { values } else { 0 }, || {
            format!("the predicted {part} of {} samples", samples.len())
        })
    };
    let mut out = Predictions {
        torque: room("torques", true)?,
        decomposed,
        inertial: room("inertial torques", decomposed)?,
        coriolis: room("Coriolis torques", decomposed)?,
        gravity: room("gravity torques", decomposed)?,
        non_conservative: Vec::new(),
        mass_matrix_eigenvalues: None,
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
        if !out.decomposed {
            let t = model.inverse(
                &tensor(&samples.q, a, b)?,
                &tensor(&samples.qd, a, b)?,
                &tensor(&samples.qdd, a, b)?,
            )?;
            out.torque.extend(host(&t)?);
            a = b;
            continue;
        }
        let d = model.decompose(
            &tensor(&samples.q, a, b)?,
            &tensor(&samples.qd, a, b)?,
            &tensor(&samples.qdd, a, b)?,
        )?;
        out.torque.extend(host(&d.torque)?);
        out.inertial.extend(host(&d.inertial)?);
        out.coriolis.extend(host(&d.coriolis)?);
        out.gravity.extend(host(&d.gravity)?);
        if a == 0 {
            out.non_conservative = d
                .non_conservative
                .iter()
                .map(|(name, _)| (*name, Vec::with_capacity(samples.q.len())))
                .collect();
        }
        for ((_, acc), (_, t)) in out.non_conservative.iter_mut().zip(&d.non_conservative) {
            acc.extend(host(t)?);
        }
        let qt = tensor(&samples.q, a, b)?;
        let qdt = tensor(&samples.qd, a, b)?;
        if let Some(h) = model.unconstrained_mass_matrix(&qt, &qdt)? {
            let h = host(&h)?;
            let eig = out.mass_matrix_eigenvalues.get_or_insert_with(Vec::new);
            for m in h.chunks_exact(n * n) {
                eig.push(min_eigenvalue(m, n));
            }
        }
        a = b;
    }
    Ok(out)
}

/// The smallest eigenvalue of the symmetric part of an n x n row-major matrix.
pub fn min_eigenvalue(m: &[f64], n: usize) -> f64 {
    let a = nalgebra::DMatrix::from_row_slice(n, n, m);
    let sym = (&a + a.transpose()) * 0.5;
    sym.symmetric_eigenvalues().min()
}

/// mean over samples of the squared error summed over joints.
pub fn mse(pred: &[f64], truth: &[f64], n_dof: usize) -> f64 {
    let len = truth.len() / n_dof;
    let s: f64 = pred.iter().zip(truth).map(|(p, t)| (p - t).powi(2)).sum();
    s / len as f64
}

/// Per joint j: mean over samples of (pred_j - truth_j)^2, for (len, n_dof) row-major arrays.
pub fn mse_per_joint(pred: &[f64], truth: &[f64], n_dof: usize) -> Vec<f64> {
    let len = truth.len() / n_dof;
    (0..n_dof)
        .map(|j| {
            (0..len)
                .map(|s| (pred[s * n_dof + j] - truth[s * n_dof + j]).powi(2))
                .sum::<f64>()
                / len as f64
        })
        .collect()
}

/// Metrics of predictions against samples.
pub fn metrics(pred: &Predictions, samples: &Samples) -> Metrics {
    let n = samples.n_dof;
    let len = samples.len();
    let per_joint = mse_per_joint(&pred.torque, &samples.tau, n);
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
    let truth = samples.truth.as_ref().filter(|_| pred.decomposed);
    let non_conservative = (!pred.non_conservative.is_empty()).then(|| {
        let mut total = vec![0.0; pred.torque.len()];
        for (_, p) in &pred.non_conservative {
            for (t, v) in total.iter_mut().zip(p) {
                *t += v;
            }
        }
        let zero = vec![0.0; total.len()];
        NonConservativeMetrics {
            mean_square: mse(&total, &zero, n),
            mse: truth.map(|(m, c, g)| {
                let rest: Vec<f64> = (0..total.len())
                    .map(|i| samples.tau[i] - m[i] - c[i] - g[i])
                    .collect();
                mse(&total, &rest, n)
            }),
            parts: pred
                .non_conservative
                .iter()
                .map(|(name, p)| (name.to_string(), mse(p, &zero, n)))
                .collect(),
        }
    });
    Metrics {
        samples: len,
        torque_mse: mse(&pred.torque, &samples.tau, n),
        torque_mse_per_joint: per_joint,
        inertial_mse: truth.map(|(m, _, _)| mse(&pred.inertial, m, n)),
        coriolis_mse: truth.map(|(_, c, _)| mse(&pred.coriolis, c, n)),
        gravity_mse: truth.map(|(_, _, g)| mse(&pred.gravity, g, n)),
        power_mse,
        non_conservative,
        mass_matrix_min_eigenvalue: pred
            .mass_matrix_eigenvalues
            .as_ref()
            .map(|e| e.iter().copied().fold(f64::INFINITY, f64::min)),
    }
}

impl Metrics {
    /// The first metric that is not finite (a diverged model, or data so large that the
    /// squared errors overflow), by name.
    pub fn first_non_finite(&self) -> Option<(&'static str, f64)> {
        let mut all: Vec<(&'static str, f64)> = vec![
            ("torque_mse", self.torque_mse),
            ("power_mse", self.power_mse),
        ];
        all.extend(
            self.torque_mse_per_joint
                .iter()
                .map(|v| ("torque_mse_per_joint", *v)),
        );
        for (name, v) in [
            ("inertial_mse", self.inertial_mse),
            ("coriolis_mse", self.coriolis_mse),
            ("gravity_mse", self.gravity_mse),
        ] {
            if let Some(v) = v {
                all.push((name, v));
            }
        }
        if let Some(nc) = &self.non_conservative {
            all.push(("non_conservative.mean_square", nc.mean_square));
            if let Some(v) = nc.mse {
                all.push(("non_conservative.mse", v));
            }
        }
        all.into_iter().find(|(_, v)| !v.is_finite())
    }
}

/// [`predict`] then [`metrics`]; a metric that is not finite is an error naming it (never a
/// `null` in a report).
pub fn evaluate(model: &dyn InverseDynamics, samples: &Samples) -> Result<Metrics> {
    samples.validate()?;
    let m = metrics(&predict(model, samples)?, samples);
    if let Some((name, v)) = m.first_non_finite() {
        return Err(Error::Numerical {
            what: format!("evaluating {} samples", m.samples),
            reason: format!(
                "{name} = {v} is not finite (the model diverged, or the data overflow its squares)"
            ),
        });
    }
    Ok(m)
}

/// Errors of a model's forward dynamics qdd_hat = f(q, qd, tau) on a set of samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ForwardMetrics {
    pub samples: usize,
    /// mean_s sum_j (qdd_hat - qdd)^2.
    pub acceleration_mse: f64,
    /// Per joint: mean_s (qdd_hat_j - qdd_j)^2.
    pub acceleration_mse_per_joint: Vec<f64>,
    /// mean_s sum_j (qdd_hat - qdd)^2 / var(qdd_j): the public JAX code's normalised
    /// forward error, with the variance of these samples.
    pub normalized_acceleration_mse: f64,
}

/// The forward dynamics of `model` at every sample's (q, qd, tau), in chunks, (len, n)
/// row-major f64; [`crate::Error::NoForwardModel`] for a model without one.
pub fn predict_forward(model: &dyn InverseDynamics, samples: &Samples) -> Result<Vec<f64>> {
    let n = samples.n_dof;
    let dtype = model.params().dtype();
    let device = model.params().device();
    let len = samples.len();
    let mut out = crate::bounds::try_vec::<f64>(samples.q.len(), || {
        format!("the predicted accelerations of {len} samples")
    })?;
    const CHUNK: usize = 2048;
    let mut a = 0;
    while a < len {
        let b = (a + CHUNK).min(len);
        let t = |v: &[f64]| -> Result<Tensor> {
            Ok(Tensor::from_slice(&v[a * n..b * n], (b - a, n), device)?.to_dtype(dtype)?)
        };
        let qdd = model.forward(&t(&samples.q)?, &t(&samples.qd)?, &t(&samples.tau)?)?;
        out.extend(qdd.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?);
        a = b;
    }
    Ok(out)
}

/// [`predict_forward`] scored against the samples' measured qdd; a non-finite error is an
/// error naming it.
pub fn evaluate_forward(model: &dyn InverseDynamics, samples: &Samples) -> Result<ForwardMetrics> {
    samples.validate()?;
    let n = samples.n_dof;
    let len = samples.len();
    let pred = predict_forward(model, samples)?;
    let per_joint = mse_per_joint(&pred, &samples.qdd, n);
    let var = crate::dataset::column_variance(&samples.qdd, n);
    let normalized = per_joint.iter().zip(&var).map(|(e, v)| e / v).sum::<f64>();
    let m = ForwardMetrics {
        samples: len,
        acceleration_mse: per_joint.iter().sum(),
        acceleration_mse_per_joint: per_joint,
        normalized_acceleration_mse: normalized,
    };
    if !m.acceleration_mse.is_finite() {
        return Err(Error::Numerical {
            what: format!("forward dynamics on {len} samples"),
            reason: format!(
                "acceleration_mse = {} is not finite (the model diverged, or its mass matrix is near singular)",
                m.acceleration_mse
            ),
        });
    }
    Ok(m)
}
