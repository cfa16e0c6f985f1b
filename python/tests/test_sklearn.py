"""delan.sklearn: the estimators in scikit-learn's model selection and pipelines, and on
their own without scikit-learn."""
import pickle
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import delan
from conftest import DATA

from delan.sklearn import DelanRegressor, NotFittedError, Regressor

try:
    from sklearn.base import clone
    from sklearn.metrics import r2_score
    from sklearn.model_selection import KFold, cross_val_score
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import FunctionTransformer

    HAVE_SKLEARN = True
except ImportError:
    HAVE_SKLEARN = False
# The estimators in scikit-learn's machinery need it; the last test, which hides it, does not.
needs_sklearn = pytest.mark.skipif(not HAVE_SKLEARN, reason="scikit-learn is not installed (pip install scikit-learn)")


@pytest.fixture(scope="module")
def xy():
    ds = delan.Dataset.from_npz(DATA)
    return np.hstack([ds.q, ds.qd, ds.qdd]), ds.tau


@needs_sklearn
def test_cross_val_score_on_the_character_data(xy):
    X, y = xy
    # Contiguous folds (no shuffling): a time series is never split at random.
    scores = cross_val_score(DelanRegressor(epochs=200), X, y, cv=KFold(3))
    print(f"cross_val_score(DelanRegressor(epochs=200), X, y, cv=KFold(3)) on {X.shape[0]} samples: {scores!r}, mean R^2 {scores.mean():.4f}")
    assert scores.shape == (3,) and np.all(np.isfinite(scores))
    # Better than predicting each fold's mean torque.
    assert scores.mean() > 0, scores


@needs_sklearn
def test_fit_predict_score_and_params(xy):
    X, y = xy
    est = DelanRegressor(epochs=5, width=16, dtype="f64", seed=2, prior="energy")
    assert "prior" in est.get_params() and "model" not in est.get_params()
    assert est.get_params()["epochs"] == 5 and est.get_params()["lr"] is None
    assert repr(est) == "DelanRegressor(dtype='f64', epochs=5, prior='energy', seed=2, width=16)"
    with pytest.raises(NotFittedError):
        est.predict(X)
    assert est.fit(X[:600], y[:600]) is est
    pred = est.predict(X[600:900])
    assert pred.shape == (300, 2)
    # score is sklearn's R^2, and predict is the trained model's inverse dynamics.
    assert est.score(X[600:900], y[600:900]) == pytest.approx(r2_score(y[600:900], pred), rel=1e-12)
    n = 2
    np.testing.assert_array_equal(pred, est.model_.inverse(X[600:900, :n], X[600:900, n : 2 * n], X[600:900, 2 * n :]))
    # The same as delan.train on the rows as one trajectory.
    one = delan.Dataset.from_arrays(X[:600, :n], X[:600, n : 2 * n], y[:600], qdd=X[:600, 2 * n :])
    ref = delan.train(one, epochs=5, width=16, dtype="f64", seed=2, prior="energy")
    np.testing.assert_array_equal(pred, ref.inverse(X[600:900, :n], X[600:900, n : 2 * n], X[600:900, 2 * n :]))
    # set_params, clone and pickling, as for any estimator.
    assert est.set_params(epochs=3).epochs == 3
    c = clone(est)
    assert c.get_params() == est.get_params() and not hasattr(c, "model_")
    back = pickle.loads(pickle.dumps(est))
    np.testing.assert_array_equal(back.predict(X[600:900]), pred)
    with pytest.raises(ValueError, match="columns"):
        est.predict(X[:, :3])
    with pytest.raises(ValueError, match="y must be"):
        DelanRegressor(epochs=1).fit(X[:50], y[:50, :1])
    with pytest.raises(ValueError, match="y must be"):
        DelanRegressor(epochs=1).fit(X[:50], y[:50, 0])
    with pytest.raises(TypeError, match="widht"):
        DelanRegressor(widht=3)


@needs_sklearn
def test_fit_mode_is_the_fit_option(xy):
    X, y = xy
    est = DelanRegressor(epochs=2, width=8, dtype="f64", prior="hamiltonian", fit_mode="combined").fit(X[:300], y[:300])
    assert est.model_.result["training"]["fit"] == "combined"


@needs_sklearn
def test_generic_regressor_and_pipeline(xy):
    X, y = xy
    gpr = Regressor(model="gpr", model_config={"fit": {"hyper_subset": 50, "max_iters": 5}})
    gpr.fit(X[:400], y[:400])
    assert gpr.model_.kind == "gpr" and gpr.predict(X[400:450]).shape == (50, 2)
    ffnn = Regressor(model="ffnn", epochs=2, width=8)
    pipe = Pipeline([("identity", FunctionTransformer()), ("reg", ffnn)])
    pipe.set_params(reg__epochs=3)
    pipe.fit(X[:400], y[:400])
    assert pipe.named_steps["reg"].model_.result["epochs"] == 3
    assert np.isfinite(pipe.score(X[400:600], y[400:600]))


def test_without_sklearn_the_module_still_imports_and_fits():
    # scikit-learn hidden from a fresh interpreter: the module imports, says so, and the
    # estimators fit, predict, score and take parameters on their own.
    code = textwrap.dedent(
        f"""
        import sys
        sys.modules["sklearn"] = None
        import numpy as np
        import delan, delan.sklearn as s
        assert not s.HAVE_SKLEARN
        ds = delan.Dataset.from_npz({str(DATA)!r})
        X, y = np.hstack([ds.q, ds.qd, ds.qdd])[:400], ds.tau[:400]
        est = s.DelanRegressor(epochs=2, width=8).set_params(seed=1)
        assert est.get_params()["seed"] == 1
        print(repr(est), est.fit(X, y).score(X, y))
        try:
            s.Regressor().predict(X)
        except s.NotFittedError as e:
            print("not fitted:", e)
        """
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "DelanRegressor(epochs=2, seed=1, width=8)" in p.stdout and "not fitted" in p.stdout
