//! `delan.train` and `delan.online`: keyword arguments are the options of delan-core's
//! [`TrainRequest`] and delan-control's [`OnlineRequest`], the types `delan train` and
//! `delan online` build from their flags, so Python and the command line read the same
//! names, defaults, help and checks. The package's Python wrappers (`delan/__init__.py`)
//! give the functions their signatures and help from [`train_options`] / [`online_options`]
//! and pass the options as one JSON object.
use crate::data::Dataset;
use crate::errors::value_error;
use crate::model::Model;
use delan_control::request::OnlineRequest;
use delan_core::learners::FitControl;
use delan_core::request::{self, DefaultTest, OptionDoc, TrainRequest};
use delan_core::train::EpochInfo;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{RecvTimeoutError, TryRecvError};
use std::sync::Arc;
use std::time::Duration;

/// Options of the CLI that have no meaning for a call from Python (the dataset is an
/// argument, the model is returned, the result is a dict), with what to do instead.
const TRAIN_NOT_OPTIONS: [(&str, &str); 4] = [
    ("data", "pass the Dataset as the first argument"),
    ("out", "call Model.save(dir) on the result"),
    ("force", "call Model.save(dir, force=True)"),
    ("json", "the result is Model.result"),
];
const ONLINE_NOT_OPTIONS: [(&str, &str); 1] = [("json", "the result is the returned dict")];

/// The options object `json` (the wrapper's `json.dumps` of the keyword arguments), without
/// the options given as None (None is "the default", as if not given); the CLI-only flags
/// are a `ValueError` saying what to do instead.
fn options(
    what: &str,
    json: &str,
    not_options: &[(&str, &str)],
) -> PyResult<serde_json::Map<String, serde_json::Value>> {
    let value: serde_json::Value =
        serde_json::from_str(json).map_err(|e| value_error(format!("{what}: {e}")))?;
    let serde_json::Value::Object(mut map) = value else {
        return Err(value_error(format!(
            "{what}: the options must be an object"
        )));
    };
    map.retain(|_, v| !v.is_null());
    for key in map.keys() {
        if let Some((_, instead)) = not_options.iter().find(|(n, _)| n == key) {
            return Err(value_error(format!(
                "{what}: '{key}' is not an option here: {instead}"
            )));
        }
    }
    Ok(map)
}

/// A request error as a `ValueError` naming the function.
fn request_error(what: &str, e: impl std::fmt::Display) -> PyErr {
    value_error(format!("{what}: {e}"))
}

/// Every option of `docs` as name -> {"default": ..., "help": ...}, the defaults those of
/// `defaults` (the request's `Default`).
fn describe<'py>(
    py: Python<'py>,
    docs: &[OptionDoc],
    defaults: serde_json::Value,
) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    for o in docs {
        let d = PyDict::new(py);
        d.set_item("default", crate::to_py(py, &defaults[o.name])?)?;
        d.set_item("help", o.help)?;
        out.set_item(o.name, d)?;
    }
    Ok(out)
}

/// The callback's `metrics` dict: epoch (or a baseline's step) of epochs, the loss and the
/// validation MSE (None where there is none).
fn metrics<'py>(
    py: Python<'py>,
    epoch: usize,
    epochs: usize,
    loss: Option<f64>,
    validation_mse: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let m = PyDict::new(py);
    m.set_item("epoch", epoch)?;
    m.set_item("epochs", epochs)?;
    m.set_item("loss", loss)?;
    m.set_item("validation_mse", validation_mse)?;
    Ok(m)
}

/// Trains a model on `dataset` as `delan train` does, with the options of a training
/// request (`model=`, `prior=`, `width=`, `epochs=`, `seed=`, `dtype=`, `val_tail=`,
/// `model_config={...}` for a baseline kind's settings, ...; listed below with their
/// defaults). Without `test=`/`test_tail=`/`train_count=` every trajectory trains.
/// `callback(epoch, metrics)` is called every `callback_every` epochs and at the last one
/// (`metrics`: epoch, epochs, loss, validation_mse or None); returning False stops training
/// (the best validated weights are kept, as under early stopping). A baseline kind (gpr,
/// svr, lwpr, rne-residual) has no epochs: the callback is called at each step of its fit
/// (a GP: each joint's hyperparameter search, then each joint's factorisation) with
/// `epoch`/`epochs` its steps and loss None, and returning False ends the fit without a
/// model (a RuntimeError). The GIL is released while training; Ctrl-C stops any kind
/// within an epoch or a block of a factorisation and raises KeyboardInterrupt.
#[pyfunction]
#[pyo3(signature = (dataset, callback=None, callback_every=1, options="{}"))]
pub fn train(
    py: Python<'_>,
    dataset: &Dataset,
    callback: Option<Py<PyAny>>,
    callback_every: usize,
    options: &str,
) -> PyResult<Model> {
    if callback_every == 0 {
        return Err(value_error("callback_every must be at least 1"));
    }
    let registry = crate::registry();
    let given = self::options("delan.train", options, &TRAIN_NOT_OPTIONS)?;
    let req = TrainRequest::from_options(&given).map_err(|e| request_error("delan.train", e))?;
    // request::train checks it again; here its errors carry delan.train's name, as
    // from_options' do, before the GIL is released.
    req.validate()
        .map_err(|e| request_error("delan.train", e))?;
    let data = &dataset.inner;
    let control = FitControl::new();
    let has_callback = callback.is_some();
    // The networks report each epoch through on_epoch; the other kinds only count steps.
    let is_network = !matches!(req.model, delan_core::ModelName::Kind(_));
    // The training runs in a thread of its own; this one, the GIL released between looks,
    // checks for Ctrl-C every 20 ms (a KeyboardInterrupt cancels the run through `control`)
    // and calls the callback: at each due epoch the worker waits for its answer, and a
    // baseline's steps are read off `control`.
    let (epochs_tx, epochs_rx) = std::sync::mpsc::channel::<EpochInfo>();
    let (answer_tx, answer_rx) = std::sync::mpsc::channel::<bool>();
    let mut stop: Option<PyErr> = None;
    let mut stopped_by_callback = false;
    // The receiver is waited on with the GIL released: a Mutex makes it Sync for that.
    let epochs_rx = std::sync::Mutex::new(epochs_rx);
    let (req_ref, control_ref) = (&req, &control);
    let trained = std::thread::scope(|scope| {
        let worker = scope.spawn(move || {
            request::train_with(
                req_ref,
                data,
                registry,
                DefaultTest::Nothing,
                &mut |e| {
                    if !has_callback || (e.epoch % callback_every != 0 && e.epoch != e.epochs) {
                        return true;
                    }
                    epochs_tx.send(e.clone()).is_ok() && answer_rx.recv().unwrap_or(false)
                },
                control_ref,
            )
        });
        let call = |py: Python<'_>, epoch: usize, m: &Bound<'_, PyDict>| -> PyResult<bool> {
            let Some(cb) = &callback else { return Ok(true) };
            let r = cb.call1(py, (epoch, m))?;
            let r = r.bind(py);
            // None (a callback that only reports) goes on.
            Ok(r.is_none() || r.is_truthy()?)
        };
        let mut seen_step = 0;
        loop {
            match py.detach(|| {
                let rx = epochs_rx.lock().expect("only this thread locks it");
                rx.recv_timeout(Duration::from_millis(20))
            }) {
                Ok(e) => {
                    let go_on = stop.is_none()
                        && metrics(py, e.epoch, e.epochs, Some(e.loss), e.validation_mse)
                            .and_then(|m| call(py, e.epoch, &m))
                            .unwrap_or_else(|err| {
                                stop = Some(err);
                                false
                            });
                    let _ = answer_tx.send(go_on);
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            if stop.is_none() {
                if let Err(interrupt) = py.check_signals() {
                    stop = Some(interrupt);
                    control.cancel();
                }
            }
            let finished = worker.is_finished();
            if finished {
                // Its last epoch may still sit in the channel: answer it so nothing waits.
                while epochs_rx
                    .lock()
                    .expect("only this thread locks it")
                    .try_recv()
                    .is_ok()
                {
                    let _ = answer_tx.send(false);
                }
            }
            // A baseline's steps, as far as they got (the networks report through the
            // channel above); the last step is always reported, as a network's last epoch.
            let (done, total) = control.progress();
            if has_callback
                && !is_network
                && stop.is_none()
                && !stopped_by_callback
                && done != seen_step
            {
                seen_step = done;
                let go_on = metrics(py, done, total, None, None)
                    .and_then(|m| call(py, done, &m))
                    .unwrap_or_else(|err| {
                        stop = Some(err);
                        false
                    });
                // After the fit's end, a False changes nothing.
                if !go_on && !finished {
                    stopped_by_callback = stop.is_none();
                    control.cancel();
                }
            }
            if finished {
                break;
            }
        }
        py.detach(|| worker.join())
    });
    let trained = match trained {
        Ok(t) => t,
        Err(panic) => std::panic::resume_unwind(panic),
    };
    if let Some(err) = stop {
        return Err(err);
    }
    if stopped_by_callback {
        if let Err(delan_core::Error::Cancelled) = &trained {
            return Err(pyo3::exceptions::PyRuntimeError::new_err(
                "delan.train: the callback stopped the fit; a baseline kind has no model \
                 until its fit ends",
            ));
        }
    }
    let mut t = trained.map_err(crate::errors::from_core)?;
    t.meta["data"] = serde_json::json!(dataset.source);
    Ok(Model {
        inner: t.model,
        normalisation: t.normalisation,
        meta: t.meta,
        result: Some(t.result),
    })
}

/// Runs `delan online` (the 500 Hz control loop with online learning on a simulated robot)
/// with keyword arguments as its options (`robot=`, `model=`, `iterations=`, `clock=`, ...)
/// and returns the report `delan online --json` prints. The GIL is released while it runs.
#[pyfunction]
#[pyo3(signature = (options="{}"))]
pub fn online<'py>(py: Python<'py>, options: &str) -> PyResult<Bound<'py, PyAny>> {
    let catalog = crate::catalog();
    let given = self::options("delan.online", options, &ONLINE_NOT_OPTIONS)?;
    let req = OnlineRequest::from_options(&given).map_err(|e| request_error("delan.online", e))?;
    // The run goes on in a thread of its own while this one, the GIL released between
    // looks, checks for Ctrl-C every 20 ms: a KeyboardInterrupt sets the run's cancel flag,
    // which stops it within a control step or an epoch.
    let flag = Arc::new(AtomicBool::new(false));
    let cancel = flag.clone();
    let (tx, rx) = std::sync::mpsc::channel();
    let worker = std::thread::Builder::new()
        .name("delan-online".into())
        .spawn(move || {
            let hooks = delan_control::Hooks {
                cancel: Some(cancel),
                ..Default::default()
            };
            let _ = tx.send(req.run_with(catalog, hooks));
        })
        .map_err(|e| value_error(format!("delan.online: cannot start the run: {e}")))?;
    let outcome = loop {
        py.detach(|| std::thread::sleep(Duration::from_millis(20)));
        match rx.try_recv() {
            Ok(out) => break out,
            Err(TryRecvError::Empty) => {
                if let Err(interrupt) = py.check_signals() {
                    flag.store(true, Ordering::Relaxed);
                    // The run stops soon; wait for it so nothing outlives the call.
                    let _ = py.detach(|| worker.join());
                    return Err(interrupt);
                }
            }
            Err(TryRecvError::Disconnected) => {
                let _ = worker.join();
                return Err(value_error(
                    "delan.online: the run's thread ended without a result",
                ));
            }
        }
    };
    let _ = py.detach(|| worker.join());
    let (_, report) = outcome.map_err(crate::errors::from_control)?;
    crate::to_py(
        py,
        &serde_json::to_value(&report).map_err(|e| value_error(e.to_string()))?,
    )
}

/// The options `delan.train` takes: name -> {"default", "help"} (delan-core's
/// `TrainRequest`, the `delan train` flags with `_` for `-`).
#[pyfunction]
pub fn train_options(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    describe(py, TrainRequest::OPTIONS, TrainRequest::default().to_json())
}

/// The options `delan.online` takes: name -> {"default", "help"} (delan-control's
/// `OnlineRequest`, the `delan online` flags with `_` for `-`).
#[pyfunction]
pub fn online_options(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let defaults =
        serde_json::to_value(OnlineRequest::default()).map_err(|e| value_error(e.to_string()))?;
    describe(py, OnlineRequest::OPTIONS, defaults)
}
