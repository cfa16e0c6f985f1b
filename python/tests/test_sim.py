"""delan.sim against Pinocchio 4.1: the reference files the Rust tests use
(delan-sim/tests/data), to 1e-9 relative / 1e-10 absolute."""
import json

import numpy as np
import pytest

import delan
from conftest import ROOT, SIM_DATA


def close(got, want):
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape
    err = np.abs(got - want)
    assert np.all((err <= 1e-10) | (err <= 1e-9 * np.abs(want))), np.max(err)


@pytest.mark.parametrize("name,file", [("wam7", "reference_wam7.json"), ("panda", "reference_panda_arm.json")])
def test_matches_pinocchio(name, file):
    ref = json.loads((SIM_DATA / file).read_text())
    robot = delan.sim.Robot.by_name(name)
    assert robot.joint_names == ref["joint_names"]
    assert robot.base_link == ref["root_link"]
    assert robot.gravity_vector == ref["gravity"]
    cases = ref["cases"]
    assert len(cases) == 50
    for c in cases:
        close(robot.rnea(c["q"], c["v"], c["a"]), c["tau_rnea"])
        close(robot.nle(c["q"], c["v"]), c["nle"])
        close(robot.gravity(c["q"]), c["g"])
        close(robot.crba(c["q"]), c["M"])
        close(robot.aba(c["q"], c["v"], c["tau_in"]), c["qdd_aba"])
    # A batch gives the per-sample results.
    q = np.array([c["q"] for c in cases])
    v = np.array([c["v"] for c in cases])
    a = np.array([c["a"] for c in cases])
    close(robot.rnea(q, v, a), np.array([c["tau_rnea"] for c in cases]))
    close(robot.crba(q), np.array([c["M"] for c in cases]))


def test_from_urdf_is_the_bundled_robot():
    from_file = delan.sim.Robot.from_urdf(ROOT / "delan-sim" / "robots" / "wam7.urdf")
    bundled = delan.sim.Robot.by_name("wam7")
    q = np.linspace(-1, 1, 7)
    np.testing.assert_array_equal(from_file.crba(q), bundled.crba(q))
    assert from_file.joint_names == bundled.joint_names


def test_aba_inverts_rnea():
    robot = delan.sim.Robot.by_name("panda")
    rng = np.random.default_rng(0)
    q, v, a = rng.uniform(-1, 1, (3, 10, robot.n_dof))
    np.testing.assert_allclose(robot.aba(q, v, robot.rnea(q, v, a)), a, atol=1e-9)


def test_from_urdf_takes_gravity():
    # two_link_arm_g3.urdf is the two-link-g3 robot, whose gravity is -3 (a URDF states none).
    path = ROOT / "delan-sim" / "robots" / "two_link_arm_g3.urdf"
    bundled = delan.sim.Robot.by_name("two-link-g3")
    q, zero = np.array([0.3, -0.2]), np.zeros(2)
    g3 = delan.sim.Robot.from_urdf(path, gravity=(0.0, 0.0, -3.0))
    np.testing.assert_array_equal(g3.rnea(q, zero, zero), bundled.rnea(q, zero, zero))
    default = delan.sim.Robot.from_urdf(path)
    np.testing.assert_allclose(default.rnea(q, zero, zero), bundled.rnea(q, zero, zero) * 9.81 / 3.0, rtol=1e-12)
    with pytest.raises(ValueError, match="not finite"):
        delan.sim.Robot.from_urdf(path, gravity=(0.0, 0.0, float("nan")))
