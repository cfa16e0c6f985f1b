#!/usr/bin/env python3
"""Whether CI's builds of this workspace compile their shared dependencies alike.

Cargo hashes a crate's enabled features into its build, and unifies features only over the
packages a command selects. So CI's lean selection (delan's crates without default
features), the outside crate examples/my-prior and maturin's build of the python crate can
each compile candle and everything on it once more when one small crate below differs in a
feature. workspace-hack/Cargo.toml asks for the union; this lists the third-party crates
that each selection builds with a feature list the workspace's test build
does not have (a second build of the crate and all above it) and exits 1 if there are any,
naming what to add to workspace-hack/Cargo.toml.

It sees features only, not profiles: a crate used both by a proc macro and by normal code
got the debug info of whichever use a selection had, until the dev profile set the
dependencies' debug info outright (Cargo.toml). `cargo <cmd> --unit-graph` (nightly) shows
every difference, that one included.

    tools/features.py                      # CI's selections against the workspace
    tools/features.py -p delan-bench       # any `cargo tree` package selection
"""
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# CI's selections besides `cargo test --workspace` (.ci/run).
SELECTIONS = [
    ["-p", "delan-python", "-F", "delan-python/extension-module"],
    ["-p", "delan-core", "-p", "delan-control", "-p", "delan-bench", "--no-default-features"],
    ["--manifest-path", str(ROOT / "examples/my-prior/Cargo.toml")],
]


def features(args):
    """package@version -> the set of its feature lists over the selection's tree."""
    out = subprocess.run(
        ["cargo", "tree", "-e", "features,normal,build,dev", "--prefix", "none",
         "-f", "{p}|{f}", *args],
        check=True, capture_output=True, text=True, cwd=ROOT).stdout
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
    selections = [sys.argv[1:]] if len(sys.argv) > 1 else SELECTIONS
    # pyo3's extension-module and abi3-py39 (the python crate's extension-module feature)
    # only concern the python crate's own pyo3: not a difference.
    allowed = {"pyo3", "pyo3-ffi", "pyo3-build-config", "pyo3-macros", "pyo3-macros-backend"}
    ws = features(["--workspace"])
    bad = 0
    for selection in selections:
        other = features(selection)
        for pkg in sorted(set(ws) & set(other)):
            # A feature list the workspace's build does not have is a second build; one the
            # selection lacks (a use the selection does not need) is not.
            if not other[pkg] <= ws[pkg] and pkg.split("@")[0] not in allowed:
                bad += 1
                print(f"{pkg}\n  workspace: {sorted(ws[pkg])}\n"
                      f"  {' '.join(selection)}: {sorted(other[pkg])}")
    print(f"{bad} shared crates built differently"
          + (": add their features to workspace-hack/Cargo.toml" if bad else ""),
          file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
