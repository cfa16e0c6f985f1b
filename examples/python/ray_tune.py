"""A hyperparameter sweep of DeLaN on Ray Tune: prior x width x learning rate x seed, the
ASHA scheduler stopping weak trials early on the validation loss that delan.train's
callback reports.

    python examples/python/ray_tune.py --num-samples 16 --epochs 400
    # on a cluster: `ray start --head` on one machine, `ray start --address HEAD:6379` on
    # the others, then
    python examples/python/ray_tune.py --address HEAD:6379 --num-samples 200

Prints the best configuration as one JSON line. The test characters (e, q, v) are never
seen: trials train on the other trajectories and validate on their last 20 % in time.
"""
import argparse
import json
import os
import pathlib
import time

import ray
from ray import tune
from ray.tune.schedulers import ASHAScheduler

import delan

DATA = pathlib.Path(__file__).resolve().parents[2] / "data" / "character_data.npz"


def trial(config, epochs, eval_every, data):
    train, _ = delan.Dataset.from_npz(data).split(test=["e", "q", "v"])

    def report(epoch, metrics):
        if metrics["validation_mse"] is not None:
            tune.report({"validation_mse": metrics["validation_mse"], "epoch": epoch})
        return True

    delan.train(
        train,
        prior=config["prior"],
        width=config["width"],
        lr=config["lr"],
        seed=config["seed"],
        epochs=epochs,
        val_tail=0.2,
        eval_every=eval_every,
        # Early stopping is ASHA's job here.
        patience=epochs,
        callback=report,
        callback_every=eval_every,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-samples", type=int, default=16, help="trials")
    ap.add_argument("--epochs", type=int, default=400, help="epochs per trial at most")
    ap.add_argument("--address", default=None, help="an existing Ray cluster (default: a local Ray on this machine's cores)")
    ap.add_argument("--data", default=str(DATA))
    args = ap.parse_args()
    if args.address:
        ray.init(address=args.address)
    else:
        ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
    eval_every = max(1, args.epochs // 10)
    space = {
        "prior": tune.choice(["energy", "thesis", "friction"]),
        "width": tune.choice([16, 32, 64]),
        "lr": tune.loguniform(1e-4, 1e-2),
        "seed": tune.randint(0, 1000),
    }
    scheduler = ASHAScheduler(max_t=args.epochs, grace_period=max(eval_every, args.epochs // 4), reduction_factor=2, time_attr="epoch")
    tuner = tune.Tuner(
        tune.with_resources(
            tune.with_parameters(trial, epochs=args.epochs, eval_every=eval_every, data=args.data),
            {"cpu": 1},
        ),
        param_space=space,
        tune_config=tune.TuneConfig(metric="validation_mse", mode="min", scheduler=scheduler, num_samples=args.num_samples),
    )
    start = time.monotonic()
    results = tuner.fit()
    wall = time.monotonic() - start
    best = results.get_best_result()
    print(
        json.dumps(
            {
                "best_config": best.config,
                "validation_mse": best.metrics["validation_mse"],
                "epochs": best.metrics["epoch"],
                "trials": len(results),
                "errors": len(results.errors),
                "wall_seconds": round(wall, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
