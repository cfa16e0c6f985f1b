//! Positive physical parameters of a prior (friction coefficients, an armature, a
//! stiffness): stored raw as theta, used as
//!
//! ```text
//! p = softplus(theta) = log(1 + exp(theta)) > 0,   theta = softplus^-1(p) = log(exp(p) - 1)
//! ```
//!
//! so gradient steps can never make them negative. The candle path uses [`softplus`] on the
//! registered tensor; the compiled real-time path reads the values once, on the host, with
//! [`softplus_host`], when the prior is compiled. The `friction` prior is the worked example.
//!
//! ```
//! use delan_core::prior::positive::{inverse_softplus, softplus_f64};
//! for p in [1e-6, 0.1, 1.0, 50.0] {
//!     let theta = inverse_softplus(p);
//!     assert!((softplus_f64(theta) - p).abs() <= 1e-12 * p.max(1.0), "{p}");
//! }
//! ```
use crate::error::Result;
use candle_core::{DType, Tensor};

/// softplus(x) = log(1 + exp(x)) of a tensor, elementwise (the candle path; differentiable).
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    Ok(crate::cpu::ops::softplus(x)?)
}

/// softplus(x) = max(x, 0) + log1p(exp(-|x|)) on the host: the form that neither overflows
/// for large x nor loses digits for very negative x.
pub fn softplus_f64(x: f64) -> f64 {
    x.max(0.0) + crate::cpu::fastmath::log1p((-x.abs()).exp())
}

/// softplus^-1(y) = log(exp(y) - 1), the raw value that starts a parameter at y > 0.
pub fn inverse_softplus(y: f64) -> f64 {
    // exp(y) - 1 = expm1(y), accurate for small y; for large y log(expm1 y) ~ y.
    if y > 30.0 {
        y
    } else {
        y.exp_m1().ln()
    }
}

/// A tensor's values on the host as f64, flattened (row-major).
pub fn host(t: &Tensor) -> Result<Vec<f64>> {
    Ok(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?)
}

/// softplus of a raw parameter tensor's values, on the host ([`softplus_f64`] of [`host`]).
pub fn softplus_host(t: &Tensor) -> Result<Vec<f64>> {
    Ok(host(t)?.into_iter().map(softplus_f64).collect())
}
