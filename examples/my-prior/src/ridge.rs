//! The `ridge` model kind: torque as a linear function of fixed features of the state,
//! fitted by ridge regression,
//!
//! ```text
//! phi(q, qd, qdd) = [qdd, qd, sin q, cos q, 1]                   (4n + 1 features)
//! tau = W phi,   W = argmin sum |tau - W phi|^2 + lambda |W|^2
//!     => (Phi^T Phi + lambda I) W^T = Phi^T T
//! ```
//!
//! It is a classic baseline below the GP: exact where the dynamics are linear in these
//! features (a single pendulum with viscous friction), wrong for the coupled terms of a
//! multi-link arm. The normal equations only need Phi^T Phi and Phi^T T, so the online form
//! accumulates them trajectory by trajectory and refits in O(features^3).
use delan_core::learners::kinds::{
    decode_state, encode_state, Baseline, FitInput, ModelEntry, OnlineBaseline, RefitCache,
};
use delan_core::prior::parse_config;
use delan_core::{Error, Result, Samples};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Settings of the `ridge` kind.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RidgeConfig {
    /// lambda, the ridge penalty (>= 0; 0 is ordinary least squares).
    pub lambda: f64,
}

impl Default for RidgeConfig {
    fn default() -> Self {
        Self { lambda: 1e-6 }
    }
}

impl RidgeConfig {
    fn parse(v: &serde_json::Value) -> Result<Self> {
        let c: Self = parse_config("ridge", v)?;
        if !(c.lambda.is_finite() && c.lambda >= 0.0) {
            return Err(Error::Config(format!(
                "ridge.lambda = {} must be finite and non-negative",
                c.lambda
            )));
        }
        Ok(c)
    }
}

/// The registry entry: `catalog.register_model(ridge::ENTRY)`.
pub const ENTRY: ModelEntry = ModelEntry {
    name: "ridge",
    about: "ridge regression of tau on [qdd, qd, sin q, cos q, 1] (a linear-in-features baseline)",
    default_config: || serde_json::to_value(RidgeConfig::default()).expect("serialises"),
    validate: |v| RidgeConfig::parse(v).map(|_| ()),
    fit: |v, input: &FitInput<'_>| {
        let cfg = RidgeConfig::parse(v)?;
        let mut normal = Normal::new(input.train.n_dof);
        normal.add(input.train);
        Ok(Box::new(normal.solve(v.clone(), cfg.lambda)?))
    },
    load: |v, n, bytes| {
        RidgeConfig::parse(v)?;
        let w: Vec<f64> = decode_state("ridge", bytes)?;
        if w.len() != n * features(n) || w.iter().any(|x| !x.is_finite()) {
            return Err(Error::Config(format!(
                "ridge model state: {} finite weights expected for {n} joints, got {}",
                n * features(n),
                w.len()
            )));
        }
        Ok(Box::new(Ridge::new(v.clone(), n, w)))
    },
    online: |v, n, _seed| {
        let cfg = RidgeConfig::parse(v)?;
        Ok(Box::new(OnlineRidge {
            config: v.clone(),
            lambda: cfg.lambda,
            normal: Normal::new(n),
            cache: RefitCache::default(),
        }))
    },
};

/// 4n + 1.
fn features(n: usize) -> usize {
    4 * n + 1
}

/// phi of one row x = [q, qd, qdd] into `out` (4n + 1), allocation-free.
fn phi(x: &[f64], n: usize, out: &mut [f64]) {
    let (q, rest) = x.split_at(n);
    let (qd, qdd) = rest.split_at(n);
    out[..n].copy_from_slice(qdd);
    out[n..2 * n].copy_from_slice(qd);
    for (i, qi) in q.iter().enumerate() {
        out[2 * n + i] = qi.sin();
        out[3 * n + i] = qi.cos();
    }
    out[4 * n] = 1.0;
}

/// The sufficient statistics Phi^T Phi and Phi^T T.
#[derive(Clone, Debug)]
struct Normal {
    n: usize,
    rows: usize,
    ata: DMatrix<f64>,
    atb: DMatrix<f64>,
}

impl Normal {
    fn new(n: usize) -> Self {
        let f = features(n);
        Self {
            n,
            rows: 0,
            ata: DMatrix::zeros(f, f),
            atb: DMatrix::zeros(f, n),
        }
    }

    fn add(&mut self, s: &Samples) {
        let n = self.n;
        let mut p = vec![0.0; features(n)];
        let mut x = vec![0.0; 3 * n];
        for i in 0..s.len() {
            let r = i * n..(i + 1) * n;
            x[..n].copy_from_slice(&s.q[r.clone()]);
            x[n..2 * n].copy_from_slice(&s.qd[r.clone()]);
            x[2 * n..].copy_from_slice(&s.qdd[r.clone()]);
            phi(&x, n, &mut p);
            let pv = DVector::from_column_slice(&p);
            self.ata += &pv * pv.transpose();
            let tau = DVector::from_column_slice(&s.tau[r]);
            self.atb += &pv * tau.transpose();
        }
        self.rows += s.len();
    }

    /// W (n x (4n + 1)), row-major, from (Phi^T Phi + lambda I) W^T = Phi^T T.
    fn solve(&self, config: serde_json::Value, lambda: f64) -> Result<Ridge> {
        if self.rows == 0 {
            return Err(Error::Config("ridge: no training samples".into()));
        }
        let f = features(self.n);
        let a = &self.ata + DMatrix::identity(f, f) * lambda;
        let wt = a.cholesky().map(|c| c.solve(&self.atb)).ok_or_else(|| {
            Error::Config(format!(
                "ridge: Phi^T Phi + lambda I is singular on {} samples (raise ridge.lambda above {lambda})",
                self.rows
            ))
        })?;
        // wt is (f, n): W's row j is wt's column j.
        let w: Vec<f64> = (0..self.n)
            .flat_map(|j| wt.column(j).iter().copied().collect::<Vec<_>>())
            .collect();
        Ok(Ridge::new(config, self.n, w))
    }
}

/// A fitted ridge model.
#[derive(Clone, Debug)]
pub struct Ridge {
    config: serde_json::Value,
    n: usize,
    /// W, n rows of 4n + 1.
    w: Vec<f64>,
    /// phi's workspace, so `predict` does not allocate.
    phi: Vec<f64>,
}

impl Ridge {
    fn new(config: serde_json::Value, n: usize, w: Vec<f64>) -> Self {
        Self {
            config,
            n,
            w,
            phi: vec![0.0; features(n)],
        }
    }
}

impl Baseline for Ridge {
    fn kind(&self) -> &str {
        "ridge"
    }

    fn config(&self) -> serde_json::Value {
        self.config.clone()
    }

    fn n_dof(&self) -> usize {
        self.n
    }

    fn predict(&mut self, x: &[f64], out: &mut [f64]) {
        phi(x, self.n, &mut self.phi);
        for (o, row) in out.iter_mut().zip(self.w.chunks_exact(self.phi.len())) {
            *o = row.iter().zip(&self.phi).map(|(a, b)| a * b).sum();
        }
    }

    fn state(&self) -> Result<Vec<u8>> {
        encode_state("ridge", &self.w)
    }

    fn boxed_clone(&self) -> Box<dyn Baseline> {
        Box::new(self.clone())
    }

    fn report(&self) -> serde_json::Value {
        serde_json::json!({ "features": self.phi.len() })
    }
}

/// The online form: statistics grow with every executed trajectory; a snapshot solves.
struct OnlineRidge {
    config: serde_json::Value,
    lambda: f64,
    normal: Normal,
    cache: RefitCache,
}

impl OnlineBaseline for OnlineRidge {
    fn add(&mut self, samples: &Samples) -> Result<()> {
        if samples.n_dof != self.normal.n {
            return Err(Error::Config(format!(
                "ridge: samples of {} joints, the model has {}",
                samples.n_dof, self.normal.n
            )));
        }
        self.normal.add(samples);
        self.cache.invalidate();
        Ok(())
    }

    fn snapshot(&mut self) -> Result<Box<dyn Baseline>> {
        let (normal, config, lambda) = (&self.normal, &self.config, self.lambda);
        self.cache
            .get(|| Ok(Box::new(normal.solve(config.clone(), lambda)?)))
    }
}
