"""Deep Lagrangian Networks: learned inverse dynamics with the Euler-Lagrange equation built in.

The Python face of the ``delan`` command line, through the same Rust code: numpy arrays in and
out, the CLI's checkpoints both ways. ``train`` and ``online`` take the options of the very
request types the ``delan train`` / ``delan online`` flags build, as keyword arguments with
their defaults and help (``help(delan.train)``; ``delan.train_options()`` lists them).

    import delan
    ds = delan.Dataset.from_npz("data/character_data.npz")
    train, test = ds.split(test=["e", "q", "v"])
    model = delan.train(train, epochs=200, width=64, seed=0)
    tau = model.inverse(test.q, test.qd, test.qdd)
    model.save("ck")                     # what `delan eval --checkpoint ck` reads
    same = delan.load("ck")

Priors are written in Rust: a prior defined in Python is out of scope. Register one from a
crate of your own (see examples/custom_prior.rs in the repository) and build the package
against it.

Models and datasets pickle (``pickle``, ``copy.deepcopy``, Ray and joblib workers): a model
as its checkpoint's bytes, a dataset as its values, both bit for bit. ``delan.sklearn`` has
scikit-learn estimators (``DelanRegressor``, ``Regressor``).

Errors are ``ValueError`` for values, shapes and settings, ``OSError`` for files, with the
command line's messages. Tensor kernels run on one thread (the CLI's ``--threads 1``) unless
RAYON_NUM_THREADS is set before ``import delan``.
"""
import inspect as _inspect
import json as _json
import os as _os

from . import _delan
from ._delan import __version__
from ._delan import (
    Dataset,
    Model,
    Predictor,
    load,
    model_kinds,
    online_options,
    priors,
    train_options,
)
from . import sim


def _plain(value):
    """A keyword value json cannot encode as itself: numpy scalars and arrays, paths."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, _os.PathLike):
        return _os.fspath(value)
    raise TypeError(f"{value!r} ({type(value).__name__}) is not an option value")


def _encode(what, options):
    try:
        return _json.dumps(options, default=_plain, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what}: {e}") from None


def _document(fn, native, head, options):
    """Gives ``fn`` the signature and help of its options (name, default, what it does)."""
    params = list(head)
    lines = [native.__doc__ or "", "", "Options (keyword only):"]
    for name, o in options.items():
        params.append(_inspect.Parameter(name, _inspect.Parameter.KEYWORD_ONLY, default=o["default"]))
        lines.append(f"    {name} = {o['default']!r}: {o['help']}")
    fn.__signature__ = _inspect.Signature(params)
    fn.__doc__ = "\n".join(lines)
    return fn


def _restore_model(files):
    """A pickled Model: its checkpoint's files (name -> bytes), checked and loaded."""
    return _delan._model_from_files(files)


def _restore_dataset(state):
    """A pickled Dataset: its trajectories' values as float64 bytes, validated."""
    return _delan._dataset_from_state(state)


def train(dataset, callback=None, callback_every=1, **options):
    return _delan.train(dataset, callback, callback_every, _encode("delan.train", options))


def online(**options):
    return _delan.online(_encode("delan.online", options))


_P = _inspect.Parameter
_document(
    train,
    _delan.train,
    [
        _P("dataset", _P.POSITIONAL_OR_KEYWORD),
        _P("callback", _P.POSITIONAL_OR_KEYWORD, default=None),
        _P("callback_every", _P.POSITIONAL_OR_KEYWORD, default=1),
    ],
    train_options(),
)
_document(online, _delan.online, [], online_options())
del _P

__all__ = [
    "__version__",
    "Dataset",
    "Model",
    "Predictor",
    "load",
    "model_kinds",
    "online",
    "online_options",
    "priors",
    "sim",
    "train",
    "train_options",
]
