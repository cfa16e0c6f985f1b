//! The CPU numerics under the networks: fused candle ops, branch-free exp and log,
//! subnormal flushing and small dense linear algebra. Internal: nothing here is part of
//! the public API (the one switch tests need, [`ops::composed_ops`], is re-exported by
//! [`crate::device`]).
pub(crate) mod denormals;
pub(crate) mod fastmath;
pub(crate) mod linalg;
pub(crate) mod ops;
pub(crate) mod real;
pub(crate) mod simd;
pub(crate) mod solve;
