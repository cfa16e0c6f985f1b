//! Activations with analytic derivatives: the Lagrangian layer needs g(a) and g'(a) in the
//! same forward pass. Adding an activation is one variant here plus its two formulas in
//! [`Activation::eval`] and [`Activation::eval_scalar`].
use crate::error::{invalid, Error, Result};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A pointwise non-linearity g and its derivative g'.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Activation {
    /// g(a) = max(a, 0), g'(a) = 1 for a >= 0 else 0 (thesis section 3.3).
    Relu,
    /// g(a) = log(1 + exp(beta a)) / beta, g'(a) = sigmoid(beta a).
    Softplus { beta: f64 },
    /// g(a) = tanh(a), g'(a) = 1 - tanh(a)^2.
    Tanh,
    /// g(a) = cos(a), g'(a) = -sin(a).
    Cos,
    /// g(a) = a, g'(a) = 1.
    Linear,
}

impl Activation {
    /// g(a) and g'(a) elementwise; `None` for the derivative means "identically one", which
    /// lets the layer skip a multiply.
    pub fn eval(&self, a: &Tensor) -> Result<(Tensor, Option<Tensor>)> {
        Ok(match *self {
            Activation::Relu => {
                let d = a.ge(0.0)?.to_dtype(a.dtype())?;
                (a.relu()?, Some(d))
            }
            Activation::Softplus { beta } => {
                let ba = if beta == 1.0 {
                    a.clone()
                } else {
                    a.affine(beta, 0.0)?
                };
                let sp = crate::cpu::ops::softplus(&ba)?;
                let sp = if beta == 1.0 {
                    sp
                } else {
                    sp.affine(1.0 / beta, 0.0)?
                };
                (sp, Some(candle_nn::ops::sigmoid(&ba)?))
            }
            Activation::Tanh => {
                let t = a.tanh()?;
                let d = (1.0 - t.sqr()?)?;
                (t, Some(d))
            }
            Activation::Cos => (a.cos()?, Some(a.sin()?.neg()?)),
            Activation::Linear => (a.clone(), None),
        })
    }

    /// g(a), g'(a) and g''(a) elementwise, for networks whose Hessian with respect to the
    /// inputs rides along the forward pass ([`crate::nn::layer::Jet2`]). `None` derivatives
    /// mean "identically one" (g') and "identically zero" (g'').
    pub fn eval2(&self, a: &Tensor) -> Result<(Tensor, Option<Tensor>, Option<Tensor>)> {
        let (g, d) = self.eval(a)?;
        let dd = match *self {
            // ReLU's second derivative is zero almost everywhere (a Dirac at 0).
            Activation::Relu | Activation::Linear => None,
            // g'' = beta s (1 - s), s = sigmoid(beta a) = g'.
            Activation::Softplus { beta } => {
                let s = d.as_ref().expect("softplus has g'");
                Some(((s * (1.0 - s)?)? * beta)?)
            }
            // g'' = -2 t (1 - t^2) = -2 g g'.
            Activation::Tanh => Some((&g * d.as_ref().expect("tanh has g'"))?.affine(-2.0, 0.0)?),
            Activation::Cos => Some(g.neg()?),
        };
        Ok((g, d, dd))
    }

    /// g(a), g'(a) and g''(a) for one scalar (see [`Activation::eval2`]).
    #[inline]
    pub fn eval2_scalar(&self, a: f64) -> (f64, f64, f64) {
        let (g, d) = self.eval_scalar(a);
        let dd = match *self {
            Activation::Relu | Activation::Linear => 0.0,
            Activation::Softplus { beta } => beta * d * (1.0 - d),
            Activation::Tanh => -2.0 * g * d,
            Activation::Cos => -g,
        };
        (g, d, dd)
    }

    /// g(a) and g'(a) for one scalar, the real-time predictor's path.
    #[inline]
    pub fn eval_scalar(&self, a: f64) -> (f64, f64) {
        match *self {
            Activation::Relu => {
                if a >= 0.0 {
                    (a, 1.0)
                } else {
                    (0.0, 0.0)
                }
            }
            Activation::Softplus { beta } => {
                // One exp serves both: e = exp(-|x|), softplus = max(x, 0) + log(1 + e),
                // sigmoid = 1 / (1 + e) for x >= 0 and e / (1 + e) otherwise.
                let x = beta * a;
                let e = (-x.abs()).exp();
                let sp = x.max(0.0) + crate::cpu::fastmath::log1p(e);
                let r = 1.0 / (1.0 + e);
                let s = if x >= 0.0 { r } else { e * r };
                (if beta == 1.0 { sp } else { sp / beta }, s)
            }
            Activation::Tanh => {
                let t = a.tanh();
                (t, 1.0 - t * t)
            }
            Activation::Cos => (a.cos(), -a.sin()),
            Activation::Linear => (a, 1.0),
        }
    }

    /// Rejects parameters no activation can have (a SoftPlus beta that is not positive).
    pub fn validate(&self) -> Result<()> {
        match *self {
            Activation::Softplus { beta } if !(beta.is_finite() && beta > 0.0) => {
                invalid("softplus beta", beta, "must be positive and finite")
            }
            _ => Ok(()),
        }
    }

    /// True where g(a) >= 0 for every a, as the diagonal of L requires.
    pub fn is_non_negative(&self) -> bool {
        matches!(self, Activation::Relu | Activation::Softplus { .. })
    }

    /// The SoftPlus of the public code (beta = 1).
    pub const SOFTPLUS: Activation = Activation::Softplus { beta: 1.0 };
}

impl fmt::Display for Activation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Activation::Relu => write!(f, "relu"),
            Activation::Softplus { beta } if *beta == 1.0 => write!(f, "softplus"),
            Activation::Softplus { beta } => write!(f, "softplus:{beta}"),
            Activation::Tanh => write!(f, "tanh"),
            Activation::Cos => write!(f, "cos"),
            Activation::Linear => write!(f, "linear"),
        }
    }
}

impl FromStr for Activation {
    type Err = Error;

    /// `relu`, `softplus`, `softplus:BETA`, `tanh`, `cos`, `linear`.
    fn from_str(s: &str) -> Result<Self> {
        let lower = s.trim().to_ascii_lowercase();
        let (name, arg) = match lower.split_once(':') {
            Some((n, a)) => (n, Some(a)),
            None => (lower.as_str(), None),
        };
        let act = match (name, arg) {
            ("relu", None) => Activation::Relu,
            ("softplus", None) => Activation::SOFTPLUS,
            ("softplus", Some(b)) => {
                let beta: f64 = b.parse().map_err(|_| Error::Invalid {
                    field: "softplus beta".into(),
                    value: b.to_string(),
                    reason: "not a number".into(),
                })?;
                if !(beta.is_finite() && beta > 0.0) {
                    return invalid("softplus beta", beta, "must be positive and finite");
                }
                Activation::Softplus { beta }
            }
            ("tanh", None) => Activation::Tanh,
            ("cos", None) => Activation::Cos,
            ("linear", None) => Activation::Linear,
            _ => {
                return Err(Error::UnknownName {
                    what: "activation",
                    name: s.to_string(),
                    known: "relu, softplus, softplus:BETA, tanh, cos, linear".into(),
                })
            }
        };
        Ok(act)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    const ALL: [Activation; 6] = [
        Activation::Relu,
        Activation::SOFTPLUS,
        Activation::Softplus { beta: 2.5 },
        Activation::Tanh,
        Activation::Cos,
        Activation::Linear,
    ];

    #[test]
    fn scalar_derivatives_match_central_differences() {
        for act in ALL {
            for &a in &[-3.0, -0.7, 0.3, 1.9, 25.0, -40.0] {
                let h = 1e-6;
                let fd = (act.eval_scalar(a + h).0 - act.eval_scalar(a - h).0) / (2.0 * h);
                let (_, d) = act.eval_scalar(a);
                assert!((fd - d).abs() < 1e-7, "{act} at {a}: fd {fd} vs {d}");
            }
        }
    }

    #[test]
    fn second_derivatives_match_central_differences_and_the_tensor_path() {
        let xs = [-3.0, -0.7, 0.3, 1.9, 12.0, -15.0];
        let t = Tensor::new(&xs, &Device::Cpu).unwrap();
        for act in ALL {
            let (_, _, dd) = act.eval2(&t).unwrap();
            let dd = dd.map(|d| d.to_vec1::<f64>().unwrap());
            for (i, &a) in xs.iter().enumerate() {
                let h = 1e-5;
                let fd = (act.eval_scalar(a + h).1 - act.eval_scalar(a - h).1) / (2.0 * h);
                let (_, _, s) = act.eval2_scalar(a);
                assert!((fd - s).abs() < 1e-8, "{act} at {a}: fd {fd} vs {s}");
                let tv = dd.as_ref().map_or(0.0, |d| d[i]);
                assert!(
                    (tv - s).abs() < 1e-14,
                    "{act} tensor g'' at {a}: {tv} vs {s}"
                );
            }
        }
    }

    #[test]
    fn tensor_path_equals_scalar_path() {
        let xs = [-30.0, -2.0, -0.1, 0.0, 0.4, 3.0, 30.0];
        let t = Tensor::new(&xs, &Device::Cpu).unwrap();
        assert_eq!(t.dtype(), DType::F64);
        for act in ALL {
            let (g, d) = act.eval(&t).unwrap();
            let g = g.to_vec1::<f64>().unwrap();
            let d = d.map(|d| d.to_vec1::<f64>().unwrap());
            for (i, &x) in xs.iter().enumerate() {
                let (gs, ds) = act.eval_scalar(x);
                assert!((g[i] - gs).abs() < 1e-14, "{act} value at {x}");
                let dt = d.as_ref().map_or(1.0, |d| d[i]);
                assert!((dt - ds).abs() < 1e-14, "{act} derivative at {x}");
            }
        }
    }

    #[test]
    fn parses_names_and_rejects_bad_ones() {
        for act in ALL {
            assert_eq!(act.to_string().parse::<Activation>().unwrap(), act);
        }
        assert!("sigmoid".parse::<Activation>().is_err());
        assert!("softplus:-1".parse::<Activation>().is_err());
        assert!("softplus:x".parse::<Activation>().is_err());
    }
}
