"""The Ray Tune example with 4 tiny trials: it runs, prints one JSON line naming a
configuration from its search space, and the best finished trial's model comes back to the
driver (loaded from its checkpoint and scored there on the test characters)."""
import json
import subprocess
import sys

import pytest

from conftest import ROOT

ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'ray[tune]')")


def test_ray_tune_example_runs():
    p = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "python" / "ray_tune.py"), "--num-samples", "4", "--epochs", "8"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-4000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["trials"] == 4 and out["errors"] == 0
    c = out["best_config"]
    assert c["prior"] in ("energy", "thesis", "friction") and c["width"] in (16, 32, 64)
    assert 1e-4 <= c["lr"] <= 1e-2
    assert out["validation_mse"] > 0
    r = out["returned_model"]
    assert r["kind"] == "delan" and 1 <= r["of_finished_trials"] <= 4
    assert r["config"]["prior"] in ("energy", "thesis", "friction")
    assert 0 < r["validation_mse"] and 0 < r["test_torque_mse"] < 1e3
