//! Inverse-dynamics learners beside DeLaN (issue 14): Gaussian process regression (exact,
//! sparse FITC, and an online sliding window, [`gpr`]), epsilon-SVR with an RBF kernel
//! ([`svr`]) and locally weighted projection regression ([`lwpr`]).
//!
//! They share one numeric interface, [`Regressor`]: inputs are rows of features x (N x d,
//! row-major f64, typically `[q, qd, qdd]` from [`inverse_dynamics_rows`]), targets rows of
//! torques y (N x n). Each learns one model per output joint and predicts torque only: none
//! has the inertial / Coriolis / gravity decomposition that DeLaN gives.
//!
//! One-sample prediction never allocates for any of the three (GP variance needs a
//! [`gpr::GprWorkspace`] made once). Everything prediction needs is `serde`-serialisable,
//! and predictions after a JSON round trip are bit-equal to the originals.
pub mod control;
mod dense;
pub mod gpr;
pub mod kinds;
pub mod lwpr;
pub(crate) mod regressor;
pub mod svr;

pub use control::FitControl;
pub use gpr::{
    Gpr, GprConfig, GprSettings, GprWorkspace, Hyper, InducingSelection, OnlineGpr, SparseConfig,
    GPR,
};
pub use lwpr::{Lwpr, LwprConfig, LwprSettings, LWPR};
pub use regressor::{
    inverse_dynamics_rows, mse, torque_mse, Regressor, SampleWindow, Standardizer, MAX_INPUT_DIM,
    MAX_KERNEL_ROWS, MAX_LBFGS_MEMORY,
};
pub use svr::{OnlineSvr, Svr, SvrConfig, SvrParams, SvrSettings, SVR};
