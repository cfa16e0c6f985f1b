"""Habits of the ecosystem (issue 31, item 7): the package behaving as numpy, pickle and
scikit-learn users expect, each test against an independent reference."""
import copy
import pickle

import numpy as np
import pytest

import delan
from conftest import DATA, ROOT


@pytest.fixture(scope="module")
def data():
    return delan.Dataset.from_npz(DATA)


@pytest.fixture(scope="module")
def split(data):
    return data.split(test=["e", "q", "v"])


@pytest.fixture(scope="module")
def gpr(data):
    _, one = data.split(test=["a"])
    return delan.train(one, model="gpr", model_config={"fit": {"hyper_subset": 50, "max_iters": 5}})


@pytest.fixture(scope="module")
def ffnn(split):
    return delan.train(split[0], model="ffnn", epochs=2, width=8)


def max_diff(a, b):
    return float(np.max(np.abs(a - b)))


@pytest.mark.parametrize("kind", ["delan-f32", "delan-f64", "friction", "gpr", "ffnn"])
def test_pickled_models_predict_exactly_alike(kind, split, gpr, ffnn):
    train, test = split
    model = {
        "delan-f32": lambda: delan.train(train, epochs=2, width=16, dtype="f32", seed=1),
        "delan-f64": lambda: delan.train(train, epochs=2, width=16, dtype="f64", seed=1),
        "friction": lambda: delan.train(train, epochs=1, width=8, dtype="f64", prior="friction"),
        "gpr": lambda: gpr,
        "ffnn": lambda: ffnn,
    }[kind]()
    tau = model.inverse(test.q, test.qd, test.qdd)
    for again in (pickle.loads(pickle.dumps(model)), copy.deepcopy(model), copy.copy(model)):
        assert again is not model
        d = max_diff(again.inverse(test.q, test.qd, test.qdd), tau)
        print(f"{kind}: max |tau_pickled - tau| = {d!r}")
        assert d == 0.0
        assert again.config == model.config and again.result == model.result
        assert again.kind == model.kind and again.dtype == model.dtype
        if model.kind == "delan":
            for k, v in model.decompose(test.q, test.qd, test.qdd).items():
                assert max_diff(again.decompose(test.q, test.qd, test.qdd)[k], v) == 0.0, k


def test_a_pickled_model_saves_the_same_checkpoint(tmp_path, split):
    train, test = split
    model = delan.train(train, epochs=2, width=8, dtype="f64")
    pickle.loads(pickle.dumps(model)).save(tmp_path / "ck")
    back = delan.load(tmp_path / "ck")
    assert max_diff(back.inverse(test.q, test.qd, test.qdd), model.inverse(test.q, test.qd, test.qdd)) == 0.0


def test_a_damaged_pickle_is_refused(split):
    model = delan.train(split[0], epochs=1, width=8)
    restore, (files,) = model.__reduce__()
    damaged = dict(files)
    w = bytearray(damaged["model.safetensors"])
    w[-1] ^= 1
    damaged["model.safetensors"] = bytes(w)
    with pytest.raises(OSError, match="SHA-256"):
        restore(damaged)
    with pytest.raises(ValueError, match="not '../x'"):
        restore({**files, "../x": b""})


def test_pickled_dataset_is_the_same(data):
    for again in (pickle.loads(pickle.dumps(data)), copy.deepcopy(data)):
        assert again.labels == data.labels and again.lengths == data.lengths
        assert repr(again) == repr(data)
        for f in ("q", "qd", "qdd", "tau"):
            np.testing.assert_array_equal(getattr(again, f), getattr(data, f))
        for k, v in data.truth.items():
            np.testing.assert_array_equal(again.truth[k], v)
    # A dataset without ground truth too, and one a model trains on alike.
    arrays = delan.Dataset.from_arrays(data.q[:300], data.qd[:300], data.tau[:300], qdd=data.qdd[:300])
    assert pickle.loads(pickle.dumps(arrays)).truth is None
    a = delan.train(arrays, epochs=2, width=8, dtype="f64")
    b = delan.train(pickle.loads(pickle.dumps(arrays)), epochs=2, width=8, dtype="f64")
    assert a.result["loss_history"] == b.result["loss_history"]


def test_torque_mse_is_summed_over_joints(split):
    train, test = split
    model = delan.train(train, epochs=2, width=8, dtype="f64")
    m = model.evaluate(test)
    err = model.inverse(test.q, test.qd, test.qdd) - test.tau
    per_joint = np.mean(err**2, axis=0)
    np.testing.assert_allclose(m["torque_mse_per_joint"], per_joint, rtol=1e-12)
    # Summed over joints: n_dof times the mean over joints (sklearn's mean_squared_error).
    np.testing.assert_allclose(m["torque_mse"], per_joint.sum(), rtol=1e-12)
    np.testing.assert_allclose(m["torque_mse"], 2 * np.mean(err**2), rtol=1e-12)
    assert "summed over joints" in " ".join(delan.Model.evaluate.__doc__.split())


@pytest.mark.parametrize("which", ["ffnn", "gpr"])
def test_kinds_without_a_decomposition_say_so(which, split, gpr, ffnn):
    model = {"ffnn": ffnn, "gpr": gpr}[which]
    _, test = split
    with pytest.raises(ValueError, match=f"model kind '{model.kind}' has no torque decomposition"):
        model.decompose(test.q, test.qd, test.qdd)
    m = model.evaluate(test)
    # The character data holds the ground truth, so a DeLaN gets all three errors; these
    # kinds get them as absent, not as numbers.
    assert m["inertial_mse"] is None and m["coriolis_mse"] is None and m["gravity_mse"] is None
    # The torque metrics are the same as ever.
    err = model.inverse(test.q, test.qd, test.qdd) - test.tau
    np.testing.assert_allclose(m["torque_mse"], np.mean(np.sum(err**2, axis=1)), rtol=1e-12)


def test_a_delan_evaluates_its_components(split):
    train, test = split
    m = delan.train(train, epochs=1, width=8).evaluate(test)
    assert all(m[k] is not None and m[k] > 0 for k in ("inertial_mse", "coriolis_mse", "gravity_mse"))


def test_dataset_ground_truth_and_trajectories(data):
    t = data.truth
    assert set(t) == {"inertial", "coriolis", "gravity", "mass_matrix"}
    n = len(data)
    assert t["inertial"].shape == (n, 2) and t["mass_matrix"].shape == (n, 2, 2)
    # The simulated torque is the sum of its rigid-body parts, and H qdd the inertial one.
    np.testing.assert_allclose(t["inertial"] + t["coriolis"] + t["gravity"], data.tau, atol=1e-9)
    np.testing.assert_allclose(np.einsum("bij,bj->bi", t["mass_matrix"], data.qdd), t["inertial"], atol=1e-9)
    assert sum(data.lengths) == n and len(data.lengths) == len(data.labels)
    i = data.labels.index("a")
    start = sum(data.lengths[:i])
    rows = slice(start, start + data.lengths[i])
    a = data.trajectory("a")
    assert a.labels == ["a"] and len(a) == data.lengths[i]
    np.testing.assert_array_equal(a.q, data.q[rows])
    np.testing.assert_array_equal(a.truth["gravity"], t["gravity"][rows])
    with pytest.raises(KeyError, match="no trajectory 'zz'"):
        data.trajectory("zz")


def test_returned_arrays_are_read_only(data):
    for arr in (data.q, data.qd, data.qdd, data.tau, *data.truth.values()):
        assert not arr.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            arr[0, 0] = 1.0
    # A copy is the user's to change.
    q = data.q.copy()
    q[0, 0] = 1.0


def test_from_urdf_base_link_and_lock():
    path = ROOT / "delan-sim" / "robots" / "wam7.urdf"
    full = delan.sim.Robot.by_name("wam7")
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, 7)
    # The last joint locked at 0: the others' mass matrix is the full one's at q7 = 0.
    locked = delan.sim.Robot.from_urdf(path, lock=["wam_j7"])
    assert locked.n_dof == 6 and "wam_j7" not in locked.joint_names
    q0 = np.append(q[:6], 0.0)
    np.testing.assert_allclose(locked.crba(q[:6]), full.crba(q0)[:6, :6], rtol=1e-12, atol=1e-14)
    # The subtree below link 1: joints 2..7, whose block of M does not depend on q1.
    sub = delan.sim.Robot.from_urdf(path, base_link="wam_link1")
    assert sub.base_link == "wam_link1" and sub.joint_names == full.joint_names[1:]
    np.testing.assert_allclose(sub.crba(q[1:]), full.crba(q)[1:, 1:], rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="nope"):
        delan.sim.Robot.from_urdf(path, lock=["nope"])
    with pytest.raises(ValueError, match="nope"):
        delan.sim.Robot.from_urdf(path, base_link="nope")
