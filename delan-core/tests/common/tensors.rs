//! Between host vectors and candle tensors, for the tests that check the candle model
//! against the predictor or against finite differences.
// Each test binary that includes this file uses the part it needs.
#![allow(dead_code)]
use candle_core::{DType, Device, Tensor};

/// The row-major values `v` as a (len / n, n) f64 tensor on the CPU.
pub fn rows(v: &[f64], n: usize) -> Tensor {
    Tensor::from_slice(v, (v.len() / n, n), &Device::Cpu).unwrap()
}

/// Every value of `t`, flattened and widened to f64.
pub fn host(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}
