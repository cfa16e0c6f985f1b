//! The settings of a GP fit: exact or sparse (FITC, its inducing points), the
//! hyperparameter search.
use super::kernel::Hyper;
use crate::bounds::check_count;
use crate::error::Result;
use crate::learners::regressor::{
    positive, within, KERNEL_ROWS_WHY, MAX_KERNEL_ROWS, MAX_LBFGS_MEMORY,
};
use serde::{Deserialize, Serialize};

/// How FITC picks its inducing points among the (standardised) training inputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InducingSelection {
    /// Lloyd's k-means centres (initialised at distinct random samples): O(N M d) per
    /// iteration.
    KMeans,
    /// A random subset of the training inputs.
    Random,
}

/// The sparse (FITC) variant's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SparseConfig {
    /// Number of inducing points M (>= 1; at most N).
    pub inducing: usize,
    /// How they are chosen.
    pub selection: InducingSelection,
    /// Lloyd iterations for [`InducingSelection::KMeans`].
    pub kmeans_iters: usize,
}

impl Default for SparseConfig {
    fn default() -> Self {
        Self {
            inducing: 500,
            selection: InducingSelection::KMeans,
            kmeans_iters: 10,
        }
    }
}

/// Settings of a GP fit; all values in standardised units (inputs and outputs divided by
/// their training standard deviation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GprConfig {
    /// Fit the hyperparameters by maximising the marginal likelihood (else keep the
    /// initial ones).
    pub optimize: bool,
    /// Training samples (a random subset) the marginal likelihood is maximised on (>= 2).
    pub hyper_subset: usize,
    /// L-BFGS iterations (>= 1).
    pub max_iters: u64,
    /// L-BFGS memory (>= 1).
    pub lbfgs_memory: usize,
    /// Initial length scale, all inputs (> 0).
    pub init_lengthscale: f64,
    /// Initial signal std (> 0).
    pub init_signal_std: f64,
    /// Initial noise std (> 0).
    pub init_noise_std: f64,
    /// Constant added to the kernel matrix's diagonal for numerical stability, [0, 1).
    pub jitter: f64,
    /// Largest N the exact fit accepts (>= 1); beyond it use `sparse`.
    pub max_exact: usize,
    /// Fit FITC with inducing points instead of the exact GP.
    pub sparse: Option<SparseConfig>,
    /// Seed of the hyperparameter subset and the inducing-point choice.
    pub seed: u64,
}

impl Default for GprConfig {
    fn default() -> Self {
        Self {
            optimize: true,
            hyper_subset: 800,
            max_iters: 60,
            lbfgs_memory: 10,
            init_lengthscale: 1.0,
            init_signal_std: 1.0,
            init_noise_std: 0.1,
            jitter: 1e-6,
            max_exact: 5000,
            sparse: None,
            seed: 0,
        }
    }
}

impl GprConfig {
    /// Refuses out-of-range fields, naming them.
    pub fn validate(&self) -> Result<()> {
        let rows = |f: &str, v: usize, min: usize| {
            check_count(f, v, min, MAX_KERNEL_ROWS, KERNEL_ROWS_WHY)
        };
        rows("gpr.hyper_subset", self.hyper_subset, 2)?;
        check_count(
            "gpr.max_iters",
            usize::try_from(self.max_iters).unwrap_or(usize::MAX),
            1,
            crate::bounds::MAX_STEPS,
            "a budget of likelihood evaluations",
        )?;
        check_count(
            "gpr.lbfgs_memory",
            self.lbfgs_memory,
            1,
            MAX_LBFGS_MEMORY,
            "the solver allocates its history up front; past a few tens nothing improves",
        )?;
        positive("gpr.init_lengthscale", self.init_lengthscale)?;
        positive("gpr.init_signal_std", self.init_signal_std)?;
        positive("gpr.init_noise_std", self.init_noise_std)?;
        within("gpr.jitter", self.jitter, 0.0, 0.999_999)?;
        rows("gpr.max_exact", self.max_exact, 1)?;
        if let Some(s) = &self.sparse {
            rows("gpr.sparse.inducing", s.inducing, 1)?;
            if s.selection == InducingSelection::KMeans {
                check_count(
                    "gpr.sparse.kmeans_iters",
                    s.kmeans_iters,
                    1,
                    crate::bounds::MAX_STEPS,
                    "a budget of work",
                )?;
            }
        }
        Ok(())
    }

    pub(super) fn init_hyper(&self, d: usize) -> Hyper {
        Hyper::isotropic(
            d,
            self.init_lengthscale,
            self.init_signal_std,
            self.init_noise_std,
        )
    }
}
