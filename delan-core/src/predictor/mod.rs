//! The real-time predictor: a trained model compiled into flat, preallocated buffers that
//! answer single-sample queries in microseconds, with no allocation, lock or autograd graph.
//!
//! Every layer evaluates its value and its Jacobian rows together as one small product
//! `Y = X W^T` with X = [h; dh/dq_1; ...; dh/dq_n] ((n + 1) rows), then
//! `h' = g(Y_0 + b)` and `dh'/dq_k = g'(Y_0 + b) * Y_k` (thesis eq. 3.11). A prior's
//! second-order network carries its Hessian rows the same way (rows
//! d2h/dqd_r dx_k = g''(a) da_r da_k + g'(a) d2a_rk). The prior turns the head and network
//! outputs into torques through its compiled path ([`crate::prior::ScalarPrior`]); the
//! mass-matrix priors use only the lower-triangular entries of L and dL/dq_k:
//!
//! ```text
//! u = L^T qd,  dL/dt = sum_k qd_k dL/dq_k,  c = L (dL/dt^T qd) + dL/dt u - [qd^T dL/dq_k u]_k
//! H qdd = L (L^T qdd) + eps qdd,  qdd = H^-1 (tau - c - g - tau_nc) by two triangular solves
//! ```
//!
//! A prior without a compiled path is evaluated through its candle code at batch 1 instead:
//! exact, but allocating, so such a predictor reports [`Predictor::is_realtime`] false.
//!
//! Its parts: `layer` compiles one layer, `net` holds a compiled model with its workspace
//! and the passes that fill it, `build` compiles a model into a [`Predictor`], `query`
//! answers at one state, `canonical` at a Hamiltonian prior's state (q, p); the matrix kernels are CPU code shared with the fused layer ops.
mod build;
mod canonical;
mod layer;
mod net;
mod query;

pub use crate::cpu::real::Real;
pub use crate::cpu::simd::KernelLevel;
pub use build::{Components, Predictor};
