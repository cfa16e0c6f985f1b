"""Deep Lagrangian Networks: learned inverse dynamics with the Euler-Lagrange equation built in.

The Python face of the ``delan`` command line, through the same Rust code: numpy arrays in and
out, the CLI's checkpoints both ways, the CLI's ``train`` and ``online`` flags as keyword
arguments.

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

Errors are ``ValueError`` for values, shapes and settings, ``OSError`` for files, with the
command line's messages. Tensor kernels run on one thread (the CLI's ``--threads 1``) unless
RAYON_NUM_THREADS is set before ``import delan``.
"""
from . import _delan
from ._delan import __version__
from ._delan import (
    Dataset,
    Model,
    Predictor,
    load,
    model_kinds,
    online,
    online_options,
    priors,
    train,
    train_options,
)
from . import sim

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
