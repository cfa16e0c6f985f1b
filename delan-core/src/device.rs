//! Where a network's tensors live: the CPU (always), or a CUDA or Metal device when delan is
//! built with the `cuda` or `metal` cargo feature (off by default, so the default build
//! needs no GPU toolkit).
//!
//! The fused kernels (the Lagrangian layer, the mass-matrix forces, the optimiser update) are
//! CPU code. On another device a model runs the same mathematics as candle ops (the
//! compositions the fused kernels are tested against, [`composed_ops`]), and the
//! optimiser updates each parameter on the host and copies it back.
//!
//! ```
//! use delan_core::device::DeviceSpec;
//! let spec: DeviceSpec = "cuda:1".parse().unwrap();
//! assert_eq!(spec, DeviceSpec::Cuda(1));
//! assert!("gpu".parse::<DeviceSpec>().is_err());
//! // CPU tensors everywhere.
//! assert!(DeviceSpec::Cpu.device().unwrap().is_cpu());
//! ```
pub use crate::cpu::ops::composed_ops;
use crate::error::{Error, Result};
use candle_core::Device;
use std::fmt;
use std::str::FromStr;

/// A device by name: `cpu`, `cuda[:N]` or `metal[:N]` (N: the device ordinal, 0 by default).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DeviceSpec {
    #[default]
    Cpu,
    Cuda(usize),
    Metal(usize),
}

impl FromStr for DeviceSpec {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        let bad = || Error::UnknownName {
            what: "device",
            name: s.to_string(),
            known: "cpu, cuda, cuda:N, metal, metal:N".into(),
        };
        let lower = s.trim().to_ascii_lowercase();
        let (kind, ordinal) = match lower.split_once(':') {
            Some((k, n)) => (k, n.parse::<usize>().map_err(|_| bad())?),
            None => (lower.as_str(), 0),
        };
        match kind {
            "cpu" if !lower.contains(':') => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda(ordinal)),
            "metal" => Ok(Self::Metal(ordinal)),
            _ => Err(bad()),
        }
    }
}

impl fmt::Display for DeviceSpec {
    /// The name it is parsed from.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Cpu => f.write_str("cpu"),
            Self::Cuda(n) => write!(f, "cuda:{n}"),
            Self::Metal(n) => write!(f, "metal:{n}"),
        }
    }
}

impl DeviceSpec {
    /// The candle device; an error naming the cargo feature when this build lacks it, or
    /// candle's error when the device cannot be opened.
    pub fn device(&self) -> Result<Device> {
        match *self {
            Self::Cpu => Ok(Device::Cpu),
            Self::Cuda(n) => cuda(n),
            Self::Metal(n) => metal(n),
        }
    }
}

#[cfg(feature = "cuda")]
fn cuda(n: usize) -> Result<Device> {
    Ok(Device::new_cuda(n)?)
}

#[cfg(not(feature = "cuda"))]
fn cuda(n: usize) -> Result<Device> {
    Err(not_built("cuda", n))
}

#[cfg(feature = "metal")]
fn metal(n: usize) -> Result<Device> {
    Ok(Device::new_metal(n)?)
}

#[cfg(not(feature = "metal"))]
fn metal(n: usize) -> Result<Device> {
    Err(not_built("metal", n))
}

#[cfg(not(all(feature = "cuda", feature = "metal")))]
fn not_built(feature: &str, n: usize) -> Error {
    Error::Usage(format!(
        "device {feature}:{n}: this delan was built without the '{feature}' feature \
         (rebuild with `cargo build --release --features {feature}`; it needs the {} toolkit)",
        if feature == "cuda" { "CUDA" } else { "Metal" }
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_print_back() {
        for (s, d) in [
            ("cpu", DeviceSpec::Cpu),
            ("CPU", DeviceSpec::Cpu),
            ("cuda", DeviceSpec::Cuda(0)),
            ("cuda:2", DeviceSpec::Cuda(2)),
            ("metal", DeviceSpec::Metal(0)),
            ("metal:1", DeviceSpec::Metal(1)),
        ] {
            let p: DeviceSpec = s.parse().unwrap();
            assert_eq!(p, d, "{s}");
            assert_eq!(p.to_string().parse::<DeviceSpec>().unwrap(), d);
        }
        for bad in ["gpu", "cuda:", "cuda:x", "cpu:0", "", "cuda:-1"] {
            let e = bad.parse::<DeviceSpec>().unwrap_err().to_string();
            assert!(e.contains("cuda:N"), "{bad}: {e}");
        }
    }

    /// A build without the feature says which feature to build with, instead of failing
    /// later inside candle.
    #[cfg(not(feature = "cuda"))]
    #[test]
    fn a_device_this_build_lacks_names_its_feature() {
        let e = DeviceSpec::Cuda(0).device().unwrap_err().to_string();
        assert!(
            e.contains("'cuda' feature") && e.contains("--features cuda"),
            "{e}"
        );
    }
}
