//! One module per subcommand.
pub mod bench;
pub mod bounds;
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

/// `cmd` with the help of every flag that is a request option taken from `docs` (the
/// request's [`delan_core::request::OptionDoc`]s, which Python's help shows too); a flag
/// with a help of its own, which says how the command line writes it, keeps it.
pub fn with_option_help(
    mut cmd: clap::Command,
    docs: &[delan_core::request::OptionDoc],
) -> clap::Command {
    for o in docs {
        let has = cmd
            .get_arguments()
            .find(|a| a.get_id().as_str() == o.name)
            .map(|a| a.get_help().is_some());
        if has == Some(false) {
            cmd = cmd.mut_arg(o.name, |a| a.help(o.help));
        }
    }
    cmd
}
