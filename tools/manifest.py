#!/usr/bin/env python3
"""The manifest of a published `delan reproduce` run: every stored run's id, seed, profile
SHA-256 and the SHA-256 of its file, so that the run stays checkable for seed completeness
after its stores leave the repository (issue 28, item 7).

    manifest.py build STORE... > manifest.json   # STORE: a --shard or --store directory
    manifest.py merge A.json B.json... > manifest.json
    manifest.py check manifest.json [--store STORE...]

`merge` joins the manifests of one profile's runs made in parts (`--only`, on different
days or machines, each part with its own store): the parts must hold disjoint experiments,
and each part's shards must be one complete split of its own.

A `delan benchmark` store holds one item per (row, task) with every seed's run inside; its
manifest lists those seeds (`seeds_run`) and `check` wants 0..seeds-1 in each.

`build` reads each STORE's `runs/<experiment>/<call>-<index>.json` (and `shard.json` when the
store is a shard). `check` verifies, from the manifest alone: one profile (one SHA-256, one
seed count); every shard 1..n present once; per (experiment, call) the run indexes 0..N-1
without a gap or a repeat; per experiment and call, each configuration's seeds 0..k-1 without a gap,
with one k for every configuration run more than once (k at least the profile's seeds) and
k = 1 only for the configurations that learn nothing (PD, RNE: run once). With --store it
also recomputes every file's SHA-256 against the manifest and reports files the manifest
lacks. Exit status 1 on any problem, each printed on its own line."""
import hashlib
import json
import os
import re
import sys

# The seed is the last element of a tuple item, `("delan", 1, 2)`, or the `seed: N` field of
# a struct item, `CosineJob { ..., seed: 3 }`.
TUPLE_SEED = re.compile(r"^\((.*), (\d+)\)$")
STRUCT_SEED = re.compile(r"^(.*)\bseed: (\d+)( \})$", re.S)


def split_item(item):
    """(configuration, seed) of a stored run's item text; seed None when it names none."""
    m = STRUCT_SEED.match(item)
    if m:
        return m.group(1) + m.group(3), int(m.group(2))
    m = TUPLE_SEED.match(item)
    if m:
        return "(" + m.group(1) + ")", int(m.group(2))
    return item, None


def sha256(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def build(stores):
    runs, shards = [], []
    for store in stores:
        shard_file = os.path.join(store, "shard.json")
        if os.path.exists(shard_file):
            s = json.load(open(shard_file))
            shards.append({"store": os.path.basename(os.path.normpath(store)),
                           "index": s["index"], "count": s["count"],
                           "profile": s["profile"], "profile_sha256": s["profile_sha256"],
                           "seeds": s["seeds"]})
        root = os.path.join(store, "runs")
        if not os.path.isdir(root):
            raise SystemExit(f"{store}: no runs/ directory (not a --shard or --store directory)")
        for experiment in sorted(os.listdir(root)):
            for name in sorted(os.listdir(os.path.join(root, experiment))):
                if not name.endswith(".json"):
                    continue
                path = os.path.join(root, experiment, name)
                r = json.load(open(path))
                config, seed = split_item(r["item"])
                # A benchmark item (a row on a task) holds all its seeds' runs.
                inner = ([x["seed"] for x in r["result"].get("runs", [])]
                         if r["experiment"] == "benchmark" else None)
                # The configuration by hash (struct items run to kilobytes), with the
                # start of the item for a reader.
                runs.append({"store": os.path.basename(os.path.normpath(store)),
                             "file": f"runs/{experiment}/{name}",
                             "experiment": r["experiment"], "call": r["call"],
                             "index": r["index"], "seed": seed,
                             "config": hashlib.sha256(config.encode()).hexdigest()[:16],
                             "item": r["item"][:60],
                             "profile_sha256": r["profile_sha256"], "seeds": r["seeds"],
                             "sha256": sha256(path)})
                if inner is not None:
                    runs[-1]["seeds_run"] = inner
    runs.sort(key=lambda r: (r["experiment"], r["call"], r["index"]))
    return {"shards": sorted(shards, key=lambda s: s["index"]), "runs": runs}


def merge(manifests):
    """One manifest of the parts' runs; an experiment in two parts is refused."""
    parts, runs, owner = [], [], {}
    for i, m in enumerate(manifests):
        experiments = sorted({r["experiment"] for r in m["runs"]})
        for e in experiments:
            if e in owner:
                raise SystemExit(f"{e} is in parts {owner[e] + 1} and {i + 1}: the parts must "
                                 "hold disjoint experiments")
            owner[e] = i
        # A part that is itself a merge keeps its parts.
        parts += m.get("parts") or [{"experiments": experiments, "shards": m["shards"]}]
        runs += m["runs"]
    runs.sort(key=lambda r: (r["experiment"], r["call"], r["index"]))
    return {"shards": [], "parts": parts, "runs": runs}


def check(manifest, stores=()):
    problems = []
    runs = manifest["runs"]
    if not runs:
        return ["the manifest lists no runs"]
    # Each part of a merged manifest is a split of its own; a plain manifest is one part.
    parts = manifest.get("parts") or [{"experiments": None, "shards": manifest["shards"]}]
    shards = [s for p in parts for s in p["shards"]]
    profiles = {r["profile_sha256"] for r in runs} | {s["profile_sha256"] for s in shards}
    if len(profiles) != 1:
        problems.append(f"runs of {len(profiles)} profiles: {sorted(profiles)}")
    seed_counts = {r["seeds"] for r in runs}
    if len(seed_counts) != 1:
        problems.append(f"runs of several seed counts: {sorted(seed_counts)}")
    seeds = max(seed_counts)
    for part in parts:
        if not part["shards"]:
            continue
        count = {s["count"] for s in part["shards"]}
        have = sorted(s["index"] for s in part["shards"])
        if len(count) != 1 or have != list(range(1, max(count) + 1)):
            where = f" (part {', '.join(part['experiments'])})" if part["experiments"] else ""
            problems.append(f"shards {have} of {sorted(count)}{where}: not one complete split")
    by_call = {}
    for r in runs:
        by_call.setdefault((r["experiment"], r["call"]), []).append(r["index"])
    for (e, c), idx in sorted(by_call.items()):
        if sorted(idx) != list(range(len(idx))):
            missing = sorted(set(range(max(idx) + 1)) - set(idx))
            dup = sorted({i for i in idx if idx.count(i) > 1})
            problems.append(f"{e} call {c}: run indexes missing {missing[:10]}, repeated {dup[:10]}")
    for r in runs:
        if "seeds_run" in r and r["seeds_run"] != list(range(seeds)):
            problems.append(f"{r['file']}: seeds {r['seeds_run']}, the profile asks 0..{seeds - 1}")
    by_config = {}
    for r in runs:
        if r["seed"] is not None:
            # One configuration per call: an experiment's stages (baselines' offline fits,
            # then its online runs) repeat the same item in calls of their own.
            key = (r["call"], r["config"])
            by_config.setdefault(r["experiment"], {}).setdefault(key, []).append(r["seed"])
    for e, configs in sorted(by_config.items()):
        ks = set()
        for (call, config), s in sorted(configs.items()):
            if sorted(s) != list(range(len(s))):
                problems.append(
                    f"{e} call {call}: seeds {sorted(s)} of configuration {config}: not 0..k-1 once each")
            elif len(s) > 1:
                ks.add(len(s))
        if len(ks) > 1 or (ks and min(ks) < seeds):
            problems.append(f"{e}: configurations run with {sorted(ks)} seeds, the profile asks {seeds}")
    if stores:
        listed = {(r["store"], r["file"]): r["sha256"] for r in runs}
        for store in stores:
            name = os.path.basename(os.path.normpath(store))
            root = os.path.join(store, "runs")
            for experiment in sorted(os.listdir(root)):
                for f in sorted(os.listdir(os.path.join(root, experiment))):
                    key = (name, f"runs/{experiment}/{f}")
                    path = os.path.join(root, experiment, f)
                    if key not in listed:
                        problems.append(f"{name}/{key[1]}: not in the manifest")
                    elif sha256(path) != listed.pop(key):
                        problems.append(f"{name}/{key[1]}: SHA-256 differs from the manifest")
        for (name, f) in sorted(k for k in listed if k[0] in {os.path.basename(os.path.normpath(s)) for s in stores}):
            problems.append(f"{name}/{f}: in the manifest, not in the store")
    return problems


def main(argv):
    if len(argv) >= 2 and argv[0] == "build":
        # One run per line: diffs of a manifest stay readable.
        m = build(argv[1:])
        sys.stdout.write('{"shards": ' + json.dumps(m["shards"]) + ',\n "runs": [\n')
        sys.stdout.write(",\n".join("  " + json.dumps(r) for r in m["runs"]))
        sys.stdout.write("\n ]}\n")
        return 0
    if len(argv) >= 2 and argv[0] == "merge":
        m = merge([json.load(open(a)) for a in argv[1:]])
        sys.stdout.write('{"shards": [], "parts": ' + json.dumps(m["parts"]) + ',\n "runs": [\n')
        sys.stdout.write(",\n".join("  " + json.dumps(r) for r in m["runs"]))
        sys.stdout.write("\n ]}\n")
        return 0
    if len(argv) >= 2 and argv[0] == "check":
        stores = argv[argv.index("--store") + 1:] if "--store" in argv else []
        manifest = json.load(open(argv[1]))
        problems = check(manifest, stores)
        for p in problems:
            print(p)
        n = len(manifest["runs"])
        n_shards = sum(len(p["shards"]) for p in manifest.get("parts") or [manifest])
        print(f"{n} runs, {n_shards} shards: "
              + ("complete" if not problems else f"{len(problems)} problems"))
        return 1 if problems else 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
