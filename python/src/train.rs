//! `delan.train` and `delan.online`: keyword arguments become the CLI's argument vector,
//! parsed by the CLI's own clap definitions (`delan_bench::parse_train_args`), so Python and
//! the command line can never disagree on a name, a default or a check.
use crate::data::Dataset;
use crate::errors::{value_error, OrPy};
use crate::model::Model;
use delan_bench::cmd::train::{train_on, DefaultTest};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyList, PyTuple};

/// Flags of the CLI that have no meaning for a call from Python (the dataset is an
/// argument, the model is returned, the result is a dict), with what to do instead.
const TRAIN_NOT_OPTIONS: [(&str, &str); 4] = [
    ("data", "pass the Dataset as the first argument"),
    ("out", "call Model.save(dir) on the result"),
    ("force", "call Model.save(dir, force=True)"),
    ("json", "the result is Model.result"),
];
const ONLINE_NOT_OPTIONS: [(&str, &str); 1] = [("json", "the result is the returned dict")];

/// (long name, takes no value) of every flag of `cmd`.
fn flags(cmd: &clap::Command) -> Vec<(String, bool)> {
    cmd.get_arguments()
        .filter_map(|a| {
            let long = a.get_long().filter(|l| *l != "help")?.to_string();
            let switch = matches!(a.get_action(), clap::ArgAction::SetTrue);
            Some((long, switch))
        })
        .collect()
}

/// One keyword value as the text of its flag: bools as true/false, lists and tuples comma
/// joined, dicts as JSON, the rest by `str`.
fn flag_text(value: &Bound<'_, PyAny>) -> PyResult<String> {
    if let Ok(b) = value.cast::<PyBool>() {
        return Ok(if b.is_true() { "true" } else { "false" }.into());
    }
    if value.is_instance_of::<PyList>() || value.is_instance_of::<PyTuple>() {
        let parts = value
            .try_iter()?
            .map(|v| flag_text(&v?))
            .collect::<PyResult<Vec<_>>>()?;
        return Ok(parts.join(","));
    }
    if value.is_instance_of::<PyDict>() {
        let json = value.py().import("json")?;
        return json.call_method1("dumps", (value,))?.extract();
    }
    value.str()?.extract()
}

/// The argument vector of `options` for `cmd`; unknown keywords and the CLI-only flags are
/// a `ValueError` naming them.
fn argv(
    what: &str,
    cmd: &clap::Command,
    options: Option<&Bound<'_, PyDict>>,
    not_options: &[(&str, &str)],
) -> PyResult<Vec<String>> {
    let known = flags(cmd);
    let mut out = Vec::new();
    let mut unknown = Vec::new();
    let Some(options) = options else {
        return Ok(out);
    };
    for (k, v) in options.iter() {
        let key: String = k.extract()?;
        let long = key.replace('_', "-");
        if let Some((_, instead)) = not_options.iter().find(|(n, _)| *n == long) {
            return Err(value_error(format!(
                "{what}: '{key}' is not an option here: {instead}"
            )));
        }
        let Some((_, switch)) = known.iter().find(|(n, _)| *n == long) else {
            unknown.push(key);
            continue;
        };
        if v.is_none() {
            continue;
        }
        if *switch {
            let on = v.cast::<PyBool>().map_err(|_| {
                value_error(format!(
                    "{what}: '{key}' is a switch: True or False, got {v}"
                ))
            })?;
            if on.is_true() {
                out.push(format!("--{long}"));
            }
            continue;
        }
        out.push(format!("--{long}"));
        out.push(flag_text(&v)?);
    }
    if !unknown.is_empty() {
        return Err(value_error(format!(
            "{what}: unknown option(s) {} (the options are the `delan {}` flags with _ for -: {})",
            unknown.join(", "),
            cmd.get_name(),
            known
                .iter()
                .map(|(n, _)| n.replace('-', "_"))
                .filter(|n| !not_options.iter().any(|(x, _)| x.replace('-', "_") == *n))
                .collect::<Vec<_>>()
                .join(", ")
        )));
    }
    Ok(out)
}

/// A clap error as one message: its first paragraph, without the usage and help hints.
fn clap_message(e: anyhow::Error) -> PyErr {
    match e.downcast_ref::<clap::Error>() {
        Some(c) => {
            let text = c.to_string();
            let first = text.split("\n\n").next().unwrap_or(&text).trim();
            value_error(first.strip_prefix("error: ").unwrap_or(first).to_string())
        }
        None => crate::errors::from_anyhow(e),
    }
}

/// Trains a model on `dataset` as `delan train` does, keyword arguments being its flags
/// (`model=`, `prior=`, `width=`, `epochs=`, `seed=`, `dtype=`, `val_tail=`, ...; `--x-y`
/// as `x_y=`). Without `test=`/`test_tail=`/`train_count=` every trajectory trains.
/// `callback(epoch, metrics)` is called every `callback_every` epochs and at the last one
/// (`metrics`: epoch, epochs, loss, validation_mse or None); returning False stops training
/// (the best validated weights are kept, as under early stopping). The GIL is released while
/// training; Ctrl-C stops it and raises KeyboardInterrupt.
#[pyfunction]
#[pyo3(signature = (dataset, callback=None, callback_every=1, **options))]
pub fn train(
    py: Python<'_>,
    dataset: &Dataset,
    callback: Option<Py<PyAny>>,
    callback_every: usize,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<Model> {
    if callback_every == 0 {
        return Err(value_error("callback_every must be at least 1"));
    }
    let registry = crate::registry();
    let mut args = vec![
        "--data".to_string(),
        dataset.source.clone(),
        "--out".into(),
        "<not saved>".into(),
    ];
    args.extend(argv(
        "delan.train",
        &delan_bench::train_command(registry),
        options,
        &TRAIN_NOT_OPTIONS,
    )?);
    let parsed = delan_bench::parse_train_args(registry, &args).map_err(clap_message)?;
    let mut stop: Option<PyErr> = None;
    let data = &dataset.inner;
    let trained = py.detach(|| {
        train_on(&parsed, data, registry, DefaultTest::Nothing, &mut |e| {
            Python::attach(|py| {
                if let Err(err) = py.check_signals() {
                    stop = Some(err);
                    return false;
                }
                let Some(cb) = &callback else { return true };
                if e.epoch % callback_every != 0 && e.epoch != e.epochs {
                    return true;
                }
                let call = || -> PyResult<bool> {
                    let m = PyDict::new(py);
                    m.set_item("epoch", e.epoch)?;
                    m.set_item("epochs", e.epochs)?;
                    m.set_item("loss", e.loss)?;
                    m.set_item("validation_mse", e.validation_mse)?;
                    let r = cb.call1(py, (e.epoch, m))?;
                    let r = r.bind(py);
                    // None (a callback that only reports) goes on.
                    Ok(r.is_none() || r.is_truthy()?)
                };
                call().unwrap_or_else(|err| {
                    stop = Some(err);
                    false
                })
            })
        })
    });
    if let Some(err) = stop {
        return Err(err);
    }
    let mut t = trained.py()?;
    t.result["checkpoint"] = serde_json::Value::Null;
    Ok(Model {
        inner: t.model,
        normalisation: t.normalisation,
        meta: t.meta,
        result: Some(t.result),
    })
}

/// Runs `delan online` (the 500 Hz control loop with online learning on a simulated robot)
/// with keyword arguments as its flags (`robot=`, `model=`, `iterations=`, `clock=`, ...)
/// and returns the report `delan online --json` prints. The GIL is released while it runs.
#[pyfunction]
#[pyo3(signature = (**options))]
pub fn online<'py>(
    py: Python<'py>,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let catalog = crate::catalog();
    let args = argv(
        "delan.online",
        &delan_bench::online_command(catalog),
        options,
        &ONLINE_NOT_OPTIONS,
    )?;
    let parsed = delan_bench::parse_online_args(catalog, &args).map_err(clap_message)?;
    let (_, report) = py
        .detach(|| delan_bench::cmd::online::run_report(&parsed, catalog))
        .py()?;
    crate::to_py(
        py,
        &serde_json::to_value(&report).map_err(|e| value_error(e.to_string()))?,
    )
}

/// The keyword arguments `delan.train` takes (the `delan train` flags, `-` as `_`).
#[pyfunction]
pub fn train_options() -> Vec<String> {
    option_names(
        &delan_bench::train_command(crate::registry()),
        &TRAIN_NOT_OPTIONS,
    )
}

/// The keyword arguments `delan.online` takes (the `delan online` flags, `-` as `_`).
#[pyfunction]
pub fn online_options() -> Vec<String> {
    option_names(
        &delan_bench::online_command(crate::catalog()),
        &ONLINE_NOT_OPTIONS,
    )
}

fn option_names(cmd: &clap::Command, not_options: &[(&str, &str)]) -> Vec<String> {
    flags(cmd)
        .into_iter()
        .filter(|(n, _)| !not_options.iter().any(|(x, _)| x == n))
        .map(|(n, _)| n.replace('-', "_"))
        .collect()
}
