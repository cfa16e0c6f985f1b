//! Input features of the Lagrangian trunk and their Jacobians with respect to q.
use crate::error::{Error, Result};
use crate::nn::layer::Jet;
use candle_core::Tensor;
use serde::{Deserialize, Serialize};
use std::str::FromStr;

/// What the trunk sees of q.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Features {
    /// x = q, dx/dq = I.
    #[default]
    Raw,
    /// x = [cos q, sin q] (the public JAX code), dx_j/dq_k = -sin q_k, cos q_k on the diagonals.
    Trig,
}

impl Features {
    /// Feature width for `n_dof` joints.
    pub fn width(&self, n_dof: usize) -> usize {
        match self {
            Features::Raw => n_dof,
            Features::Trig => 2 * n_dof,
        }
    }

    /// The feature jet for a (batch, n_dof) q; the Jacobian is (n_dof, batch, width).
    pub fn jet(&self, q: &Tensor) -> Result<Jet> {
        let (b, n) = q.dims2()?;
        // eye[k, 0, j] = delta_kj, broadcast over the batch.
        let eye = Tensor::eye(n, q.dtype(), q.device())?.unsqueeze(1)?;
        Ok(match self {
            Features::Raw => Jet {
                value: q.clone(),
                jac: eye.broadcast_as((n, b, n))?.contiguous()?,
            },
            Features::Trig => {
                let (c, s) = (q.cos()?, q.sin()?);
                let value = Tensor::cat(&[&c, &s], 1)?;
                // d cos q_j / d q_k = -sin q_k delta_kj; q^T is (n, b) so [k, b] = q[b, k].
                let dcos = s.neg()?.t()?.unsqueeze(2)?.broadcast_mul(&eye)?;
                let dsin = c.t()?.unsqueeze(2)?.broadcast_mul(&eye)?;
                Jet {
                    value,
                    jac: Tensor::cat(&[&dcos, &dsin], 2)?,
                }
            }
        })
    }

    /// Features and their Jacobian for one sample, written into `x` (width) and
    /// `jac` (n_dof x width, row k = d x / d q_k); the real-time predictor's path.
    pub fn eval_scalar(&self, q: &[f64], x: &mut [f64], jac: &mut [f64]) {
        let n = q.len();
        let w = self.width(n);
        jac[..n * w].iter_mut().for_each(|v| *v = 0.0);
        match self {
            Features::Raw => {
                x[..n].copy_from_slice(q);
                for k in 0..n {
                    jac[k * w + k] = 1.0;
                }
            }
            Features::Trig => {
                for k in 0..n {
                    let (s, c) = q[k].sin_cos();
                    x[k] = c;
                    x[n + k] = s;
                    jac[k * w + k] = -s;
                    jac[k * w + n + k] = c;
                }
            }
        }
    }
}

impl FromStr for Features {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "raw" => Ok(Features::Raw),
            "trig" => Ok(Features::Trig),
            other => Err(Error::UnknownName {
                what: "features",
                name: other.to_string(),
                known: "raw, trig".into(),
            }),
        }
    }
}

impl std::fmt::Display for Features {
    /// The name it is parsed from.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Raw => "raw",
            Self::Trig => "trig",
        })
    }
}
