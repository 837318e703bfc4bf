"""The paper's Table 2: train one policy per exploration weight alpha, evaluate each as APEX.

    python -m benchmarks.alpha_sweep --alphas 0.05 0.1 0.2 0.5 0.8 1.0 -- --num-envs 4096 \
        --total-steps 1000000 --out runs/alpha

Everything after `--` is passed to train.py's parser (alpha and --out are set per run: OUT/
alpha_<a>). Each policy flies the whole evaluation suite with the detector (`eval.py`'s apex
method). Writes OUT/alpha_sweep.json and OUT/alpha_sweep.md and prints the table last.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import jax
import numpy as np

from apex_jax.agent import methods
from apex_jax.agent.policy import load_policy
from apex_jax.core.config import doc_summary, replace_path
from apex_jax.experiments import evaluation, metrics, training
from apex_jax.experiments.benchmarking import provenance
from apex_jax.experiments.flags import parse_train_args
from apex_jax.sim.env import EnvConfig
from apex_jax.sim.splits import open_env


def main() -> None:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("--alphas", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.5, 0.8, 1.0])
    parser.add_argument("--max-steps", type=int, default=evaluation.EvalConfig().max_steps)
    parser.add_argument("--batch", type=int, default=120, help="eval tasks flown at once")
    parser.add_argument("--tasks", type=int, default=None, help="only the first N eval tasks")
    args, rest = parser.parse_known_args()
    rest = [arg for arg in rest if arg != "--"]
    base, train_args = parse_train_args(rest)
    config = evaluation.EvalConfig(max_steps=args.max_steps)

    env = open_env(
        train_args.dataset,
        "eval",
        evaluation.eval_env_config(config, EnvConfig(backend=base.env.backend)),
        build=True,
        log=print,
    )
    tasks = np.arange(env.num_tasks if args.tasks is None else min(args.tasks, env.num_tasks))
    results = {}
    for alpha in args.alphas:
        run_dir = train_args.out / f"alpha_{alpha:g}"
        training.train(
            replace_path(base, "env.reward_params.alpha", alpha),
            run_dir,
            train_args.dataset,
            progress=not train_args.no_progress,
        )
        policy, _ = load_policy(run_dir)
        act, grounding = methods.actor("apex", env, policy)
        record, _, _ = evaluation.evaluate(
            env,
            act,
            tasks,
            jax.random.PRNGKey(0),
            dataclasses.replace(config, grounding=grounding),
            args.batch,
        )
        results[f"alpha={alpha:g}"] = metrics.summarize_groups(
            record, np.asarray(env.arrays.tasks.seen)[tasks]
        )
        print(f"alpha {alpha:g}: {results[f'alpha={alpha:g}']['overall']}", flush=True)

    table = metrics.markdown_table(results)
    out = train_args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "alpha_sweep.md").write_text(table + "\n")
    (out / "alpha_sweep.json").write_text(
        json.dumps(
            provenance(base, eval_config=config, train_config=base.to_json(), results=results),
            indent=2,
        )
        + "\n"
    )
    print(table)


if __name__ == "__main__":
    main()
