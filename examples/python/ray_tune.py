"""A hyperparameter sweep of DeLaN on Ray Tune: prior x width x learning rate x seed, the
ASHA scheduler stopping weak trials early on the validation loss that delan.train's
callback reports.

    python examples/python/ray_tune.py --num-samples 16 --epochs 400
    # on a cluster: `ray start --head` on one machine, `ray start --address HEAD:6379` on
    # the others, then
    python examples/python/ray_tune.py --address HEAD:6379 --num-samples 200

Prints the best configuration as one JSON line, and the best model itself comes back to
the driver: each trial that runs its full budget (ASHA's survivors) ends by saving its
model as a delan checkpoint into a Ray Tune checkpoint, and the driver loads the best of
those with ``delan.load``. The test characters (e, q, v) are never seen by the search: trials
train on the other trajectories and validate on their last 20 % in time; the driver scores
the returned model on them once, after the choice.
"""
import argparse
import json
import os
import pathlib
import tempfile
import time

import ray
from ray import tune
from ray.tune.schedulers import ASHAScheduler

import delan

DATA = pathlib.Path(__file__).resolve().parents[2] / "data" / "character_data.npz"


def trial(config, epochs, eval_every, data):
    train, _ = delan.Dataset.from_npz(data).split(test=["e", "q", "v"])

    def report(epoch, metrics):
        # The last epoch is reported below, with the model: ASHA ends a trial at max_t, so
        # a report of it here would end the trial before its model is saved.
        if metrics["validation_mse"] is not None and epoch < epochs:
            tune.report({"validation_mse": metrics["validation_mse"], "epoch": epoch})
        return True

    model = delan.train(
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
    # The trained model (its best validated weights) travels back as a checkpoint.
    out = pathlib.Path(tempfile.mkdtemp(prefix="delan-trial-")) / "model"
    model.save(str(out))
    tune.report(
        {"validation_mse": model.result["validation"]["torque_mse"], "epoch": epochs},
        checkpoint=tune.Checkpoint.from_directory(out),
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
    # The best of the trials that ran their full budget, by their final (best validated)
    # error, loaded here in the driver.
    finished = [r for r in results if r.checkpoint is not None and r.error is None]
    returned = min(finished, key=lambda r: r.metrics["validation_mse"])
    with returned.checkpoint.as_directory() as d:
        model = delan.load(d)
    _, test = delan.Dataset.from_npz(args.data).split(test=["e", "q", "v"])
    print(
        json.dumps(
            {
                "best_config": best.config,
                "validation_mse": best.metrics["validation_mse"],
                "epochs": best.metrics["epoch"],
                "trials": len(results),
                "errors": len(results.errors),
                "wall_seconds": round(wall, 1),
                "returned_model": {
                    "config": returned.config,
                    "validation_mse": returned.metrics["validation_mse"],
                    "of_finished_trials": len(finished),
                    "kind": model.kind,
                    "test_torque_mse": model.evaluate(test)["torque_mse"],
                },
            }
        )
    )


if __name__ == "__main__":
    main()
