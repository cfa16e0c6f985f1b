//! The settings of every registered model kind as flags of its own, prefixed by the kind
//! (`--gpr-max-exact`, `--svr-c-grid`, `--lwpr-w-gen`, ...), made from the kinds' default
//! settings when the command line is built, so that a kind registered by a user's crate
//! gets its flags too. A `fit` level of the settings is left out of the flag names (the
//! settings of the fit are the ones a user sets most).
use anyhow::{bail, Context, Result};
use clap::{Arg, ArgMatches, Command};
use delan_core::Registry;
use serde_json::Value;
use std::collections::BTreeMap;

/// One leaf of a kind's settings as a flag.
#[derive(Clone, Debug)]
pub struct Flag {
    pub kind: &'static str,
    /// The flag without its dashes, also its clap id.
    pub long: String,
    /// Where in the settings object the value goes.
    pub path: Vec<String>,
    /// The default, which also fixes how the flag's text is read.
    pub default: Value,
}

/// Kind name -> the given flags as a settings object to merge over the defaults.
pub type Overrides = BTreeMap<String, Value>;

fn leaves(v: &Value, path: &mut Vec<String>, out: &mut Vec<(Vec<String>, Value)>) {
    match v {
        Value::Object(m) if !m.is_empty() => {
            for (k, x) in m {
                path.push(k.clone());
                leaves(x, path, out);
                path.pop();
            }
        }
        other => out.push((path.clone(), other.clone())),
    }
}

/// Every registered kind's flags.
pub fn flags(registry: &Registry) -> Vec<Flag> {
    let mut out = Vec::new();
    for entry in registry.model_entries() {
        let mut found = Vec::new();
        leaves(&(entry.default_config)(), &mut Vec::new(), &mut found);
        let name = |path: &[String], skip_fit: bool| {
            let parts = if skip_fit && path.len() > 1 && path[0] == "fit" {
                &path[1..]
            } else {
                path
            };
            format!("{}-{}", entry.name, parts.join("-")).replace('_', "-")
        };
        let short: Vec<String> = found.iter().map(|(p, _)| name(p, true)).collect();
        for (i, (path, default)) in found.iter().enumerate() {
            // A short name two leaves share keeps its full path.
            let clash = short.iter().filter(|s| **s == short[i]).count() > 1;
            out.push(Flag {
                kind: entry.name,
                long: if clash {
                    name(path, false)
                } else {
                    short[i].clone()
                },
                path: path.clone(),
                default: default.clone(),
            });
        }
    }
    out
}

/// Adds the flags to a subcommand.
pub fn add(mut cmd: Command, flags: &[Flag]) -> Command {
    for f in flags {
        let shown = match &f.default {
            Value::Array(a) => a
                .iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(","),
            Value::Null => "none".into(),
            v => v.to_string(),
        };
        cmd = cmd.arg(
            Arg::new(f.long.clone())
                .long(f.long.clone())
                .value_name("V")
                .help_heading("Baseline settings (with --model KIND)")
                .help(format!(
                    "{} setting {} [default: {shown}]",
                    f.kind,
                    f.path.join(".")
                )),
        );
    }
    cmd
}

/// One value read the way its default is typed: numbers, booleans, comma-separated lists,
/// strings; JSON for anything else.
fn parse_value(flag: &Flag, text: &str) -> Result<Value> {
    let bad = || format!("--{} {text}: not a valid value", flag.long);
    let one = |like: &Value, t: &str| -> Result<Value> {
        let t = t.trim();
        Ok(match like {
            Value::Bool(_) => Value::Bool(t.parse::<bool>().with_context(bad)?),
            Value::Number(n) if n.is_u64() => match t.parse::<u64>() {
                Ok(v) => Value::from(v),
                Err(_) => bail!("--{} {text}: a whole number >= 0 is expected", flag.long),
            },
            Value::Number(_) => {
                let v: f64 = t.parse().with_context(bad)?;
                if !v.is_finite() {
                    bail!("--{} {text}: the value must be finite", flag.long);
                }
                Value::from(v)
            }
            Value::String(_) => Value::String(t.to_string()),
            _ => serde_json::from_str(t).unwrap_or_else(|_| Value::String(t.to_string())),
        })
    };
    match &flag.default {
        Value::Array(a) => {
            let like = a.first().cloned().unwrap_or(Value::Null);
            Ok(Value::Array(
                text.split(',')
                    .map(|t| one(&like, t))
                    .collect::<Result<_>>()?,
            ))
        }
        d => one(d, text),
    }
}

/// The flags given on the command line, per kind.
pub fn given(matches: &ArgMatches, flags: &[Flag]) -> Result<Overrides> {
    let mut out = Overrides::new();
    for f in flags {
        let Some(text) = matches.get_one::<String>(&f.long) else {
            continue;
        };
        let value = parse_value(f, text)?;
        let mut slot = out
            .entry(f.kind.to_string())
            .or_insert_with(|| Value::Object(Default::default()));
        for (i, key) in f.path.iter().enumerate() {
            let obj = slot.as_object_mut().expect("built as objects");
            if i + 1 == f.path.len() {
                obj.insert(key.clone(), value.clone());
                break;
            }
            slot = obj
                .entry(key.clone())
                .or_insert_with(|| Value::Object(Default::default()));
        }
    }
    Ok(out)
}

/// The settings given for model `kind`: `--model-config`, then its own flags over it
/// (`None`: neither given); flags of another kind are an error (they would silently do
/// nothing).
pub fn merged(
    kind: &str,
    model_config: Option<Value>,
    overrides: &Overrides,
) -> Result<Option<Value>> {
    if let Some(other) = overrides.keys().find(|k| k.as_str() != kind) {
        bail!("--{other}-* settings apply to --model {other}, not to --model {kind}");
    }
    let Some(o) = overrides.get(kind) else {
        return Ok(model_config);
    };
    let mut merged = model_config.unwrap_or_else(|| serde_json::json!({}));
    delan_core::prior::registry::merge(&mut merged, o);
    Ok(Some(merged))
}

/// Reads `--model-config`: inline JSON or `@FILE`, an object.
pub fn parse_model_config(arg: Option<&str>) -> Result<Option<Value>> {
    super::parse_json_object("--model-config", arg)
}
