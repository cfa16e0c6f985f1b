//! A GP on a sliding window of the last samples, refitted exactly on it.
use super::config::GprConfig;
use super::fitted::Gpr;
use super::kernel::LEARNER;
use crate::error::{Error, Result};
use crate::learners::regressor::SampleWindow;
use serde::{Deserialize, Serialize};

/// A GP learning online on a sliding window of the last W samples: `push` is O(d + n),
/// `refit` fits the exact GP on the window in O(W^3 n) (the first refit also fits the
/// standardisation and, if configured, the hyperparameters; later refits keep them, so the
/// model changes only through its data), prediction costs O(W d n) for the mean.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct OnlineGpr {
    cfg: GprConfig,
    window: SampleWindow,
    model: Option<Gpr>,
}

impl OnlineGpr {
    /// An empty learner for d inputs and n outputs with a window of `window` samples
    /// (>= 2); `cfg.sparse` must be unset.
    pub fn new(d: usize, n: usize, window: usize, cfg: GprConfig) -> Result<Self> {
        cfg.validate()?;
        if cfg.sparse.is_some() {
            return Err(Error::Config(
                "gpr.sparse: the online GP refits the exact GP on its window".into(),
            ));
        }
        Ok(Self {
            window: SampleWindow::new(d, n, window, "gpr.window")?,
            cfg: GprConfig {
                max_exact: cfg.max_exact.max(window),
                ..cfg
            },
            model: None,
        })
    }

    /// Adds one sample, dropping the oldest once the window is full. O(d + n).
    pub fn push(&mut self, x: &[f64], y: &[f64]) -> Result<()> {
        self.window.push(x, y)
    }

    /// The samples the next refit uses.
    pub fn window(&self) -> &SampleWindow {
        &self.window
    }

    /// Refits the GP on the window (see the type's documentation for the cost).
    pub fn refit(&mut self) -> Result<&Gpr> {
        let (d, n) = self.window.dims();
        if self.window.len() < 2 {
            return Err(Error::Fit {
                learner: LEARNER,
                reason: format!(
                    "online GP needs 2 samples to fit, has {}",
                    self.window.len()
                ),
            });
        }
        let (x, y) = self.window.data();
        let model = match &self.model {
            None => Gpr::fit(x, d, y, n, &self.cfg)?,
            Some(m) => Gpr::fit_exact_with(
                x,
                d,
                y,
                n,
                m.x_std.clone(),
                m.y_std.clone(),
                m.joints.iter().map(|j| j.hyper.clone()).collect(),
                self.cfg.jitter,
            )?,
        };
        Ok(self.model.insert(model))
    }

    /// The last fitted model, if any.
    pub fn model(&self) -> Option<&Gpr> {
        self.model.as_ref()
    }
}
