"""Habits of the ecosystem (issue 31, item 7): the package behaving as numpy, pickle and
scikit-learn users expect, each test against an independent reference."""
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
