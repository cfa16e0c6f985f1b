//! One module per subcommand.
pub mod bench;
pub mod dynamics;
pub mod import;
pub mod model_flags;
pub mod online;
pub mod priors;
pub mod train;

use anyhow::{bail, Context, Result};

/// Reads a settings flag (`--prior-config`, `--model-config`): inline JSON or `@FILE`, which must hold a JSON object.
pub fn parse_json_object(flag: &str, arg: Option<&str>) -> Result<Option<serde_json::Value>> {
    let Some(arg) = arg else { return Ok(None) };
    let text = match arg.strip_prefix('@') {
        Some(path) => {
            std::fs::read_to_string(path).with_context(|| format!("reading {flag} file {path}"))?
        }
        None => arg.to_string(),
    };
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{flag} is not valid JSON"))?;
    if !v.is_object() {
        bail!("{flag} must be a JSON object, got {v}");
    }
    Ok(Some(v))
}
