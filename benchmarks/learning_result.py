"""Learning result: train with `train.py`'s pipeline, then compare the trained policy with a
random policy on the 36 training tasks (success rate and mean return of full episodes).

    python -m benchmarks.learning_result --num-envs 4096 --total-steps 1000000 --out runs/learn

Each policy flies every training task `--episodes` times in the training env (offline
attraction, the full stage-2 reward, 100 steps, success within 10 m ends an episode), each
episode counted once from its reset to its first end. Writes
runs/benchmarks/learning-<device>.json (or --results) with the run's command, device, the
training curve rows and both policies' scores, and a PNG of the learning curve with the random
policy's level dashed, and prints a short table last.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

from apex_jax.agent.policy import load_policy
from apex_jax.core.config import doc_summary
from apex_jax.experiments import training
from apex_jax.experiments.benchmarking import provenance, result_path
from apex_jax.experiments.flags import parse_train_args
from apex_jax.experiments.scoring import compare_with_random, format_scores
from apex_jax.experiments.viz import plot_learning_curve
from apex_jax.sim.splits import open_env


def main() -> None:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("--episodes", type=int, default=8, help="per training task")
    parser.add_argument("--results", type=Path, default=None)
    parser.add_argument(
        "--skip-training",
        action="store_true",
        help="score the run already in --out instead of training it",
    )
    args, rest = parser.parse_known_args()
    config, train_args = parse_train_args(rest)
    started = time.perf_counter()
    if not args.skip_training:
        training.train(
            config, train_args.out, train_args.dataset, progress=not train_args.no_progress
        )
    train_wall = time.perf_counter() - started
    rows = [
        json.loads(line) for line in (train_args.out / "metrics.jsonl").read_text().splitlines()
    ]

    env = open_env(train_args.dataset, "train", config.env, build=True, log=print)
    policy, meta = load_policy(train_args.out)
    scores = compare_with_random(env, policy, args.episodes, jax.random.PRNGKey(12345))
    result = provenance(config)
    device = result["device"]
    out = args.results or result_path("learning")
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_learning_curve(
        rows,
        out.with_suffix(".png"),
        baseline=scores["random"],
        title=f"{config.total_steps} env steps, {config.ppo.num_envs} envs, {device}",
    )
    tail = rows[-max(len(rows) // 5, 1) :]
    result.update(
        {
            "train_config": config.to_json(),
            "policy_update": meta["update"],
            "train_wall_s_including_compile": train_wall if not args.skip_training else None,
            "scores": scores,
            "curve": rows,
            "last_fifth_return_slope_per_update": float(
                np.polyfit([r["update"] for r in tail], [r["episode_return"] for r in tail], 1)[0]
            )
            if len(tail) > 1
            else None,
        }
    )
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\n{device}  jax {result['jax_version']}  training {train_wall:.0f} s -> {out}")
    print(format_scores(scores))


if __name__ == "__main__":
    main()
