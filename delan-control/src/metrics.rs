//! Tracking metrics (thesis 4.1) and latency statistics.
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The thesis' tracking error of a desired and a real trajectory ((len, n) row-major each):
/// sum_i sum_j (x_d,ij - x_r,ij)^2 over the reference samples i, and the per-joint sums.
pub fn tracking_error(desired: &[f64], real: &[f64], n: usize) -> (f64, Vec<f64>) {
    let mut per_joint = vec![0.0; n];
    for (k, (d, r)) in desired.iter().zip(real).enumerate() {
        per_joint[k % n] += (d - r) * (d - r);
    }
    (per_joint.iter().sum(), per_joint)
}

/// Order statistics of a set of durations, microseconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencyStats {
    pub count: usize,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub mean_us: f64,
}

impl LatencyStats {
    /// Statistics of durations given in nanoseconds (nearest-rank percentiles).
    pub fn from_ns(ns: &[u32]) -> Self {
        if ns.is_empty() {
            return Self::default();
        }
        let mut v: Vec<u32> = ns.to_vec();
        v.sort_unstable();
        let at = |p: f64| {
            let i = ((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
            v[i] as f64 / 1e3
        };
        Self {
            count: v.len(),
            p50_us: at(0.50),
            p90_us: at(0.90),
            p99_us: at(0.99),
            p999_us: at(0.999),
            max_us: *v.last().expect("non-empty") as f64 / 1e3,
            mean_us: v.iter().map(|x| *x as f64).sum::<f64>() / v.len() as f64 / 1e3,
        }
    }
}

/// Tracking errors of one phase.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PhaseReport {
    /// Mean over the trajectories of the thesis' tracking error.
    pub tracking_error: f64,
    /// Label -> tracking error.
    pub per_trajectory: BTreeMap<String, f64>,
    /// Label -> per-joint tracking error.
    pub per_joint: BTreeMap<String, Vec<f64>>,
}

impl PhaseReport {
    /// Adds (or replaces) a trajectory's errors and updates the mean.
    pub fn insert(&mut self, label: &str, error: f64, per_joint: Vec<f64>) {
        self.per_trajectory.insert(label.to_string(), error);
        self.per_joint.insert(label.to_string(), per_joint);
        let n = self.per_trajectory.len().max(1) as f64;
        self.tracking_error = self.per_trajectory.values().sum::<f64>() / n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracking_error_sums_squares_per_joint() {
        let (e, j) = tracking_error(&[1.0, 2.0, 3.0, 4.0], &[0.0, 2.0, 1.0, 5.0], 2);
        assert_eq!(j, vec![1.0 + 4.0, 1.0]);
        assert_eq!(e, 6.0);
    }

    #[test]
    fn percentiles() {
        let ns: Vec<u32> = (1..=1000).map(|i| i * 1000).collect();
        let s = LatencyStats::from_ns(&ns);
        assert_eq!(s.p50_us, 500.0);
        assert_eq!(s.p99_us, 990.0);
        assert_eq!(s.max_us, 1000.0);
    }
}
