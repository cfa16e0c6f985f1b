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
    dtype: DType,
    device: Device,
}

/// Draws initial weights in creation order from one seeded stream.
pub struct Initializer {
    rng: ChaCha8Rng,
}

impl Initializer {
    /// A stream seeded with `seed` (ChaCha8: portable and fast).
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Xavier-normal (Glorot) weights of shape (fan_out, fan_in):
    /// w ~ N(0, gain^2 * 2 / (fan_in + fan_out)).
    pub fn xavier_normal(&mut self, fan_out: usize, fan_in: usize, gain: f64) -> Vec<f64> {
        let std = gain * (2.0 / (fan_in + fan_out) as f64).sqrt();
        let normal = Normal::new(0.0, std).expect("finite std");
        (0..fan_out * fan_in)
            .map(|_| normal.sample(&mut self.rng))
            .collect()
    }
}

impl Params {
    /// An empty set of parameters in `dtype` on the CPU.
    pub fn new(dtype: DType) -> Result<Self> {
        if !matches!(dtype, DType::F32 | DType::F64) {
            return Err(Error::Config(format!(
                "dtype {dtype:?} unsupported: use f32 or f64"
            )));
        }
        Ok(Self {
            vars: BTreeMap::new(),
            dtype,
            device: Device::Cpu,
        })
    }

    /// Adds a variable from f64 values; returns the tensor that shares its storage.
    pub fn add(&mut self, name: &str, values: Vec<f64>, shape: &[usize]) -> Result<Tensor> {
        if self.vars.contains_key(name) {
            return Err(Error::Config(format!("duplicate parameter name '{name}'")));
        }
        let t = Tensor::from_vec(values, shape, &self.device)?.to_dtype(self.dtype)?;
        let var = Var::from_tensor(&t)?;
        let tensor = var.as_tensor().clone();
        self.vars.insert(name.to_string(), var);
        Ok(tensor)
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
