//! Training data every prior has something to fit: tau = 2 sin q + 0.5 qdd + 0.3 qd
//! + 0.2 tanh(qd / 0.05), a smooth torque with a friction-like part.
use delan_core::dataset::Samples;

/// Samples of `n` joints at the given states (row-major, (len, n)) with that torque.
pub fn friction_like(n: usize, q: Vec<f64>, qd: Vec<f64>, qdd: Vec<f64>) -> Samples {
    let tau = (0..q.len())
        .map(|i| 2.0 * q[i].sin() + 0.5 * qdd[i] + 0.3 * qd[i] + 0.2 * (qd[i] / 0.05).tanh())
        .collect();
    Samples {
        n_dof: n,
        q,
        qd,
        qdd,
        tau,
        truth: None,
    }
}
