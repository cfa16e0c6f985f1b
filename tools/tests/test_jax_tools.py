"""tools/jax_rollout.py and tools/jax_hnn.py without the public checkout: a clear error that
names the directory, before jax is imported (so this runs in any Python, no venv, no anchor).
The measurements themselves need the anchor and its venv; their headers say how to run them."""
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))


def run(tool, *args):
    p = subprocess.run([sys.executable, os.path.join(HERE, "..", tool), *args],
                       capture_output=True, text=True)
    return p.returncode, p.stderr


def test_without_the_anchor_both_tools_name_the_missing_checkout():
    missing = os.path.join(tempfile.gettempdir(), "no-public-delan-here")
    for tool, extra in (("jax_rollout.py", []), ("jax_hnn.py", ["--seed", "0"])):
        code, err = run(tool, missing, *extra)
        assert code == 1, (tool, code, err)
        assert "no public DeLaN code at" in err and missing in err, (tool, err)
        assert "milutter/deep_lagrangian_networks" in err, (tool, err)


def test_jax_hnn_wants_a_seed():
    code, err = run("jax_hnn.py", tempfile.gettempdir())
    assert code == 2 and "--seed" in err, err


if __name__ == "__main__":
    for name, f in list(globals().items()):
        if name.startswith("test_"):
            f()
            print("ok", name)
