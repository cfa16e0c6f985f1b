//! `delan._delan`: the Python extension of the `delan` package (PyO3, numpy arrays in and
//! out). It exposes what the `delan` command line does, through the same code: datasets
//! (`.npz`, `.mcap`, CSV logs, arrays), training and online runs whose keyword arguments are
//! the options of the requests the CLI's flags build (delan-core's `TrainRequest`,
//! delan-control's `OnlineRequest`), the CLI's checkpoints both ways, the models' batch and
//! real-time predictions, the rigid-body simulator and the online-learning run.
//!
//! Priors are written in Rust (a prior defined in Python is out of scope); see
//! `examples/custom_prior.rs` for one registered from a crate of your own.
use pyo3::prelude::*;

mod arrays;
mod data;
mod errors;
mod model;
mod sim;
mod train;

/// The catalog the shipped `delan` binary uses ([`delan_control::Catalog::builtin`]): every
/// shipped prior, model kind and robot, built once.
pub(crate) fn catalog() -> &'static delan_control::Catalog {
    static CATALOG: std::sync::OnceLock<delan_control::Catalog> = std::sync::OnceLock::new();
    CATALOG.get_or_init(delan_control::Catalog::builtin)
}

/// The catalog's priors and model kinds.
pub(crate) fn registry() -> &'static delan_core::Registry {
    &catalog().registry
}

/// A serde value as the Python object `json.loads` makes of it (dicts, lists, floats,
/// ints, str, None): floats pass through their shortest decimal form, so they arrive exact.
pub(crate) fn to_py<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(v).map_err(|e| errors::value_error(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}

/// The extension module.
#[pymodule]
fn _delan(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // The CLI's default of one kernel thread (`--threads 1`, fastest on a shared machine and
    // what makes Python and CLI runs equal), unless the environment says otherwise: candle
    // reads it when the first tensor is made, so it is set before any.
    // A count the user set is held to the CLI's bound (the bounds table), refused as the
    // CLI refuses it: 2000 threads on 2 cores made a 0.3 s training take minutes.
    match std::env::var_os("RAYON_NUM_THREADS") {
        Some(v) if !v.is_empty() => {
            let v = v.to_string_lossy();
            delan_core::bounds::parse_thread_count(&v).map_err(|e| {
                pyo3::exceptions::PyValueError::new_err(format!("RAYON_NUM_THREADS={v}: {e}"))
            })?;
        }
        _ => std::env::set_var("RAYON_NUM_THREADS", "1"),
    }
    // The crate's version is the package's (pyproject.toml and the workspace say 0.1.0).
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<data::Dataset>()?;
    m.add_class::<model::Model>()?;
    m.add_class::<model::Predictor>()?;
    m.add_class::<sim::Robot>()?;
    m.add_function(wrap_pyfunction!(train::train, m)?)?;
    m.add_function(wrap_pyfunction!(train::online, m)?)?;
    m.add_function(wrap_pyfunction!(train::train_options, m)?)?;
    m.add_function(wrap_pyfunction!(train::online_options, m)?)?;
    m.add_function(wrap_pyfunction!(model::load, m)?)?;
    m.add_function(wrap_pyfunction!(model::_model_from_files, m)?)?;
    m.add_function(wrap_pyfunction!(data::_dataset_from_state, m)?)?;
    m.add_function(wrap_pyfunction!(priors, m)?)?;
    m.add_function(wrap_pyfunction!(model_kinds, m)?)?;
    Ok(())
}

/// `out[name] = {"about": about, "settings": settings}`: one entry of [`priors`] and
/// [`model_kinds`].
fn describe<'py>(
    out: &Bound<'py, pyo3::types::PyDict>,
    name: &str,
    about: &str,
    settings: Bound<'py, PyAny>,
) -> PyResult<()> {
    let d = pyo3::types::PyDict::new(out.py());
    d.set_item("about", about)?;
    d.set_item("settings", settings)?;
    out.set_item(name, d)
}

/// The registered priors (what `prior=` takes): name -> {"about": what it is, "settings":
/// its default settings, the object `prior_config=` is merged over}.
#[pyfunction]
fn priors(py: Python<'_>) -> PyResult<Bound<'_, pyo3::types::PyDict>> {
    let out = pyo3::types::PyDict::new(py);
    for e in registry().entries() {
        describe(&out, e.name, e.about, to_py(py, &(e.default_config)())?)?;
    }
    Ok(out)
}

/// The model kinds `model=` takes: delan, ffnn and the registered baseline kinds, each name
/// -> {"about", "settings"} (a kind's default settings, what `model_config=` is merged
/// over; None for delan and ffnn, which take the network options and `prior=`).
#[pyfunction]
fn model_kinds(py: Python<'_>) -> PyResult<Bound<'_, pyo3::types::PyDict>> {
    let out = pyo3::types::PyDict::new(py);
    for (name, about) in [
        (
            "delan",
            "a Deep Lagrangian Network with a prior (prior=, prior_config=)",
        ),
        ("ffnn", "the feed-forward network baseline"),
    ] {
        describe(&out, name, about, py.None().into_bound(py))?;
    }
    for e in registry().model_entries() {
        describe(&out, e.name, e.about, to_py(py, &(e.default_config)())?)?;
    }
    Ok(out)
}
