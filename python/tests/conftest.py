"""Shared fixtures: the repository's files and a checkpoint trained by the `delan` CLI."""
import json
import os
import pathlib
import shutil
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
DATA = ROOT / "data" / "character_data.npz"
SIM_DATA = ROOT / "delan-sim" / "tests" / "data"
# A small, fast f64 run: the Python side must reproduce it to the last digit.
TRAIN_FLAGS = ["--epochs", "6", "--width", "16", "--dtype", "f64", "--seed", "3", "--batch", "256"]


def cli_path():
    """The `delan` binary: $DELAN_CLI, else the workspace's release or debug build."""
    env = os.environ.get("DELAN_CLI")
    if env:
        return env
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    for profile in ("release", "debug"):
        p = target / profile / "delan"
        if p.exists():
            return str(p)
    found = shutil.which("delan")
    if found:
        return found
    pytest.fail("no delan CLI: set DELAN_CLI or build it (cargo build -p delan-bench)")


def run_cli(*args, check=True):
    """Runs the CLI (one kernel thread, as the Python side); its CompletedProcess."""
    env = dict(os.environ, RAYON_NUM_THREADS="1")
    p = subprocess.run([cli_path(), *map(str, args)], capture_output=True, text=True, env=env, cwd=ROOT)
    if check and p.returncode != 0:
        raise AssertionError(f"delan {' '.join(map(str, args))} failed:\n{p.stderr}")
    return p


@pytest.fixture(scope="session")
def cli_checkpoint(tmp_path_factory):
    """(checkpoint dir, `delan train --json` object) of a CLI run on the character data."""
    out = tmp_path_factory.mktemp("cli") / "ck"
    p = run_cli("train", "--data", DATA, "--out", out, "--json", *TRAIN_FLAGS)
    return out, json.loads(p.stdout)
