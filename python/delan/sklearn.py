"""scikit-learn estimators over ``delan.train``: inverse dynamics as a regression.

    from delan.sklearn import DelanRegressor
    from sklearn.model_selection import KFold, cross_val_score
    X = np.hstack([ds.q, ds.qd, ds.qdd])          # (N, 3 n_dof): q, qd, qdd columns
    y = ds.tau                                     # (N, n_dof)
    cross_val_score(DelanRegressor(epochs=200), X, y, cv=KFold(3))

``X`` holds the joint positions, velocities and accelerations side by side, ``[q, qd, qdd]``
(3 n_dof columns, n_dof = X.shape[1] / 3); ``y`` the torques tau (n_dof columns; delan's
models have at least two joints). ``predict`` is the learned inverse dynamics, ``score`` the R^2 of
scikit-learn's ``RegressorMixin`` (averaged uniformly over joints).

**A flat X has no trajectory boundaries**: ``fit`` trains on its rows as one trajectory, in
the order given. Nothing in training depends on neighbouring rows (qd and qdd are given, not
estimated); the dataset's check of qd against dq/dt, though, runs over the joins between the
motions a flat X may concatenate and can warn there (a UserWarning naming trajectory 'X')
about nothing but those joins. The options that split by trajectory cannot see any: ``val_count`` would
hold out the only trajectory (use ``val_tail=F``, the last fraction F of the rows, for
early stopping), and the split options ``test``, ``test_tail``, ``train_count`` and
``learned_joints`` are not parameters here (splitting is scikit-learn's business). These
are time series: pass a splitter that keeps folds contiguous (``KFold(3)`` without
shuffling, ``TimeSeriesSplit``), never a random one, or neighbouring samples of one motion
land on both sides of a split.

The parameters are ``delan.train``'s options, each defaulting to None, "the training
request's default" (listed in each class's help), so ``get_params``, ``set_params``,
``clone`` and ``repr`` behave as for any scikit-learn estimator. One is renamed: the option
``fit`` (which dynamics the loss scores) is ``fit_mode`` here, since ``fit`` is the method.
After ``fit``, ``model_`` is the trained ``delan.Model`` (``decompose``, ``save``, ...).

With scikit-learn installed (``pip install scikit-learn``) the estimators subclass its
``BaseEstimator`` and ``RegressorMixin`` and work in ``cross_val_score``, ``GridSearchCV``
and ``Pipeline``. Without it this module still imports and the estimators still ``fit``,
``predict``, ``score``, ``get_params`` and ``set_params`` on their own, but they are not
scikit-learn estimators (no ``clone``, no model selection): ``HAVE_SKLEARN`` says which.
"""
import inspect as _inspect

import numpy as _np

import delan as _delan

try:
    from sklearn.base import BaseEstimator as _BaseEstimator
    from sklearn.base import RegressorMixin as _RegressorMixin
    from sklearn.exceptions import NotFittedError

    HAVE_SKLEARN = True
except ImportError:
    HAVE_SKLEARN = False

    class NotFittedError(ValueError, AttributeError):
        """An estimator used before ``fit`` (scikit-learn's own, when it is installed)."""

    class _BaseEstimator:
        """What this module needs of scikit-learn's BaseEstimator when it is not installed:
        parameters from the constructor's signature."""

        @classmethod
        def _get_param_names(cls):
            sig = _inspect.signature(cls.__init__)
            return sorted(p for p in sig.parameters if p != "self")

        def get_params(self, deep=True):
            return {name: getattr(self, name) for name in self._get_param_names()}

        def set_params(self, **params):
            names = self._get_param_names()
            for name, value in params.items():
                if name not in names:
                    raise ValueError(f"invalid parameter {name!r} for {type(self).__name__}; valid: {names}")
                setattr(self, name, value)
            return self

        def __repr__(self):
            given = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items() if v is not None)
            return f"{type(self).__name__}({given})"

    class _RegressorMixin:
        """scikit-learn's RegressorMixin.score when it is not installed: R^2, averaged
        uniformly over outputs, 1.0 (0.0) for a constant output predicted exactly (not)."""

        def score(self, X, y, sample_weight=None):
            y = _np.asarray(y, dtype=float)
            pred = _np.asarray(self.predict(X), dtype=float)
            w = _np.ones(len(y)) if sample_weight is None else _np.asarray(sample_weight, dtype=float)
            mean = _np.average(y, axis=0, weights=w)
            ss_res = (w[:, None] * (y - pred) ** 2).sum(axis=0)
            ss_tot = (w[:, None] * (y - mean) ** 2).sum(axis=0)
            r2 = _np.where(ss_tot > 0, 1 - ss_res / _np.where(ss_tot > 0, ss_tot, 1), _np.where(ss_res == 0, 1.0, 0.0))
            return float(r2.mean())


# Training options that split a dataset by trajectory: a flat X has one (the module's help
# says what to do instead).
_NOT_PARAMETERS = ("test", "test_tail", "train_count", "learned_joints")
# Options whose names an estimator's methods take: parameter name -> option name.
_RENAMED = {"fit_mode": "fit"}


def _parameters(exclude):
    """(parameter name, option name, default, help) of every training option kept."""
    to_param = {v: k for k, v in _RENAMED.items()}
    out = []
    for name, o in _delan.train_options().items():
        if name in _NOT_PARAMETERS or name in exclude:
            continue
        out.append((to_param.get(name, name), name, o["default"], o["help"]))
    return out


def _split(X, n=None):
    """X as (q, qd, qdd), each (N, n_dof); a ValueError for another shape."""
    X = _np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[1] == 0 or X.shape[1] % 3 != 0:
        raise ValueError(f"X must be (N, 3 n_dof) columns [q, qd, qdd], got shape {X.shape}")
    k = X.shape[1] // 3
    if n is not None and k != n:
        raise ValueError(f"X has {X.shape[1]} columns, the model was fitted on {3 * n} (3 x {n} joints)")
    return X[:, :k], X[:, k : 2 * k], X[:, 2 * k :]


class _Estimator(_RegressorMixin, _BaseEstimator):
    """The shared fit/predict of the estimators; subclasses set ``_fixed`` (options they
    pass whatever the parameters say) and get their constructor from ``_define``."""

    _fixed = {}
    _params = ()

    def _options(self):
        """The training options: every parameter that is not None, and the fixed ones."""
        opts = {}
        for param, option, _, _ in self._params:
            value = getattr(self, param)
            if value is not None:
                opts[option] = value
        opts.update(self._fixed)
        return opts

    def fit(self, X, y):
        """Trains on the rows of X ([q, qd, qdd]) and y (tau) as one trajectory; returns self."""
        q, qd, qdd = _split(X)
        tau = _np.asarray(y, dtype=float)
        n = q.shape[1]
        if tau.ndim != 2 or tau.shape[1] != n or len(tau) != len(q):
            raise ValueError(f"y must be (N, {n}) torques for X of {len(q)} rows and {3 * n} columns, got shape {tau.shape}")
        data = _delan.Dataset.from_arrays(q, qd, tau, qdd=qdd, labels=["X"])
        self.model_ = _delan.train(data, **self._options())
        self.n_dof_ = n
        self.n_features_in_ = 3 * n
        return self

    def predict(self, X):
        """tau of the rows of X ([q, qd, qdd]), (N, n_dof)."""
        if not hasattr(self, "model_"):
            raise NotFittedError(f"this {type(self).__name__} is not fitted yet: call fit(X, y) first")
        q, qd, qdd = _split(X, self.n_dof_)
        return self.model_.inverse(q, qd, qdd)

    def __sklearn_tags__(self):
        # Several joints are several outputs.
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        return tags

    def _more_tags(self):
        # The same for scikit-learn before 1.6.
        return {"multioutput": True}


def _define(name, doc, exclude, fixed):
    """An estimator class whose constructor takes the training options as keywords."""
    params = _parameters(exclude)
    names = [p for p, _, _, _ in params]

    def __init__(self, **kwargs):
        unknown = sorted(set(kwargs) - set(names))
        if unknown:
            raise TypeError(f"{name}() got unexpected parameters {unknown}; its parameters: {names}")
        # scikit-learn's rule: the constructor stores its parameters as given, nothing else.
        for p in names:
            setattr(self, p, kwargs.get(p))

    P = _inspect.Parameter
    __init__.__signature__ = _inspect.Signature(
        [P("self", P.POSITIONAL_OR_KEYWORD)] + [P(p, P.KEYWORD_ONLY, default=None) for p in names]
    )
    lines = [doc, "", "Parameters (keyword only; None is the training request's default, shown):"]
    for param, option, default, help_ in params:
        also = f" (the option `{option}`)" if param != option else ""
        lines.append(f"    {param} = None -> {default!r}{also}: {help_}")
    __init__.__doc__ = "\n".join(lines)
    cls = type(name, (_Estimator,), {"__init__": __init__, "__doc__": __init__.__doc__, "_params": tuple(params), "_fixed": dict(fixed), "__module__": __name__})
    cls.__qualname__ = name
    __init__.__qualname__ = f"{name}.__init__"
    return cls


DelanRegressor = _define(
    "DelanRegressor",
    "A Deep Lagrangian Network (delan.train(model='delan')) as a scikit-learn regressor: "
    "X = [q, qd, qdd] (3 n_dof columns), y = tau (n_dof), the rows as one trajectory "
    "(see the module's help).",
    exclude=("model", "model_config"),
    fixed={"model": "delan"},
)

Regressor = _define(
    "Regressor",
    "Any model kind delan.train fits (model='delan', 'ffnn', 'gpr', 'svr', 'lwpr', ...; "
    "delan.model_kinds()) with its prior or settings, as a scikit-learn regressor: X = [q, "
    "qd, qdd] (3 n_dof columns), y = tau (n_dof), the rows as one trajectory (see the "
    "module's help).",
    exclude=(),
    fixed={},
)

__all__ = ["DelanRegressor", "HAVE_SKLEARN", "NotFittedError", "Regressor"]
