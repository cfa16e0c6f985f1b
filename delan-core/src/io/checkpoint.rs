//! Checkpoints: a directory with `config.json` (structure, dtype, normalisation, content
//! hashes) and `model.safetensors` (weights) — or, for a baseline kind (GPR, SVR, LWPR,
//! ...), `model.state` (what the kind's prediction needs, in the kind's own encoding).
//! Loading rebuilds the exact model, through a [`Registry`] for the prior's or kind's name.
//!
//! Format version 2 (this one) stores the prior as a registry name with its settings and
//! SHA-256 hashes of the weights file and of the configuration; version 1 checkpoints (the
//! closed `thesis`/`energy` prior enum, no hashes) keep loading. Loading checks everything
//! before it returns: the format and version, every field with the rules training uses
//! (unknown keys are errors), the hashes, and every tensor's name, dtype, shape and
//! finiteness.
use crate::error::{Error, Result};
use crate::model::{InverseDynamics, Model, ModelConfig, NetworkConfig};
use crate::nn::features::Features;
use crate::nn::params::Initializer;
use crate::prior::{MassMatrixConfig, PriorConfig, Registry};
use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// File name of the configuration inside a checkpoint directory.
pub const CONFIG_FILE: &str = "config.json";
/// File name of the weights inside a checkpoint directory.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// File name of a baseline kind's fitted state inside a checkpoint directory.
pub const STATE_FILE: &str = "model.state";
/// Largest baseline state read (a GP's active set and Cholesky factors are large; a
/// hostile size field must still not exhaust memory).
pub(crate) const MAX_STATE_BYTES: u64 = 4 << 30;
const FORMAT: &str = "delan-checkpoint";
/// The format version this code writes.
pub const VERSION: u32 = 2;
/// Largest configuration file read (a hostile file must not exhaust memory).
pub(crate) const MAX_CONFIG_BYTES: u64 = 16 << 20;
/// Slack over the weights' payload allowed for the safetensors header.
const MAX_HEADER_BYTES: u64 = 1 << 20;

/// Training-data scale stored with a model.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalisation {
    /// Per-joint variance of the training torques.
    pub tau_variance: Vec<f64>,
}

/// SHA-256 digests (lower-case hex) that let a load detect a damaged or edited checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Integrity {
    /// Of the bytes of `model.safetensors` (of `model.state` for a baseline kind).
    pub weights_sha256: String,
    /// Of this configuration serialised without its `integrity` field.
    pub config_sha256: String,
}

/// `config.json` of a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// Present from version 2 on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub integrity: Option<Integrity>,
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

fn io_err(path: &Path, source: std::io::Error) -> Error {
    // Every file this module opens by path is read: a checkpoint is written through
    // `artifact::StagedDir`, which names its own errors.
    crate::io::artifact::describe_input_error(path, source)
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The hash a configuration's `config_sha256` must equal: SHA-256 of its compact JSON
/// without the `integrity` field.
fn config_digest(cfg: &CheckpointConfig) -> String {
    let bare = CheckpointConfig {
        integrity: None,
        ..cfg.clone()
    };
    sha256_hex(
        serde_json::to_string(&bare)
            .expect("config serialises")
            .as_bytes(),
    )
}

/// The weights of `model` as safetensors bytes (tensors in name order, the model's dtype).
fn encode_weights(model: &Model) -> Result<Vec<u8>> {
    let params = model.params();
    let mut data: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, var) in params.vars() {
        let t = var.as_tensor().flatten_all()?;
        let bytes: Vec<u8> = match params.dtype() {
            DType::F64 => t
                .to_vec1::<f64>()?
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
            _ => t
                .to_vec1::<f32>()?
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
        };
        data.push((name.to_string(), var.dims().to_vec(), bytes));
    }
    let dtype = match params.dtype() {
        DType::F64 => safetensors::Dtype::F64,
        _ => safetensors::Dtype::F32,
    };
    let views = data
        .iter()
        .map(|(name, shape, bytes)| {
            safetensors::tensor::TensorView::new(dtype, shape.clone(), bytes)
                .map(|v| (name.clone(), v))
        })
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| Error::Config(format!("encoding weights: {e}")))?;
    safetensors::serialize(views, None).map_err(|e| Error::Config(format!("encoding weights: {e}")))
}

/// The files of a checkpoint of `model`, in memory: (file name, bytes), config last.
pub fn encode(
    model: &Model,
    normalisation: Normalisation,
    meta: serde_json::Value,
) -> Result<Vec<(&'static str, Vec<u8>)>> {
    let (file, weights) = match model {
        Model::Baseline(b) => (STATE_FILE, b.state()?),
        _ => (WEIGHTS_FILE, encode_weights(model)?),
    };
    let mut cfg = CheckpointConfig {
        format: FORMAT.into(),
        version: VERSION,
        model: model.config(),
        dtype: dtype_name(model.params().dtype()).into(),
        normalisation,
        meta,
        integrity: None,
    };
    let config_sha256 = config_digest(&cfg);
    cfg.integrity = Some(Integrity {
        weights_sha256: sha256_hex(&weights),
        config_sha256,
    });
    let json = serde_json::to_string_pretty(&cfg).expect("config serialises");
    Ok(vec![(file, weights), (CONFIG_FILE, json.into_bytes())])
}

/// Writes `model` to `dir` (created if missing); see [`save_with`].
pub fn save(
    dir: impl AsRef<Path>,
    model: &Model,
    normalisation: Normalisation,
    meta: serde_json::Value,
) -> Result<PathBuf> {
    save_with(dir, model, normalisation, meta, &[])
}

/// Writes `model` and `extra` files (e.g. a training report) to `dir`, atomically: the
/// directory is replaced as a whole (see [`crate::io::artifact`]). Callers that must not
/// overwrite a checkpoint check first with [`crate::io::preflight::check_output_target`].
pub fn save_with(
    dir: impl AsRef<Path>,
    model: &Model,
    normalisation: Normalisation,
    meta: serde_json::Value,
    extra: &[(&str, Vec<u8>)],
) -> Result<PathBuf> {
    let dir = dir.as_ref();
    let mut files: Vec<(&str, Vec<u8>)> = encode(model, normalisation, meta)?;
    files.extend(extra.iter().map(|(n, b)| (*n, b.clone())));
    write_dir(dir, &files)?;
    Ok(dir.to_path_buf())
}

/// Writes the files of a checkpoint directory all at once: into a staged directory beside
/// `dir`, fsynced, then swapped into place in one rename ([`crate::io::artifact::StagedDir`]),
/// so a crash or a full disk leaves either the old checkpoint or the new one, never a mix.
fn write_dir(dir: &Path, files: &[(&str, Vec<u8>)]) -> Result<()> {
    let staged = crate::io::artifact::StagedDir::new(dir)?;
    for (name, bytes) in files {
        staged.write_file(name, bytes)?;
    }
    staged.commit()
}

/// The files a checkpoint directory may hold (what `--force` may replace).
pub const FILES: [&str; 4] = [CONFIG_FILE, WEIGHTS_FILE, STATE_FILE, "result.json"];

/// A loaded checkpoint.
#[derive(Debug)]
pub struct Checkpoint {
    pub model: Model,
    pub config: CheckpointConfig,
}

/// Version 1 of the model configuration: the prior as a closed enum.
#[derive(Deserialize)]
#[serde(tag = "model", rename_all = "lowercase", deny_unknown_fields)]
enum ModelConfigV1 {
    Delan {
        network: NetworkConfig,
        features: Features,
        prior: PriorConfigV1,
    },
    Ffnn {
        network: NetworkConfig,
    },
}

#[derive(Deserialize)]
#[serde(tag = "kind", content = "mass_matrix", rename_all = "lowercase")]
enum PriorConfigV1 {
    Thesis(MassMatrixConfig),
    Energy(MassMatrixConfig),
}

impl From<ModelConfigV1> for ModelConfig {
    fn from(v: ModelConfigV1) -> Self {
        match v {
            ModelConfigV1::Delan {
                network,
                features,
                prior,
            } => ModelConfig::Delan {
                network,
                features,
                prior: match prior {
                    PriorConfigV1::Thesis(m) => PriorConfig::thesis(m),
                    PriorConfigV1::Energy(m) => PriorConfig::energy(m),
                },
            },
            ModelConfigV1::Ffnn { network } => ModelConfig::Ffnn { network },
        }
    }
}

/// Reads a file of at most `max` bytes.
fn read_bounded(path: &Path, max: u64) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(path).map_err(|e| io_err(path, e))?;
    if !meta.is_file() {
        return Err(ck_err(path, "not a regular file"));
    }
    if meta.len() > max {
        return Err(ck_err(
            path,
            format!(
                "{} bytes, more than the {max} this checkpoint can hold",
                meta.len()
            ),
        ));
    }
    std::fs::read(path).map_err(|e| io_err(path, e))
}

/// Reads and checks the configuration alone (format, version, unknown keys, its hash).
pub fn read_config(dir: impl AsRef<Path>) -> Result<CheckpointConfig> {
    let path = dir.as_ref().join(CONFIG_FILE);
    let bytes = read_bounded(&path, MAX_CONFIG_BYTES)?;
    let text = std::str::from_utf8(&bytes).map_err(|e| ck_err(&path, format!("not UTF-8: {e}")))?;
    let raw: serde_json::Value =
        serde_json::from_str(text).map_err(|e| ck_err(&path, format!("invalid JSON: {e}")))?;
    let format = raw.get("format").and_then(|v| v.as_str()).unwrap_or("");
    let version = raw.get("version").and_then(|v| v.as_u64());
    if format != FORMAT {
        return Err(ck_err(
            &path,
            format!("format '{format}' is not '{FORMAT}'"),
        ));
    }
    let cfg = match version {
        Some(1) => {
            let mut raw = raw;
            let model = raw
                .as_object_mut()
                .and_then(|o| o.remove("model"))
                .ok_or_else(|| ck_err(&path, "missing field `model`"))?;
            let model: ModelConfigV1 = serde_json::from_value(model)
                .map_err(|e| ck_err(&path, format!("invalid model: {e}")))?;
            raw["model"] = serde_json::to_value(ModelConfig::from(model)).expect("serialises");
            let cfg: CheckpointConfig = serde_json::from_value(raw)
                .map_err(|e| ck_err(&path, format!("invalid config: {e}")))?;
            if cfg.integrity.is_some() {
                return Err(ck_err(&path, "version 1 has no `integrity` field"));
            }
            cfg
        }
        Some(2) => {
            let cfg: CheckpointConfig = serde_json::from_value(raw)
                .map_err(|e| ck_err(&path, format!("invalid config: {e}")))?;
            let Some(integrity) = &cfg.integrity else {
                return Err(ck_err(&path, "missing field `integrity`"));
            };
            if integrity.config_sha256 != config_digest(&cfg) {
                return Err(ck_err(
                    &path,
                    "the configuration does not match its recorded SHA-256 (edited or damaged after it was written)",
                ));
            }
            cfg
        }
        Some(v) => {
            return Err(ck_err(
                &path,
                format!("format version {v} is not supported (this build reads versions 1 and 2)"),
            ))
        }
        None => return Err(ck_err(&path, "missing or non-integer `version`")),
    };
    validate_config(&cfg).map_err(|e| ck_err(&path, e.to_string()))?;
    Ok(cfg)
}

/// The rules `train` applies, applied to a loaded configuration.
fn validate_config(cfg: &CheckpointConfig) -> Result<()> {
    if let Some(network) = cfg.model.network() {
        network.validate()?;
        network.activation.validate()?;
    }
    let n_dof = cfg.model.n_dof();
    if !(1..=64).contains(&n_dof) {
        return Err(Error::Config(format!(
            "n_dof must be in 1..=64, got {n_dof}"
        )));
    }
    if !matches!(cfg.dtype.as_str(), "f32" | "f64") {
        return Err(Error::Config(format!(
            "unsupported dtype '{}' (f32, f64)",
            cfg.dtype
        )));
    }
    let var = &cfg.normalisation.tau_variance;
    if !var.is_empty() && var.len() != n_dof {
        return Err(Error::Config(format!(
            "normalisation.tau_variance has {} entries, the model {} joints",
            var.len(),
            n_dof
        )));
    }
    if let Some((i, v)) = var
        .iter()
        .enumerate()
        .find(|(_, v)| !(v.is_finite() && **v >= 0.0))
    {
        return Err(Error::Config(format!(
            "normalisation.tau_variance[{i}] = {v} must be finite and non-negative"
        )));
    }
    Ok(())
}

/// Loads a checkpoint, resolving its prior (or model kind) through `registry`, and rebuilds
/// its model with the stored weights after checking them. There is no default registry: a
/// checkpoint naming a prior `registry` lacks is an error naming it and listing the known
/// ones ([`Error::UnknownPrior`]), never a silent fall-back to the built-in priors.
///
/// A writer replacing the checkpoint meanwhile (`train --force` into the same directory)
/// swaps a whole new directory in with one rename, so a read that began before the swap may
/// take the old configuration and the new weights, which their hashes then refuse. A
/// read that succeeds is consistent (the hashes tie the weights to the configuration), so
/// only a failed read is repeated, after a pause that lets the writer's rename land. The
/// directory's identity (device, inode) cannot tell every race: a third replacement may
/// get the inode the first one freed, so a failure is retried whether the identity changed
/// or not, and a checkpoint that is really damaged fails every attempt alike. The result
/// is the old checkpoint or the new one; the error of the last attempt; or, when every
/// attempt raced a visible replacement, an error saying plainly that it kept being replaced.
pub fn load(dir: impl AsRef<Path>, registry: &Registry) -> Result<Checkpoint> {
    let dir = dir.as_ref();
    const ATTEMPTS: u32 = 5;
    let mut raced = 0;
    let mut last = None;
    for attempt in 0..ATTEMPTS {
        if attempt > 0 {
            std::thread::sleep(std::time::Duration::from_millis(u64::from(attempt)));
        }
        let before = dir_identity(dir);
        match load_once(dir, registry) {
            Ok(c) => return Ok(c),
            Err(e) => {
                raced += u32::from(before != dir_identity(dir));
                last = Some(e);
            }
        }
    }
    if raced == ATTEMPTS {
        return Err(ck_err(
            dir,
            format!(
                "was replaced while it was being read, {ATTEMPTS} times in a row (another \
                 process is writing it); try again when it is done"
            ),
        ));
    }
    Err(last.expect("at least one attempt"))
}

/// (device, inode) of `dir`, or None if it cannot be read: what a replacement by rename
/// changes.
fn dir_identity(dir: &Path) -> Option<(u64, u64)> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        std::fs::metadata(dir).ok().map(|m| (m.dev(), m.ino()))
    }
    #[cfg(not(unix))]
    {
        std::fs::metadata(dir)
            .and_then(|m| m.modified())
            .ok()
            .map(|t| {
                (
                    0,
                    t.duration_since(std::time::UNIX_EPOCH)
                        .map_or(0, |d| d.as_nanos() as u64),
                )
            })
    }
}

fn load_once(dir: &Path, registry: &Registry) -> Result<Checkpoint> {
    let config = read_config(dir)?;
    let dtype = if config.dtype == "f64" {
        DType::F64
    } else {
        DType::F32
    };
    let cfg_path = dir.join(CONFIG_FILE);
    if let ModelConfig::Baseline {
        kind,
        n_dof,
        config: settings,
    } = &config.model
    {
        let entry = registry
            .model_entry(kind)
            .map_err(|e| ck_err(&cfg_path, e.to_string()))?;
        (entry.validate)(settings).map_err(|e| ck_err(&cfg_path, e.to_string()))?;
        let s_path = dir.join(STATE_FILE);
        if !s_path.exists() {
            return Err(ck_err(&s_path, "missing model state file"));
        }
        let bytes = read_bounded(&s_path, MAX_STATE_BYTES)?;
        if let Some(integrity) = &config.integrity {
            if sha256_hex(&bytes) != integrity.weights_sha256 {
                return Err(ck_err(
                    &s_path,
                    "the model state does not match the SHA-256 recorded in config.json (damaged, or from another checkpoint)",
                ));
            }
        }
        let fitted =
            (entry.load)(settings, *n_dof, &bytes).map_err(|e| ck_err(&s_path, e.to_string()))?;
        let model = Model::Baseline(
            crate::model::BaselineModel::new(fitted).map_err(|e| ck_err(&s_path, e.to_string()))?,
        );
        return Ok(Checkpoint { model, config });
    }
    let w_path = dir.join(WEIGHTS_FILE);
    if !w_path.exists() {
        return Err(ck_err(&w_path, "missing weights file"));
    }
    let elem: u64 = if dtype == DType::F64 { 8 } else { 4 };
    // Building allocates the whole model, so a small config.json claiming a huge network
    // must be refused by the size of the weights it would need, before anything is built.
    let least = min_weights(&config.model, registry)
        .map_err(|e| ck_err(&cfg_path, e.to_string()))?
        .saturating_mul(elem);
    let have = std::fs::metadata(&w_path)
        .map_err(|e| io_err(&w_path, e))?
        .len();
    if have < least {
        let net = config.model.network().expect("a baseline returned above");
        return Err(ck_err(
            &w_path,
            format!(
                "{have} bytes cannot hold the weights of the configured network (width {}, depth {}), at least {least} bytes",
                net.width, net.depth
            ),
        ));
    }
    let model = Model::build(&config.model, registry, dtype, Initializer::new(0))
        .map_err(|e| ck_err(&cfg_path, e.to_string()))?;
    let payload = (model.params().count() as u64).saturating_mul(elem);
    let bytes = read_bounded(&w_path, payload + MAX_HEADER_BYTES)?;
    if let Some(integrity) = &config.integrity {
        if sha256_hex(&bytes) != integrity.weights_sha256 {
            return Err(ck_err(
                &w_path,
                "the weights do not match the SHA-256 recorded in config.json (damaged, or from another checkpoint)",
            ));
        }
    }
    let tensors = decode_weights(&bytes, dtype).map_err(|r| ck_err(&w_path, r))?;
    model
        .params()
        .load(&tensors)
        .map_err(|e| ck_err(&w_path, e))?;
    Ok(Checkpoint { model, config })
}

/// A lower bound of the number of weights of `cfg`'s model, from its structure alone
/// (nothing allocated): the weight matrices of its MLPs, in x w + (depth - 1) w^2 each, for
/// the trunk (and the own trunk) where the prior has heads and for each prior network.
fn min_weights(cfg: &ModelConfig, registry: &Registry) -> Result<u64> {
    // A baseline kind has no network; its state file is checked by its own loader.
    let Some(net) = cfg.network() else {
        return Ok(0);
    };
    let n = net.n_dof;
    let mlp = |inputs: usize, w: usize, d: usize| {
        let (i, w, d) = (inputs as u64, w as u64, d as u64);
        i.saturating_mul(w)
            .saturating_add(d.saturating_sub(1).saturating_mul(w).saturating_mul(w))
    };
    Ok(match cfg {
        ModelConfig::Ffnn { network } | ModelConfig::FfnnForward { network } => {
            mlp(3 * n, network.width, network.depth)
        }
        ModelConfig::Delan {
            network,
            features,
            prior,
        } => {
            let p = registry.build(prior)?;
            let heads = p.heads(n);
            let trunk = mlp(features.width(n), network.width, network.depth);
            let mut total = 0u64;
            if !heads.is_empty() {
                total = trunk;
                if heads.iter().any(|h| h.own_trunk) {
                    total = total.saturating_add(trunk);
                }
            }
            for mut spec in p.networks(n) {
                spec.features = Some(spec.features.unwrap_or(*features));
                let inputs = crate::model::network_input_width(&spec, n);
                total = total.saturating_add(mlp(
                    inputs,
                    spec.width.unwrap_or(network.width),
                    spec.depth.unwrap_or(network.depth),
                ));
            }
            total
        }
        ModelConfig::Baseline { .. } => 0,
    })
}

/// Tensors of a safetensors file that must all be of `dtype` and finite.
fn decode_weights(
    bytes: &[u8],
    dtype: DType,
) -> std::result::Result<BTreeMap<String, Tensor>, String> {
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        let shape = view.shape().to_vec();
        let data = view.data();
        let values: Vec<f64> = match (view.dtype(), dtype) {
            (safetensors::Dtype::F64, DType::F64) => data
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect(),
            (safetensors::Dtype::F32, DType::F32) => data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")) as f64)
                .collect(),
            (got, _) => {
                return Err(format!(
                    "tensor '{name}' is {got:?}, the configuration says {}",
                    dtype_name(dtype)
                ))
            }
        };
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "tensor '{name}' holds a non-finite value {} at index {i}",
                values[i]
            ));
        }
        let t = Tensor::from_vec(values, shape.as_slice(), &Device::Cpu)
            .and_then(|t| t.to_dtype(dtype))
            .map_err(|e| format!("tensor '{name}': {e}"))?;
        out.insert(name, t);
    }
    Ok(out)
}

/// Loads a checkpoint that must have `n_dof` joints and, if given, the named prior (or
/// `ffnn`, or a baseline kind's name), resolving its prior through `registry`.
pub fn load_expecting(
    dir: impl AsRef<Path>,
    registry: &Registry,
    n_dof: usize,
    kind: Option<&str>,
) -> Result<Checkpoint> {
    let dir = dir.as_ref();
    let ck = load(dir, registry)?;
    let got = ck.config.model.n_dof();
    if got != n_dof {
        return Err(ck_err(
            dir,
            format!("model has {got} joints, expected {n_dof}"),
        ));
    }
    if let Some(kind) = kind {
        let have = ck.config.model.label();
        if have != kind {
            return Err(ck_err(dir, format!("model is '{have}', expected '{kind}'")));
        }
    }
    Ok(ck)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::InverseDynamics;
    use crate::nn::activation::Activation;

    /// The size check before building may refuse only what cannot load: the bound is at
    /// most the real number of parameters of every built-in prior's model and the FF-NN.
    #[test]
    fn min_weights_never_exceeds_the_parameter_count() {
        let registry = Registry::core();
        for (width, depth) in [(1, 1), (3, 2), (8, 3)] {
            let network = NetworkConfig {
                n_dof: 3,
                width,
                depth,
                activation: Activation::SOFTPLUS,
            };
            let mut configs = vec![ModelConfig::Ffnn { network }];
            for name in registry.names() {
                for features in [Features::Raw, Features::Trig] {
                    configs.push(ModelConfig::Delan {
                        network,
                        features,
                        prior: registry.resolve(name, None).unwrap(),
                    });
                }
            }
            for cfg in &configs {
                let m = Model::build(cfg, &registry, DType::F32, Initializer::new(0)).unwrap();
                let least = min_weights(cfg, &registry).unwrap();
                let count = m.params().count() as u64;
                assert!(least <= count && least > 0, "{cfg:?}: {least} > {count}");
            }
        }
    }
}
