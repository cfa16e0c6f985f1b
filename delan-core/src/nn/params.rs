//! Named, seeded parameters: the one place weights are created, so the same seed gives the
//! same numbers and every variable has a stable name for checkpoints and optimiser state.
use crate::error::{Error, Result};
use candle_core::{DType, Device, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::collections::BTreeMap;

/// Ordered map name -> variable (ordered so optimiser state and checksums are deterministic).
#[derive(Clone, Debug)]
pub struct Params {
    vars: BTreeMap<String, Var>,
    options: BTreeMap<String, ParamOptions>,
    dtype: DType,
    device: Device,
}

/// How the optimiser treats one parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamOptions {
    /// Apply weight decay (off for physical coefficients such as friction).
    pub decay: bool,
    /// Multiplier of the learning rate.
    pub lr_scale: f64,
}

impl Default for ParamOptions {
    fn default() -> Self {
        Self {
            decay: true,
            lr_scale: 1.0,
        }
    }
}

/// How initial weights are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum InitScheme {
    /// The public PyTorch code: Xavier-normal with per-layer gains, constant biases.
    #[default]
    Xavier,
    /// haiku's default (the public JAX code): truncated normal (+-2 sigma) with
    /// sigma = 1 / sqrt(fan_in), zero biases; layer gains and biases are ignored.
    Lecun,
}

impl std::fmt::Display for InitScheme {
    /// The name it is parsed from.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Xavier => "xavier",
            Self::Lecun => "lecun",
        })
    }
}

impl std::str::FromStr for InitScheme {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "xavier" => Ok(Self::Xavier),
            "lecun" => Ok(Self::Lecun),
            other => Err(Error::UnknownName {
                what: "init",
                name: other.to_string(),
                known: "xavier, lecun".into(),
            }),
        }
    }
}

/// Draws initial weights in creation order from one seeded stream, for parameters created
/// on one device (the CPU unless [`Initializer::on`] says otherwise).
pub struct Initializer {
    rng: ChaCha8Rng,
    scheme: InitScheme,
    device: Device,
}

impl Initializer {
    /// Xavier initialisation from a stream seeded with `seed` (ChaCha8: portable, fast).
    pub fn new(seed: u64) -> Self {
        Self::with_scheme(seed, InitScheme::Xavier)
    }

    /// A seeded stream with the given scheme.
    pub fn with_scheme(seed: u64, scheme: InitScheme) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            scheme,
            device: Device::Cpu,
        }
    }

    /// The same stream for parameters created on `device` ([`crate::device`]); the values
    /// drawn do not depend on it.
    pub fn on(mut self, device: Device) -> Self {
        self.device = device;
        self
    }

    /// The device the models built with this initializer create their parameters on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Weights of shape (fan_out, fan_in). Xavier: w ~ N(0, gain^2 2 / (fan_in + fan_out));
    /// LeCun: w ~ N(0, 1 / fan_in) truncated at two standard deviations; gain 0: all zero
    /// (under either scheme, drawing nothing).
    pub fn weights(&mut self, fan_out: usize, fan_in: usize, gain: f64) -> Vec<f64> {
        if gain == 0.0 {
            // A zero layer under every scheme: a residual that starts as exactly nothing.
            return vec![0.0; fan_out * fan_in];
        }
        let std = match self.scheme {
            InitScheme::Xavier => gain * (2.0 / (fan_in + fan_out) as f64).sqrt(),
            InitScheme::Lecun => 1.0 / (fan_in as f64).sqrt(),
        };
        let normal = Normal::new(0.0, 1.0).expect("unit normal");
        (0..fan_out * fan_in)
            .map(|_| loop {
                let z: f64 = normal.sample(&mut self.rng);
                if self.scheme == InitScheme::Xavier || z.abs() <= 2.0 {
                    break z * std;
                }
            })
            .collect()
    }

    /// The initial value of a bias configured as `b` (zero under LeCun).
    pub fn bias(&self, b: f64) -> f64 {
        match self.scheme {
            InitScheme::Xavier => b,
            InitScheme::Lecun => 0.0,
        }
    }
}

impl Params {
    /// An empty set of parameters in `dtype` on the CPU.
    pub fn new(dtype: DType) -> Result<Self> {
        Self::new_on(dtype, &Device::Cpu)
    }

    /// An empty set of parameters in `dtype` on `device`.
    pub fn new_on(dtype: DType, device: &Device) -> Result<Self> {
        if !matches!(dtype, DType::F32 | DType::F64) {
            return Err(Error::Invalid {
                field: "dtype".into(),
                value: format!("{dtype:?}"),
                reason: "unsupported: use f32 or f64".into(),
            });
        }
        Ok(Self {
            vars: BTreeMap::new(),
            options: BTreeMap::new(),
            dtype,
            device: device.clone(),
        })
    }

    /// Adds a variable from f64 values; returns the tensor that shares its storage.
    pub fn add(&mut self, name: &str, values: Vec<f64>, shape: &[usize]) -> Result<Tensor> {
        self.add_with(name, values, shape, ParamOptions::default())
    }

    /// [`Params::add`] with optimiser options.
    pub fn add_with(
        &mut self,
        name: &str,
        values: Vec<f64>,
        shape: &[usize],
        options: ParamOptions,
    ) -> Result<Tensor> {
        if self.vars.contains_key(name) {
            return Err(Error::Config(format!("duplicate parameter name '{name}'")));
        }
        if !(options.lr_scale.is_finite() && options.lr_scale > 0.0) {
            return Err(Error::Config(format!(
                "parameter '{name}': learning-rate scale must be positive, got {}",
                options.lr_scale
            )));
        }
        let t = Tensor::from_vec(values, shape, &self.device)?.to_dtype(self.dtype)?;
        let var = Var::from_tensor(&t)?;
        let tensor = var.as_tensor().clone();
        self.vars.insert(name.to_string(), var);
        self.options.insert(name.to_string(), options);
        Ok(tensor)
    }

    /// The optimiser options of parameter `name` (defaults for an unknown name).
    pub fn options(&self, name: &str) -> ParamOptions {
        self.options.get(name).copied().unwrap_or_default()
    }

    /// The variables in name order.
    pub fn vars(&self) -> impl Iterator<Item = (&str, &Var)> {
        self.vars.iter().map(|(k, v)| (k.as_str(), v))
    }

    /// One variable by name.
    pub fn get(&self, name: &str) -> Option<&Var> {
        self.vars.get(name)
    }

    /// Number of scalar parameters.
    pub fn count(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum()
    }

    /// Floating-point type of every variable.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// The device every variable lives on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Current values as name -> tensor (copies, detached from training).
    pub fn snapshot(&self) -> Result<BTreeMap<String, Tensor>> {
        self.vars
            .iter()
            .map(|(k, v)| Ok((k.clone(), v.as_tensor().copy()?.detach())))
            .collect()
    }

    /// Overwrites every variable from `values`, which must hold exactly the same names and
    /// shapes; the check happens before anything is written.
    pub fn load(&self, values: &BTreeMap<String, Tensor>) -> std::result::Result<(), String> {
        for (name, var) in &self.vars {
            let t = values
                .get(name)
                .ok_or_else(|| format!("missing tensor '{name}'"))?;
            if t.dims() != var.dims() {
                return Err(format!(
                    "tensor '{name}' has shape {:?}, the model expects {:?}",
                    t.dims(),
                    var.dims()
                ));
            }
        }
        if let Some(extra) = values.keys().find(|k| !self.vars.contains_key(*k)) {
            return Err(format!("unexpected tensor '{extra}'"));
        }
        for (name, var) in &self.vars {
            let t = values[name]
                .to_dtype(self.dtype)
                .map_err(|e| e.to_string())?;
            var.set(&t).map_err(|e| e.to_string())?;
        }
        Ok(())
    }

    /// True if every parameter value is finite.
    pub fn all_finite(&self) -> Result<bool> {
        for var in self.vars.values() {
            let v: Vec<f64> = var
                .as_tensor()
                .flatten_all()?
                .to_dtype(DType::F64)?
                .to_vec1()?;
            if v.iter().any(|x| !x.is_finite()) {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schemes_draw_the_documented_distributions() {
        let (fan_out, fan_in) = (200, 50);
        let mut x = Initializer::new(1);
        let w = x.weights(fan_out, fan_in, 2.0);
        let std = |w: &[f64]| (w.iter().map(|v| v * v).sum::<f64>() / w.len() as f64).sqrt();
        let want = 2.0 * (2.0 / 250.0f64).sqrt();
        assert!(
            (std(&w) / want - 1.0).abs() < 0.05,
            "xavier std {} vs {want}",
            std(&w)
        );
        assert_eq!(x.bias(0.3), 0.3);
        let mut l = Initializer::with_scheme(1, InitScheme::Lecun);
        let w = l.weights(fan_out, fan_in, 2.0);
        let sigma = 1.0 / (fan_in as f64).sqrt();
        assert!(w.iter().all(|v| v.abs() <= 2.0 * sigma));
        // A standard normal truncated at +-2 has standard deviation 0.8796.
        assert!(
            (std(&w) / (0.8796 * sigma) - 1.0).abs() < 0.05,
            "lecun std {}",
            std(&w)
        );
        assert_eq!(l.bias(0.3), 0.0);
        assert_eq!(
            Initializer::new(9).weights(3, 4, 1.0),
            Initializer::new(9).weights(3, 4, 1.0)
        );
    }
}
