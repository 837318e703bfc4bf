"""Score methods on the evaluation suite with the paper's metrics (Tables 1, 3 and 4 layout).

    python eval.py --checkpoint runs/default --methods apex,random,fbe,heuristic,no-tg

Every task of the eval split (12 scenes x 10: 9 seen, 3 unseen) is flown once per method for
up to 200 decisions with online attraction (simulated CAP + SEG) and target grounding
(`apex_jax.evaluation`). Writes under --out: episodes.jsonl (one row per method and task),
summary.json (seen / unseen / overall per method), table.md (the markdown tables printed last)
and trajectory PNGs of the first --plots tasks per method.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from apex_jax import evaluation, metrics
from apex_jax.env import AerialObjectNav, EnvConfig
from apex_jax.sim import render
from apex_jax.sim.tasks import load_dataset
from apex_jax.training import DEFAULT_DATASET, load_policy


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="a train.py run folder (its policy.npz); needed by apex and no-tg")
    parser.add_argument("--methods", default="apex,random,fbe,heuristic,no-tg")
    parser.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    parser.add_argument("--out", type=Path, default=None,
                        help="default: CHECKPOINT/eval, or runs/eval without a checkpoint")
    parser.add_argument("--max-steps", type=int, default=evaluation.EvalConfig().max_steps)
    parser.add_argument("--tasks", type=int, default=None, help="only the first N eval tasks")
    parser.add_argument("--batch", type=int, default=40, help="tasks flown at once")
    parser.add_argument("--greedy", action="store_true", help="argmax actions of the policy")
    parser.add_argument("--backend", default="warp", choices=render.BACKENDS)
    parser.add_argument("--plots", type=int, default=3, help="trajectory PNGs per method")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-progress", action="store_true")
    return parser.parse_args(argv)


def episode_rows(method: str, tasks, record: metrics.EpisodeRecord, rollout, seen) -> list:
    """JSON-ready per-episode rows of one method."""
    error = metrics.navigation_error(record.final_point, record.targets)
    spl = metrics.spl(record.success, record.geodesic, record.path_length)
    return [{"method": method, "task": int(task), "seen": bool(seen[i]),
             "success": bool(record.success[i]), "detected": bool(record.detected[i]),
             "oracle": bool(record.oracle[i]), "ne_m": float(error[i]), "spl": float(spl[i]),
             "path_m": float(record.path_length[i]), "geodesic_m": float(record.geodesic[i]),
             "collided": bool(record.collided[i]),
             "out_of_bounds": bool(rollout.out_of_bounds[i]),
             "safe_distance_m": float(record.safe_distance[i]), "steps": int(record.steps[i]),
             "final_point": record.final_point[i].tolist()}
            for i, task in enumerate(tasks)]


def plot_episodes(env, dataset, method, tasks, record, trajectories, out_dir, count):
    """Top-down pictures of the first `count` episodes: path, start, targets, estimate."""
    from apex_jax.viz import plot_task, plt

    split = env.arrays.tasks
    for i, task in enumerate(tasks[:count]):
        start = np.asarray(split.start[task])
        path = np.concatenate([start[None], trajectories[i, :max(int(record.steps[i]), 1)]])
        ax = plot_task(dataset.labels[int(split.scene[task])], start, np.asarray(
            split.targets[task]), path, dataset.spec.voxel_size,
            f"{method}, task {task}: {env.descriptions[task]} "
            f"({'success' if record.success[i] else 'failure'})")
        if record.detected[i]:
            ax.scatter([record.final_point[i, 0]], [record.final_point[i, 1]], marker="X", s=140,
                       c="cyan", edgecolors="k", label="estimate", zorder=5)
            ax.legend(loc="lower right", fontsize=8)
        ax.figure.savefig(out_dir / f"{method}_task{task:03d}.png", dpi=70)
        plt.close(ax.figure)


def main(argv=None) -> None:
    args = parse_args(argv)
    methods = [name.strip() for name in args.methods.split(",") if name.strip()]
    unknown = [name for name in methods if name not in evaluation.METHODS]
    if unknown:
        raise SystemExit(f"unknown methods {unknown}; choose from {list(evaluation.METHODS)}")
    out = args.out or (args.checkpoint / "eval" if args.checkpoint else Path("runs/eval"))
    out.mkdir(parents=True, exist_ok=True)
    policy = None
    if any(evaluation.METHODS[name][0] == "policy" for name in methods):
        if args.checkpoint is None:
            raise SystemExit("methods apex and no-tg need --checkpoint RUN_DIR")
        policy, _ = load_policy(args.checkpoint)

    dataset = load_dataset(args.dataset)
    config = evaluation.EvalConfig(max_steps=args.max_steps)
    env = AerialObjectNav(dataset, "eval", evaluation.eval_env_config(
        config, EnvConfig().with_backend(args.backend)))
    tasks = np.arange(env.num_tasks if args.tasks is None else min(args.tasks, env.num_tasks))
    seen = np.asarray(env.arrays.tasks.seen)[tasks]
    results, rows = {}, []
    for number, name in enumerate(methods):
        act, grounding = evaluation.method_actor(name, env, policy, args.greedy)
        started = time.perf_counter()

        def progress(done, name=name, number=number, started=started):
            if not args.no_progress:
                sys.stderr.write(f"\r{name:10} [{number + 1}/{len(methods)}] {done}/{len(tasks)}"
                                 f" tasks, {time.perf_counter() - started:6.1f} s")
                sys.stderr.flush()

        record, rollout, trajectories = evaluation.evaluate(
            env, act, tasks, jax.random.PRNGKey(args.seed),
            dataclasses.replace(config, grounding=grounding), args.batch, progress)
        if not args.no_progress:
            sys.stderr.write("\n")
        results[name] = metrics.summarize_groups(record, seen)
        rows += episode_rows(name, tasks, record, rollout, seen)
        plot_episodes(env, dataset, name, tasks, record, trajectories, out, args.plots)

    with (out / "episodes.jsonl").open("w") as handle:
        handle.writelines(json.dumps(row) + "\n" for row in rows)
    summary = {"command": " ".join(["python", *sys.argv]), "device": jax.devices()[0].device_kind,
               "jax_version": jax.__version__, "checkpoint": str(args.checkpoint),
               "max_steps": args.max_steps, "tasks": len(tasks), "seen": int(seen.sum()),
               "results": results}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    table = (f"{metrics.markdown_table(results)}\n\n{metrics.markdown_safety_table(results)}\n")
    (out / "table.md").write_text(table)
    print(f"\n{len(tasks)} tasks ({int(seen.sum())} seen), {args.max_steps} steps -> {out}\n")
    print(table)


if __name__ == "__main__":
    main()
