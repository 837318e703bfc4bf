"""Per-task success of the rules that know nothing on a suite, under a detector box rule and a
least start distance: the measurements apex-v2's `distance` and `confirm_box` were chosen by.

    python benchmarks/suite_tuning.py data/apex-v2 --methods safe-random straight --seeds 2 \
        --min-box 0.0390625 --min-distance 0 --out benchmarks/results/suite-v2-cpu/tuning.json

Writes {"tasks", "euclidean", "route", method: [[success per task] per seed]} after each method;
prints SR per method and per 10 m band of start distance. Frames: 64 x 64 mapping and
256 x 256 grounding (the CPU's difficulty report). --min-box can only raise the box: the runner
applies the dataset's own `TaskConfig.confirm_box` as well (apex-v2 as shipped: 30 / 512)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

from apex_jax.agent import methods
from apex_jax.core.geometry import Camera
from apex_jax.experiments import evaluation
from apex_jax.experiments.flags import positive_int
from apex_jax.sim.env import AerialObjectNav, EnvConfig
from apex_jax.sim.perception.detector import DetectorParams, suite_detector
from apex_jax.sim.tasks import load_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("--methods", nargs="+", default=["safe-random"])
    parser.add_argument("--seeds", type=positive_int("--seeds"), default=2)
    parser.add_argument("--min-box", type=float, default=DetectorParams().min_box_fraction)
    parser.add_argument("--min-distance", type=float, default=0.0)
    parser.add_argument("--batch", type=positive_int("--batch"), default=40)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    data = load_dataset(args.dataset)
    cameras = {
        "camera": Camera(64, 64, max_depth=100.0),
        "detector_camera": Camera(256, 256, max_depth=100.0),
    }
    detector = suite_detector(DetectorParams(), args.min_box)
    config = evaluation.EvalConfig(detector=detector, **cameras)
    env = AerialObjectNav(data, "eval", evaluation.eval_env_config(config, EnvConfig()))
    tasks = data.tasks("eval")
    euclid = np.asarray(tasks.euclidean)
    chosen = np.nonzero(euclid >= args.min_distance)[0]
    out = {
        "command": vars(args),
        "device": jax.devices()[0].device_kind,
        "jax_version": jax.__version__,
        "tasks": chosen.tolist(),
        "euclidean": euclid[chosen].tolist(),
        "route": np.asarray(tasks.route_length)[chosen].tolist(),
    }
    for method in args.methods:
        act, grounding = methods.actor(method, env)
        run = dataclasses.replace(config, grounding=grounding)
        start, runs = time.perf_counter(), []
        for seed in range(args.seeds):
            key = jax.random.PRNGKey(seed)
            record = evaluation.evaluate(env, act, chosen, key, run, args.batch)[0]
            runs.append(np.asarray(record.success).tolist())
        out[method] = runs
        success = np.mean(runs, axis=0)
        bands = {
            f"{lo}-{lo + 10} m": round(float(success[(euclid[chosen] // 10) == lo // 10].mean()), 3)
            for lo in range(int(euclid[chosen].min()) // 10 * 10, 100, 10)
        }
        took = time.perf_counter() - start
        print(f"{method}: SR {100 * success.mean():.1f} % ({took:.0f} s) by start distance {bands}")
        with open(args.out, "w") as f:
            json.dump(out, f)


if __name__ == "__main__":
    main()
