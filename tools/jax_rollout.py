#!/usr/bin/env python3
"""Rollout throughput of the public JAX DeLaN code, the reference for `delan bench --only rollout`.

Times the jitted RK4 step (`jax_integrator.runge_kutta_4`) of the public code's own forward
models, at batch 1 and 512, after warm-up, in RK4 steps per second:

  lagrangian   `jax_DeLaN_model.forward_model` on `structured_lagrangian_fn`, state (q, qd)
  hamiltonian  `jax_HNN_model.forward_model` on `structured_hamiltonian_fn`, state (q, p)
  blackbox-hamiltonian  `jax_HNN_model.forward_model` on `blackbox_hamiltonian_fn` (one MLP
               H([cos q, sin q, p]) -> 1), state (q, p); no Legendre map, where delan's
               blackbox-hamiltonian prior integrates (q, qd) and finds p by Newton's method

The configuration is delan's benchmark's (delan-bench/src/cmd/bench.rs, `fn rollouts`): 2 dof,
two hidden layers of 64 tanh units, the public code's [cos q, sin q] features (its networks
always have them), a separate network for the mass matrix (or its inverse) and for the
potential, softplus diagonal with offset 0.1 (shift 2.0 for the Lagrangian as the public
example, 0.0 for the HNN as delan's PUBLIC_HNN), dt = 0.01, q = 0.3, qd (or p) = 0.1,
tau = 0.05 in every state. The weights are haiku's initialisation (throughput does not
depend on them). The public forward model inverts d2L/dqd2 + 1e-4 I with jnp.linalg.inv
(delan's energy prior solves with the Cholesky factor); the HNN integrates (q, p) with
Hamilton's equations (first derivatives only), delan's hamiltonian prior (q, qd).

Two timings per row: `step`, one call of the jitted step per RK4 step (what a controller
calling the model does; Python dispatch included), and `scan`, a jitted `lax.scan` over
`--scan-steps` steps as the public `rollout` runs it (no dispatch per step). JAX computes in
float32 unless `--x64` (delan's predictor runs f64).

Single-threaded XLA as run-jax.sh sets it; pin the process yourself, e.g.

  taskset -c 1 ~/.cache/public-delan-venv/bin/python tools/jax_rollout.py \
      /work/shared/anchors/public-delan --json

The venv is run-jax.sh's (jax 0.4.35, jaxlib 0.4.35, dm-haiku 0.0.13): `ANCHOR_VENV`, or
~/.cache/public-delan-venv. Prints one JSON object with `--json`, a table otherwise.
"""
import argparse
import functools
import json
import os
import sys
import time

# Single-threaded XLA before jax is imported (run-jax.sh's settings).
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)


def parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("anchor", help="the public DeLaN checkout (../shared/anchors/public-delan)")
    p.add_argument("--batches", default="1,512", help="comma-separated batch sizes")
    p.add_argument("--seconds", type=float, default=2.0, help="time per measurement")
    p.add_argument("--repeats", type=int, default=5, help="measurements per row (median kept)")
    p.add_argument("--scan-steps", type=int, default=1000, help="steps per jitted scan")
    p.add_argument("--x64", action="store_true", help="float64 (jax_enable_x64)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    return p.parse_args()


def main():
    args = parse()
    anchor = os.path.abspath(args.anchor)
    pkg = os.path.join(anchor, "deep_lagrangian_networks")
    if not os.path.isdir(pkg):
        sys.exit(
            f"jax_rollout.py: no public DeLaN code at {anchor} (wanted {pkg}). A fresh clone "
            "of delan has no ../shared; pass the directory of a checkout of "
            "milutter/deep_lagrangian_networks (the anchor is commit 18a943d)."
        )
    sys.path.insert(0, anchor)
    try:
        import jax
        import jax.numpy as jnp
        import haiku as hk
    except ImportError as e:
        sys.exit(
            f"jax_rollout.py: {e}; run with the anchor's venv (run-jax.sh sets it up: "
            "jax==0.4.35 jaxlib==0.4.35 dm-haiku==0.0.13)"
        )
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import deep_lagrangian_networks.jax_DeLaN_model as delan
    import deep_lagrangian_networks.jax_HNN_model as hnn
    from deep_lagrangian_networks.jax_integrator import runge_kutta_4

    n_dof, dt = 2, 0.01
    shape = (64, 64)
    dtype = jnp.float64 if args.x64 else jnp.float32
    # name: (energy function, forward model, diagonal shift, the forward model's keyword)
    models = {
        "lagrangian": (delan.structured_lagrangian_fn, delan.forward_model, 2.0, "lagrangian"),
        "hamiltonian": (hnn.structured_hamiltonian_fn, hnn.forward_model, 0.0, "hamiltonian"),
        "blackbox-hamiltonian": (
            hnn.blackbox_hamiltonian_fn, hnn.forward_model, 0.0, "hamiltonian"),
    }
    out = {
        "jax": jax.__version__,
        "haiku": hk.__version__,
        "dtype": "float64" if args.x64 else "float32",
        "backend": jax.default_backend(),
        "n_dof": n_dof,
        "hidden": list(shape),
        "activation": "tanh",
        "features": "trig",
        "integrator": "rk4",
        "dt": dt,
    }
    for name, (energy_fn, forward_fn, shift, keyword) in models.items():
        fn = hk.transform(
            functools.partial(
                energy_fn,
                n_dof=n_dof,
                shape=shape,
                activation=jnp.tanh,
                epsilon=0.1,
                shift=shift,
            )
        )
        z = jnp.zeros(n_dof, dtype)
        params = fn.init(jax.random.PRNGKey(0), z, z)
        params = jax.tree.map(lambda a: a.astype(dtype), params)
        fwd = functools.partial(forward_fn, n_dof=n_dof, **{keyword: fn.apply})

        @jax.jit
        def step(params, x0, x1, u):
            return runge_kutta_4(params, None, x0, x1, u, fwd, dt)

        @jax.jit
        def scan(params, x0, x1, u):
            def body(x, _):
                return step(params, x[0], x[1], u), None

            (x0, x1), _ = jax.lax.scan(body, (x0, x1), None, length=args.scan_steps)
            return x0, x1

        rows = {}
        for b in [int(v) for v in args.batches.split(",")]:
            q = jnp.full((b, n_dof), 0.3, dtype)
            v = jnp.full((b, n_dof), 0.1, dtype)
            u = jnp.full((b, n_dof), 0.05, dtype)

            def per_step():
                x0, x1 = q, v
                for _ in range(3):  # warm-up: compile, then caches
                    x0, x1 = step(params, x0, x1, u)
                jax.block_until_ready(x0)
                t = time.perf_counter()
                n = 0
                x0, x1 = q, v
                while True:
                    for _ in range(20):
                        x0, x1 = step(params, x0, x1, u)
                    n += 20
                    jax.block_until_ready(x0)
                    el = time.perf_counter() - t
                    if el > args.seconds:
                        return n / el

            def per_scan():
                jax.block_until_ready(scan(params, q, v, u))
                t = time.perf_counter()
                n = 0
                while True:
                    jax.block_until_ready(scan(params, q, v, u))
                    n += args.scan_steps
                    el = time.perf_counter() - t
                    if el > args.seconds:
                        return n / el

            def median(f):
                xs = sorted(f() for _ in range(args.repeats))
                return xs[len(xs) // 2]

            rows[f"batch_{b}_rk4_step"] = median(per_step)
            rows[f"batch_{b}_rk4_scan"] = median(per_scan)
        out[name] = rows
    if args.json:
        print(json.dumps(out))
        return
    print(f"jax {out['jax']} ({out['dtype']}, {out['backend']}), RK4 steps per second:")
    for name in models:
        for k, val in out[name].items():
            print(f"  {name:20s} {k:22s} {val:12.0f}")


if __name__ == "__main__":
    main()
