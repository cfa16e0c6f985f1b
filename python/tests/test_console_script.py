"""The installed `delan` console script is the real CLI (the wheel bundles delan-bench's
binary, issue 31), and an install without that binary says so instead of failing obscurely."""
import os
import shutil
import subprocess
import sys
import sysconfig

import pytest

import delan._cli
from conftest import ROOT, run_cli

BUNDLED = os.path.isfile(delan._cli.binary_path())


def script():
    """The `delan` console script pip installed next to this interpreter."""
    found = shutil.which("delan", path=sysconfig.get_path("scripts"))
    if found is None:
        pytest.fail(f"no `delan` console script in {sysconfig.get_path('scripts')}: install the package")
    return found


def run_script(*args):
    env = dict(os.environ, RAYON_NUM_THREADS="1")
    return subprocess.run([script(), *args], capture_output=True, text=True, env=env, cwd=ROOT)


needs_bundled = pytest.mark.skipif(
    not BUNDLED, reason="this install has no bundled CLI (a source install): build the wheel with tools/build-wheel.sh")


@needs_bundled
def test_help_names_the_subcommands_as_the_cli_does():
    p = run_script("--help")
    assert p.returncode == 0, p.stderr
    for sub in ("train", "eval", "priors", "online", "reproduce"):
        assert f"  {sub}" in p.stdout, f"`delan --help` does not list {sub}:\n{p.stdout}"
    # The CLI itself, not a second one: the very text of the binary the tests compare with.
    assert p.stdout == run_cli("--help").stdout


@needs_bundled
def test_priors_lists_the_thesis_prior():
    p = run_script("priors")
    assert p.returncode == 0, p.stderr
    assert "thesis" in p.stdout
    assert p.stdout == run_cli("priors").stdout


@needs_bundled
def test_exit_code_and_errors_are_the_clis():
    p = run_script("train", "--no-such-flag")
    assert p.returncode == run_cli("train", "--no-such-flag", check=False).returncode != 0
    assert "--no-such-flag" in p.stderr


@pytest.mark.skipif(BUNDLED, reason="this install bundles the CLI")
def test_script_without_the_binary_says_how_to_get_it():
    p = run_script("--help")
    assert p.returncode == 2
    assert "tools/build-wheel.sh" in p.stderr and "Traceback" not in p.stderr


def test_missing_binary_is_one_line_and_exit_2(tmp_path, capsys):
    missing = tmp_path / "bin" / "delan"
    assert delan._cli.main(["--help"], binary=missing) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and str(missing) in err
    assert "tools/build-wheel.sh" in err and "pip install" in err


@pytest.mark.skipif(os.name == "nt", reason="os.execve: POSIX")
def test_the_cli_gets_the_callers_environment():
    # `import delan` sets RAYON_NUM_THREADS=1 in the C environment for the extension; the
    # launcher imports the package too, and must not pass that on (it would override the
    # CLI's --threads). `env` stands in for the CLI and prints what it was given.
    env = {k: v for k, v in os.environ.items() if k != "RAYON_NUM_THREADS"}
    env["DELAN_LAUNCHER_PROBE"] = "yes"
    code = "import sys, delan._cli; sys.exit(delan._cli.main([], binary=sys.argv[1]))"
    p = subprocess.run([sys.executable, "-c", code, shutil.which("env")],
                       capture_output=True, text=True, env=env, check=True)
    lines = p.stdout.splitlines()
    assert "DELAN_LAUNCHER_PROBE=yes" in lines
    assert not any(line.startswith("RAYON_NUM_THREADS=") for line in lines)
    # The control: a child that inherits the C environment after `import delan` has it.
    code = "import subprocess, sys, delan; subprocess.run([sys.argv[1]], check=True)"
    p = subprocess.run([sys.executable, "-c", code, shutil.which("env")],
                       capture_output=True, text=True, env=env, check=True)
    assert "RAYON_NUM_THREADS=1" in p.stdout.splitlines()
