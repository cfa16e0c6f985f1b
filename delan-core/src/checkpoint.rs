//! Checkpoints: a directory with `config.json` (structure, dtype, normalisation) and
//! `model.safetensors` (weights). Loading rebuilds the exact model.
use crate::error::{Error, Result};
use crate::model::{InverseDynamics, Model, ModelConfig};
use candle_core::DType;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// File name of the configuration inside a checkpoint directory.
pub const CONFIG_FILE: &str = "config.json";
/// File name of the weights inside a checkpoint directory.
pub const WEIGHTS_FILE: &str = "model.safetensors";
const FORMAT: &str = "delan-checkpoint";
const VERSION: u32 = 1;

/// Training-data scale stored with a model.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// Per-joint variance of the training torques.
    pub tau_variance: Vec<f64>,
}

/// `config.json` of a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointConfig {
    pub format: String,
    pub version: u32,
    pub model: ModelConfig,
    /// `f32` or `f64`.
    pub dtype: String,
    pub normalisation: Normalisation,
    /// Free-form provenance (training settings, dataset), kept as written.
    #[serde(default)]
    pub meta: serde_json::Value,
}

fn dtype_name(d: DType) -> &'static str {
    if d == DType::F64 {
        "f64"
    } else {
        "f32"
    }
}

fn ck_err(path: &Path, reason: impl Into<String>) -> Error {
    Error::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Writes `model` to `dir` (created if missing).
pub fn save(
    dir: impl AsRef<Path>,
    model: &Model,
    normalisation: Normalisation,
    meta: serde_json::Value,
) -> Result<PathBuf> {
    let dir = dir.as_ref();
    let config = model
        .config()
        .ok_or_else(|| ck_err(dir, "only built-in priors can be checkpointed"))?;
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let cfg = CheckpointConfig {
        format: FORMAT.into(),
        version: VERSION,
        model: config,
        dtype: dtype_name(model.params().dtype()).into(),
        normalisation,
        meta,
    };
    let json = serde_json::to_string_pretty(&cfg).expect("config serialises");
    let cfg_path = dir.join(CONFIG_FILE);
    std::fs::write(&cfg_path, json).map_err(|source| Error::Io {
        path: cfg_path,
        source,
    })?;
    let weights: std::collections::HashMap<String, candle_core::Tensor> =
        model.params().snapshot()?.into_iter().collect();
    let w_path = dir.join(WEIGHTS_FILE);
    candle_core::safetensors::save(&weights, &w_path)
        .map_err(|e| ck_err(&w_path, e.to_string()))?;
    Ok(dir.to_path_buf())
}

/// A loaded checkpoint.
#[derive(Debug)]
pub struct Checkpoint {
    pub model: Model,
    pub config: CheckpointConfig,
}

/// Reads the configuration alone.
pub fn read_config(dir: impl AsRef<Path>) -> Result<CheckpointConfig> {
    let path = dir.as_ref().join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| Error::Io {
        path: path.clone(),
        source,
    })?;
    let cfg: CheckpointConfig =
        serde_json::from_str(&text).map_err(|e| ck_err(&path, format!("invalid config: {e}")))?;
    if cfg.format != FORMAT || cfg.version != VERSION {
        return Err(ck_err(
            &path,
            format!(
                "format '{}' version {} (expected '{FORMAT}' version {VERSION})",
                cfg.format, cfg.version
            ),
        ));
    }
    Ok(cfg)
}

/// Loads a checkpoint and rebuilds its model with the stored weights.
pub fn load(dir: impl AsRef<Path>) -> Result<Checkpoint> {
    let dir = dir.as_ref();
    let config = read_config(dir)?;
    let dtype = match config.dtype.as_str() {
        "f32" => DType::F32,
        "f64" => DType::F64,
        other => return Err(ck_err(dir, format!("unsupported dtype '{other}'"))),
    };
    let model = Model::new(&config.model, dtype, 0)
        .map_err(|e| ck_err(&dir.join(CONFIG_FILE), e.to_string()))?;
    let w_path = dir.join(WEIGHTS_FILE);
    if !w_path.exists() {
        return Err(ck_err(&w_path, "missing weights file"));
    }
    let tensors = candle_core::safetensors::load(&w_path, &candle_core::Device::Cpu)
        .map_err(|e| ck_err(&w_path, e.to_string()))?;
    let tensors: BTreeMap<_, _> = tensors.into_iter().collect();
    model
        .params()
        .load(&tensors)
        .map_err(|e| ck_err(&w_path, e))?;
    Ok(Checkpoint { model, config })
}

/// Loads a checkpoint that must have `n_dof` joints and, if given, the named prior
/// (`thesis`, `energy`; `ffnn` for the baseline).
pub fn load_expecting(
    dir: impl AsRef<Path>,
    n_dof: usize,
    kind: Option<&str>,
) -> Result<Checkpoint> {
    let dir = dir.as_ref();
    let ck = load(dir)?;
    let got = ck.config.model.network().n_dof;
    if got != n_dof {
        return Err(ck_err(
            dir,
            format!("model has {got} joints, expected {n_dof}"),
        ));
    }
    if let Some(kind) = kind {
        let have = ck.config.model.prior_name().unwrap_or("ffnn");
        if have != kind {
            return Err(ck_err(dir, format!("model is '{have}', expected '{kind}'")));
        }
    }
    Ok(ck)
}
