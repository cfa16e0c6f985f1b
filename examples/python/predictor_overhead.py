"""Per-call time of delan's Python predictor (Model.predictor().inverse) on the shapes of
`delan bench`'s predictor figures (2-dof 64x2 and 7-dof 128x2, energy prior, SoftPlus, f64),
with and without `out=`, and of an empty method call for the interpreter's own share.
Compare with `delan bench --only predictor --json` on the same core, e.g.
`taskset -c 1 python examples/python/predictor_overhead.py data/character_data.npz`."""
import json, sys, time
import numpy as np
import delan

def med_us(f, inner, samples=31):
    for _ in range(min(inner, 100)):
        f()
    ts = []
    for _ in range(samples):
        t = time.perf_counter()
        for _ in range(inner):
            f()
        ts.append((time.perf_counter() - t) / inner * 1e6)
    ts.sort()
    return ts[len(ts) // 2]

def state(n, phase=0.1):
    v = lambda k: np.array([np.sin(phase + k + i * 0.7) for i in range(n)])
    return v(0.0), v(1.0), v(2.0)

out = {}
ds = delan.Dataset.from_npz(sys.argv[1])
train, _ = ds.split(test=["e", "q", "v"])
rng = np.random.default_rng(0)
seven = delan.Dataset.from_arrays(*(rng.standard_normal((512, 7)) for _ in range(3)),
                                  qdd=rng.standard_normal((512, 7)), rate_hz=100.0)
for key, data, width, inner in [("2dof_64x2", train, 64, 20000), ("7dof_128x2", seven, 128, 2000)]:
    m = delan.train(data, epochs=1, width=width, depth=2, dtype="f64", seed=0)
    p = m.predictor()
    q, qd, qdd = state(p.n_dof)
    buf = np.empty(p.n_dof)
    out[key] = {
        "inverse_us": med_us(lambda: p.inverse(q, qd, qdd), inner),
        "inverse_out_us": med_us(lambda: p.inverse(q, qd, qdd, buf), inner),
    }
out["getter_call_us"] = med_us(lambda: p.n_dof, 20000)
print(json.dumps(out))
