#!/usr/bin/env python3
"""Trains the public JAX code's structured HNN on the character data, the reference for
`delan train --prior hamiltonian --fit forward` (issue 30).

What is trained: `jax_HNN_model.structured_hamiltonian_fn`, H(q, p) = 1/2 p^T M^-1(q) p + V(q),
M^-1 = L L^T with L's diagonal softplus(l_d + 0.0) + 0.1 (delan's
`HamiltonianConfig::PUBLIC_HNN`: diag_shift 0, diag_offset 0.1, eps 0, separate potential
network), two hidden layers of 64 tanh units on [cos q, sin q] (the public networks always
have these features), haiku's initialisation, float32. The loss is the public
`jax_HNN_model.forward_loss_fn`: 1/2 (mean_b sum_j (qd - qd_hat)^2 / var(qd_j)
+ mean_b sum_j (pd - pd_hat)^2 / var(pd_j)), with (qd_hat, pd_hat) = (dH/dp, tau - dH/dq)
at the data's (q, p) and the training set's variances. AdamW (optax) lr 1e-4, weight decay
1e-5, batches of 512 from the public ReplayMemory (shuffled each epoch, the last partial batch
dropped), 5,000 epochs, as the public DeLaN example (`jax_example_DeLaN.py`) trains; the
split is that example's: test characters e, q, v (`utils.load_dataset`).

The momenta: the public pickle carries `p` and `pdot` per character. They are the simulator's
(true) momenta, p = M_true(q) qd exactly (checked against the pickle's `mass_matrix`), and
pdot = dp/dt; this script feeds them to the loss as the public code does. The learned model's
own momentum is not used in training.

Timing: the jitted update is compiled, and run once on a full training batch (its result
thrown away), before the clock starts; `train_seconds` is the wall time of the 5,000 epochs
(Python batching and dispatch included, as the public example times itself), `train_cpu_seconds`
the process CPU time over the same span.

Test metrics (on e, q, v; every MSE is mean over samples of the sum over joints, as the public
example's "Torque MSE" and `delan eval`):

  forward_loss        forward_loss_fn on the test set (train-set variances)
  torque_mse_p        tau_hat = pd + dH/dq at the data's (q, p, pd)  (public inverse_model)
  accel_mse_p         qdd_hat = d/dt dH/dp along the model's own flow at the data's (q, p):
                      jax.jvp of dH/dp(q, p) with tangent (qd_hat, pd_hat) = H_pq qd_hat + H_pp pd_hat
  torque_mse, accel_mse   the same quantities from (q, qd, qdd, tau) only, through the model's
                      Legendre map, as delan evaluates its hamiltonian prior: p_hat = H_pp(q)^-1 qd
                      (H_pp = M^-1, so dH/dp(q, p_hat) = qd);
                      qdd_hat = jvp of dH/dp at (q, p_hat) along (qd, tau - dH/dq(q, p_hat))
                      (= M^-1 (tau - c - g));
                      tau_hat = d/dt p_hat + dH/dq(q, p_hat), d/dt p_hat = jvp of p_hat(q, qd)
                      along (qd, qdd) (= M qdd + c + g)

Run with run-jax.sh's venv, pinned, e.g.

  echo -20 > /proc/self/autogroup; taskset -c 1 ~/.cache/public-delan-venv/bin/python \
      tools/jax_hnn.py /work/shared/anchors/public-delan --seed 0 --json

`ANCHOR_DIR` is a checkout of milutter/deep_lagrangian_networks (the anchor is commit 18a943d)
with its data/character_data.pickle; its `stub/` (a torch stand-in, utils.py imports torch) is
put on the path when present. Single-threaded XLA as run-jax.sh sets it.
"""
import argparse
import functools
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)


def parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("anchor", help="the public DeLaN checkout (../shared/anchors/public-delan)")
    p.add_argument("--seed", type=int, required=True, help="numpy batch order and haiku init")
    p.add_argument("--epochs", type=int, default=5000, help="passes over the training set")
    p.add_argument("--log-every", type=int, default=500, help="epochs between stderr lines")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    return p.parse_args()


def main():
    args = parse()
    anchor = os.path.abspath(args.anchor)
    pkg = os.path.join(anchor, "deep_lagrangian_networks")
    pickle_path = os.path.join(anchor, "data", "character_data.pickle")
    if not os.path.isdir(pkg) or not os.path.isfile(pickle_path):
        sys.exit(
            f"jax_hnn.py: no public DeLaN code at {anchor} (wanted {pkg} and {pickle_path}). "
            "A fresh clone of delan has no ../shared; pass the directory of a checkout of "
            "milutter/deep_lagrangian_networks (the anchor is commit 18a943d)."
        )
    sys.path.insert(0, anchor)
    if os.path.isdir(os.path.join(anchor, "stub")):
        sys.path.insert(0, os.path.join(anchor, "stub"))
    try:
        import numpy as np
        import jax
        import jax.numpy as jnp
        import haiku as hk
        import optax
    except ImportError as e:
        sys.exit(
            f"jax_hnn.py: {e}; run with the anchor's venv (run-jax.sh sets it up: jax==0.4.35 "
            "jaxlib==0.4.35 dm-haiku==0.0.13 optax==0.2.4 dill)"
        )
    import deep_lagrangian_networks.jax_HNN_model as hnn
    from deep_lagrangian_networks.replay_memory import ReplayMemory
    from deep_lagrangian_networks.utils import load_dataset

    # The public example seeds numpy (the replay memory's order) and jax from one seed.
    np.random.seed(args.seed)
    rng_key = jax.random.PRNGKey(args.seed)

    train, test, _, dt = load_dataset(filename=pickle_path, test_label=["e", "q", "v"])
    train_labels, tr_q, tr_qd, tr_qdd, tr_p, tr_pd, tr_tau = train
    test_labels, te_q, te_qd, te_qdd, te_p, te_pd, te_tau = test[:7]
    n_dof = tr_q.shape[-1]
    batch, shape = 512, (64, 64)

    mem = ReplayMemory(tr_q.shape[0], batch, ((n_dof,),) * 5)
    mem.add_samples([tr_q, tr_qd, tr_p, tr_pd, tr_tau])

    fn = hk.transform(
        functools.partial(
            hnn.structured_hamiltonian_fn,
            n_dof=n_dof,
            shape=shape,
            activation=jnp.tanh,
            epsilon=0.1,
            shift=0.0,
        )
    )
    hamiltonian = fn.apply  # (params, key, q, p) -> H, one sample
    rng_key, init_key = jax.random.split(rng_key)
    params = fn.init(init_key, jnp.zeros(n_dof), jnp.zeros(n_dof))

    optimizer = optax.adamw(learning_rate=1e-4, weight_decay=1e-5)
    opt_state = optimizer.init(params)
    loss_fn = functools.partial(
        hnn.forward_loss_fn,
        hamiltonian=hamiltonian,
        n_dof=n_dof,
        norm_tau=jnp.var(tr_tau, axis=0),
        norm_qd=jnp.var(tr_qd, axis=0),
        norm_pd=jnp.var(tr_pd, axis=0),
    )

    @jax.jit
    def update(params, opt_state, q, qd, p, pd, tau):
        (_, logs), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, q, qd, p, pd, tau)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, logs

    # Warm-up at the training batch shape (compile); the result is discarded.
    t0 = time.perf_counter()
    first = [jnp.array(x) for x in next(iter(mem))]
    _, _, logs = update(params, opt_state, *first)
    jax.block_until_ready(logs)
    compile_seconds = time.perf_counter() - t0

    t0, c0 = time.perf_counter(), time.process_time()
    history = []
    for epoch in range(1, args.epochs + 1):
        n = 0
        logs = jax.tree.map(lambda x: x * 0.0, logs)
        for data in mem:
            params, opt_state, batch_logs = update(params, opt_state, *[jnp.array(x) for x in data])
            n += 1
            logs = jax.tree.map(lambda x, y: x + y, logs, batch_logs)
        logs = jax.tree.map(lambda x: x / n, logs)
        if epoch == 1 or epoch % args.log_every == 0 or epoch == args.epochs:
            loss = float(logs["loss"])
            history.append((epoch, loss))
            print(f"epoch {epoch:05d} {time.perf_counter() - t0:7.1f}s loss {loss:.3e}",
                  file=sys.stderr)
    jax.block_until_ready(params)
    train_seconds = time.perf_counter() - t0
    train_cpu_seconds = time.process_time() - c0

    # ---- test metrics ----
    q, qd, qdd, p, pd, tau = (jnp.array(x) for x in (te_q, te_qd, te_qdd, te_p, te_pd, te_tau))
    test_loss, _ = loss_fn(params, q, qd, p, pd, tau)

    def grads(q1, p1):  # dH/dq, dH/dp of one sample
        return jax.grad(hamiltonian, argnums=(2, 3))(params, None, q1, p1)

    def flow(q1, p1, tau1):  # (qd_hat, pd_hat) of Hamilton's equations
        dq, dp = grads(q1, p1)
        return dp, tau1 - dq

    def accel(q1, p1, qd_dir, pd_dir):  # d/dt dH/dp along (qd_dir, pd_dir)
        return jax.jvp(lambda a, b: grads(a, b)[1], (q1, p1), (qd_dir, pd_dir))[1]

    def metrics_p(q1, p1, pd1, tau1):  # at the data's momenta
        qd_hat, pd_hat = flow(q1, p1, tau1)
        return pd1 + grads(q1, p1)[0], accel(q1, p1, qd_hat, pd_hat)

    def legendre(q1, qd1):  # p_hat with dH/dp(q, p_hat) = qd; H_pp = M^-1(q) for this H
        hpp = jax.hessian(hamiltonian, argnums=3)(params, None, q1, jnp.zeros_like(q1))
        return jnp.linalg.solve(hpp, qd1)

    def metrics_qd(q1, qd1, qdd1, tau1):  # from (q, qd, qdd, tau), as delan evaluates
        p_hat, pd_meas = jax.jvp(legendre, (q1, qd1), (qd1, qdd1))
        dq = grads(q1, p_hat)[0]
        qdd_hat = accel(q1, p_hat, qd1, tau1 - dq)
        return pd_meas + dq, qdd_hat

    tau_p, qdd_p = jax.jit(jax.vmap(metrics_p))(q, p, pd, tau)
    tau_v, qdd_v = jax.jit(jax.vmap(metrics_qd))(q, qd, qdd, tau)

    def mse(a, b):
        return float(np.mean(np.sum((np.asarray(a, np.float64) - np.asarray(b)) ** 2, axis=-1)))

    out = {
        "tool": "jax_hnn.py",
        "jax": jax.__version__,
        "haiku": hk.__version__,
        "optax": optax.__version__,
        "dtype": str(jnp.zeros(1).dtype),
        "backend": jax.default_backend(),
        "seed": args.seed,
        "epochs": args.epochs,
        "batch": batch,
        "hidden": list(shape),
        "train": list(train_labels),
        "test": list(test_labels),
        "train_samples": int(tr_q.shape[0]),
        "test_samples": int(te_q.shape[0]),
        "compile_seconds": compile_seconds,
        "train_seconds": train_seconds,
        "train_cpu_seconds": train_cpu_seconds,
        "final_train_loss": history[-1][1],
        "loss_history": history,
        "test_forward_loss": float(test_loss),
        "test_torque_mse": mse(tau_v, te_tau),
        "test_accel_mse": mse(qdd_v, te_qdd),
        "test_torque_mse_p": mse(tau_p, te_tau),
        "test_accel_mse_p": mse(qdd_p, te_qdd),
    }
    if args.json:
        print(json.dumps(out))
        return
    print(f"jax {out['jax']} ({out['dtype']}), seed {args.seed}, {args.epochs} epochs")
    for k in ("compile_seconds", "train_seconds", "train_cpu_seconds", "final_train_loss",
              "test_forward_loss", "test_torque_mse", "test_accel_mse", "test_torque_mse_p",
              "test_accel_mse_p"):
        print(f"  {k:20s} {out[k]:.4g}")


if __name__ == "__main__":
    main()
