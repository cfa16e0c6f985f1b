#!/usr/bin/env python3
"""Compares the JSON files of two `delan reproduce` output dirs, ignoring timing fields; prints each
difference (path: before -> after). Usage: jsoncmp.py BEFORE AFTER"""
import json, os, sys
TIMING = {"wall_seconds", "item_seconds", "seconds", "train_seconds", "fit_seconds",
          "predict_seconds", "elapsed", "wall", "jobs"}
def walk(a, b, path, out):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k in TIMING or k.endswith("_seconds") or k.endswith("_us") or k.endswith("_ms"): continue
            if k not in a: out.append(f"{path}.{k}: (absent) -> {json.dumps(b[k])[:80]}")
            elif k not in b: out.append(f"{path}.{k}: {json.dumps(a[k])[:80]} -> (absent)")
            else: walk(a[k], b[k], f"{path}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)): walk(x, y, f"{path}[{i}]", out)
    elif a != b:
        out.append(f"{path}: {json.dumps(a)[:80]} -> {json.dumps(b)[:80]}")
A, B = sys.argv[1], sys.argv[2]
files = sorted(f for f in os.listdir(A) if f.endswith(".json"))
same = 0
for f in files:
    if not os.path.exists(os.path.join(B, f)): print(f"{f}: missing after"); continue
    out = []
    walk(json.load(open(os.path.join(A, f))), json.load(open(os.path.join(B, f))), "", out)
    if out:
        keys = {}
        for o in out:
            k = o.split(":")[0]
            import re
            k = re.sub(r"\[\d+\]", "[]", k)
            keys.setdefault(k, []).append(o)
        print(f"{f}: {len(out)} differences")
        for k, v in keys.items(): print(f"   {len(v)} x {v[0]}")
    else: same += 1
print(f"{same} of {len(files)} files identical (timing fields aside)")
