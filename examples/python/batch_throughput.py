"""Batch `Model.inverse` on 100,000 samples against `delan eval` on the same samples and
checkpoint (the whole CLI process: load, inverse, metrics); medians of 5.

    taskset -c 1 python examples/python/batch_throughput.py data/character_data.npz target/release/delan
"""
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import delan


def median_s(f, runs=5):
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return sorted(ts)[runs // 2]


data, cli = sys.argv[1], sys.argv[2]
tmp = Path(tempfile.mkdtemp())
ds = delan.Dataset.from_npz(data)
train, _ = ds.split(test=["e", "q", "v"])
model = delan.train(train, epochs=1, seed=0)  # f32, the CLI's default dtype
model.save(tmp / "ck")
reps = -(-100_000 // len(ds))
q, qd, qdd, tau = (np.tile(a, (reps, 1))[:100_000] for a in (ds.q, ds.qd, ds.qdd, ds.tau))
delan.Dataset.from_arrays(q, qd, tau, qdd=qdd, rate_hz=100.0).save_npz(tmp / "big.npz")
py = median_s(lambda: model.inverse(q, qd, qdd))
args = [cli, "eval", "--checkpoint", str(tmp / "ck"), "--data", str(tmp / "big.npz"), "--json"]
ev = median_s(lambda: subprocess.run(args, check=True, capture_output=True))
print(json.dumps({"samples": len(q), "python_inverse_s": py, "cli_eval_s": ev}))
