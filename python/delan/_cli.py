"""The ``delan`` console script: runs the real ``delan`` command line (crate delan-bench).

A wheel built by ``tools/build-wheel.sh`` carries the CLI binary as package data
(``delan/bin/delan``); this launcher only hands it the command line. A package installed
from source (``pip install ./python``) has no binary unless one was copied there before
the build: the launcher then says how to get one, in one line, and exits 2.
"""
import os
import subprocess
import sys

BUILD = "tools/build-wheel.sh"


def binary_path():
    """Where the wheel puts the CLI: ``delan/bin/delan`` (``delan.exe`` on Windows)."""
    name = "delan.exe" if os.name == "nt" else "delan"
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "bin", name)


def main(argv=None, binary=None):
    """Runs ``binary`` (the bundled CLI) with ``argv`` (the script's arguments); its exit code.

    On POSIX the CLI replaces this process (``os.execve``): signals, exit codes and the
    terminal are the CLI's own. Its environment is ``os.environ``, the one Python started
    with: importing the package (``delan/__init__.py`` runs first, even for this module) set
    RAYON_NUM_THREADS=1 in the C environment for the extension's kernels, which would
    otherwise override the CLI's ``--threads``.
    """
    binary = binary_path() if binary is None else os.fspath(binary)
    args = sys.argv[1:] if argv is None else [os.fspath(a) for a in argv]
    if not os.path.isfile(binary):
        sys.stderr.write(
            f"delan: this install of the delan package has no CLI ({binary} is missing: a "
            f"source install does not bundle it); build the wheel with `{BUILD}` in the "
            "delan repository and `pip install` the wheel it prints\n")
        return 2
    env = dict(os.environ)
    try:
        if os.name != "nt":
            sys.stdout.flush()
            sys.stderr.flush()
            os.execve(binary, ["delan", *args], env)
        return subprocess.call([binary, *args], env=env)
    except KeyboardInterrupt:
        return 130
    except OSError as e:
        sys.stderr.write(f"delan: cannot run the bundled CLI {binary}: {e.strerror or e}\n")
        return 126
