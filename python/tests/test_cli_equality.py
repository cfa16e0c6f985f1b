"""The Python package and the CLI on the same checkpoint: same inverse, same metrics, same
training, and checkpoints that each reads from the other."""
import json

import numpy as np
import pytest

import delan
from conftest import DATA, TRAIN_FLAGS, run_cli


def test_evaluate_equals_cli_eval(cli_checkpoint):
    ck, _ = cli_checkpoint
    model = delan.load(ck)
    _, test = delan.Dataset.from_npz(DATA).split(test=["e", "q", "v"])
    # The same trajectories in the same order (the archive's), so the sums run alike.
    order = ",".join(test.labels)
    cli = json.loads(run_cli("eval", "--checkpoint", ck, "--data", DATA, "--test", order, "--json").stdout)
    assert model.evaluate(test) == cli["test"]


def test_inverse_matches_cli_metrics_and_predictor(cli_checkpoint):
    ck, result = cli_checkpoint
    model = delan.load(ck)
    assert model.dtype == "f64" and model.kind == "delan"
    _, test = delan.Dataset.from_npz(DATA).split(test=["e", "q", "v"])
    tau = model.inverse(test.q, test.qd, test.qdd)
    assert tau.shape == test.tau.shape
    # The CLI's torque error of the same checkpoint (mean over samples of |tau - tau_hat|^2),
    # recomputed from the Python torques.
    mse = np.mean(np.sum((tau - test.tau) ** 2, axis=1))
    assert abs(mse - result["test"]["torque_mse"]) <= 1e-12 * result["test"]["torque_mse"]
    # The real-time predictor (hand-written f64, no candle) agrees to 1e-12.
    p = model.predictor()
    one = np.stack([p.inverse(q, qd, qdd) for q, qd, qdd in zip(test.q, test.qd, test.qdd)])
    assert np.max(np.abs(one - tau)) < 1e-12
    # One sample as 1-D arrays gives the same row (to rounding: a batch of one takes other
    # matrix-product kernels).
    np.testing.assert_allclose(model.inverse(test.q[5], test.qd[5], test.qdd[5]), tau[5], rtol=0, atol=1e-12)


def test_python_training_equals_cli_training(cli_checkpoint):
    _, cli = cli_checkpoint
    ds = delan.Dataset.from_npz(DATA)
    model = delan.train(ds, epochs=6, width=16, dtype="f64", seed=3, batch=256, test=["e", "q", "v"])
    r = model.result
    assert r["loss_history"] == cli["loss_history"]
    assert r["test"] == cli["test"] and r["train"] == cli["train"]
    assert r["split"] == cli["split"] and r["model"] == cli["model"]
    assert r["checkpoint"] is None


def test_python_checkpoint_reads_in_cli_and_back(tmp_path, cli_checkpoint):
    ds = delan.Dataset.from_npz(DATA)
    train, test = ds.split(test=["e", "q", "v"])
    model = delan.train(train, epochs=3, width=8, dtype="f64", seed=1)
    model.save(tmp_path / "py")
    order = ",".join(test.labels)
    cli = json.loads(run_cli("eval", "--checkpoint", tmp_path / "py", "--data", DATA, "--test", order, "--json").stdout)
    assert cli["test"] == model.evaluate(test)
    back = delan.load(tmp_path / "py")
    np.testing.assert_array_equal(back.inverse(test.q, test.qd, test.qdd), model.inverse(test.q, test.qd, test.qdd))
    assert back.result["checkpoint"] == str(tmp_path / "py")
    assert back.config == model.config
    # A CLI checkpoint saved again from Python is the same model.
    ck, _ = cli_checkpoint
    again = tmp_path / "again"
    delan.load(ck).save(again)
    np.testing.assert_array_equal(
        delan.load(again).inverse(test.q, test.qd, test.qdd), delan.load(ck).inverse(test.q, test.qd, test.qdd)
    )


def test_online_equals_cli_online():
    flags = dict(robot="two-link", model="pd", iterations=1, seed=2)
    py = delan.online(**flags)
    argv = [x for k, v in flags.items() for x in (f"--{k.replace('_', '-')}", v)]
    cli = json.loads(run_cli("online", *argv, "--json").stdout)
    # Wall-clock fields differ between any two runs; so do the counts of feed-forward
    # refreshes that came late and of control steps that overran, on a loaded machine, and
    # the scheduler's accounting of each execution (time stolen by the hypervisor, context
    # switches, run-queue delay). Everything else is deterministic.
    timed = ("seconds", "wall", "_us", "deadline_misses", "control_overruns",
             "steal_ms", "_switches", "run_delay_ns")

    def strip(d):
        if isinstance(d, dict):
            return {k: strip(v) for k, v in d.items() if not any(t in k for t in timed)}
        if isinstance(d, list):
            return [strip(v) for v in d]
        return d
    assert strip(py) == strip(cli)
