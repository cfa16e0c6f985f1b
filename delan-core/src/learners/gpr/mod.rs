//! Gaussian process regression, one independent GP per output joint, with an ARD
//! squared-exponential kernel on standardised inputs and outputs:
//!
//! ```text
//! k(x, x') = sf^2 exp(-1/2 sum_k (x_k - x'_k)^2 / l_k^2),   y = f(x) + N(0, sn^2)
//! ```
//!
//! Hyperparameters (l_1..l_d, sf, sn) maximise the log marginal likelihood
//! `log p(y) = -1/2 y^T K^-1 y - 1/2 log|K| - N/2 log 2 pi`, K = k(X, X) + (sn^2 + jitter) I,
//! with the analytic gradient ([`log_marginal_likelihood`]) and L-BFGS (argmin) in log space,
//! on a random subset of at most [`GprConfig::hyper_subset`] training samples (each
//! evaluation costs O(S^3) for a subset of S samples).
//!
//! Two fits share the hyperparameters and one predictor:
//! - **exact**: alpha = K^-1 y with the Cholesky factor of K over all N samples;
//!   O(N^3) fit, O(N d) mean and O(N^2) variance per prediction. Refused above
//!   [`GprConfig::max_exact`] samples.
//! - **sparse FITC** (Snelson & Ghahramani 2006) with M inducing points Z chosen by k-means
//!   or at random ([`SparseConfig`]): Q = K_nm K_mm^-1 K_mn, Lambda = diag(K_nn - Q_nn) + sn^2,
//!   mean = k_*m (K_mm + K_mn Lambda^-1 K_nm)^-1 K_mn Lambda^-1 y; O(N M^2) fit in chunks
//!   (memory O(M^2 + 1024 M)), O(M d) mean and O(M^2) variance per prediction.
//!
//! [`OnlineGpr`] keeps a sliding window of the last W samples and refits the exact GP on it.
//!
//! Its parts: the kernel ([`Hyper`]) and the Cholesky helpers, the fit's settings
//! ([`GprConfig`]), the hyperparameter search ([`optimize_hyperparameters`]), the fitted
//! model ([`Gpr`]) and the sliding window ([`OnlineGpr`]).
mod config;
mod entry;
mod fitted;
mod hyper;
mod kernel;
mod online;

pub use config::{GprConfig, InducingSelection, SparseConfig};
pub use entry::{GprSettings, GPR};
pub use fitted::{GpJoint, Gpr, GprKind, GprWorkspace};
pub use hyper::{log_marginal_likelihood, optimize_hyperparameters};
pub use kernel::Hyper;
pub use online::OnlineGpr;
