#!/usr/bin/env python3
"""Whether two builds of this workspace compile their shared dependencies alike.

Cargo hashes a crate's enabled features into its build, and unifies features only over the
packages a command selects. So `cargo test --workspace`, `pip install ./python` (maturin
builds the python crate alone) and `cargo build -p delan-bench` can each compile candle and
everything on it once more when one small crate below differs in a feature. This lists the
third-party crates whose feature sets differ between the workspace's test build and the
given selections (from `cargo tree`: nothing is built) and exits 1 if there are any.
It sees features only: a proc macro built differently for two selections (cargo test's
derive_builder against maturin's, issue 33) still makes cargo build twice unseen here.

    tools/features.py                      # the python crate against the workspace
    tools/features.py -p delan-bench       # any `cargo tree` package selection
"""
import subprocess
import sys
from collections import defaultdict


def features(args):
    """package@version -> the set of its feature lists over the selection's tree."""
    out = subprocess.run(
        ["cargo", "tree", "-e", "features,normal,build,dev", "--prefix", "none",
         "-f", "{p}|{f}", *args],
        check=True, capture_output=True, text=True).stdout
    found = defaultdict(set)
    for line in out.splitlines():
        if "|" not in line:
            continue
        pkg, feats = line.split("|", 1)
        feats = feats.replace(" (*)", "").strip()
        name, version = pkg.split()[:2]
        if "(" in pkg:  # a path dependency: one of ours, whose features are chosen
            continue
        found[f"{name}@{version.lstrip('v')}"].add(feats)
    return found


def main():
    selection = sys.argv[1:] or ["-p", "delan-python", "-F", "delan-python/extension-module"]
    # pyo3's extension-module and abi3-py39 (the python crate's extension-module feature)
    # only concern the python crate's own pyo3: not a difference.
    allowed = {"pyo3", "pyo3-ffi", "pyo3-build-config", "pyo3-macros", "pyo3-macros-backend"}
    ws, other = features(["--workspace"]), features(selection)
    bad = 0
    for pkg in sorted(set(ws) & set(other)):
        if ws[pkg] != other[pkg] and pkg.split("@")[0] not in allowed:
            bad += 1
            print(f"{pkg}\n  workspace: {sorted(ws[pkg])}\n  {' '.join(selection)}: {sorted(other[pkg])}")
    print(f"{bad} shared crates built differently", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
