"""The paper's Table 3 on this stack: step latency (time between consecutive actions) and
success of the agent runtime, asynchronous against stop-and-think, over the same tasks with the
same policy and the same model latencies.

    python -m benchmarks.async_bench --checkpoint runs/default --tasks 6 --max-steps 40 --clock 0.2

Each task is flown twice by `experiments.runtime_eval.fly_task` (oracle perception with the
given latencies, the simulator as the world): once with the three workers, once in sequence.
--clock scales every modelled second (flights: forward 10 m at 3 m/s, turns at 45 deg/s; model
calls: --describe-s, --segment-s, --detect-s), so a run takes clock x its modelled time; the
step latencies are reported in modelled seconds (wall / clock), which also scales the agent's
own compute (policy and obstacle update, a few ms of wall time each step) by 1 / clock.
Writes --results (default runs/benchmarks/async-<device>.json): provenance, per-episode rows
(eval.py's format) and timings, and the summary table printed last.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from apex_jax.agent.policy import load_policy, saved_config
from apex_jax.agent.runtime import MODES, RuntimeConfig
from apex_jax.core.config import Parser, doc_summary
from apex_jax.experiments import evaluation
from apex_jax.experiments.benchmarking import provenance, result_path
from apex_jax.experiments.flags import add_runtime_flags, eval_config, latency_of, positive_int
from apex_jax.experiments.runtime_eval import fly_task
from apex_jax.experiments.training import DEFAULT_DATASET
from apex_jax.sim.env import EnvConfig
from apex_jax.sim.splits import env_of, load_split


def main(argv=None) -> None:
    parser = Parser(description=doc_summary(__doc__))
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    parser.add_argument("--tasks", type=positive_int("--tasks"), default=6)
    parser.add_argument("--task-stride", type=positive_int("--task-stride"), default=10)
    add_runtime_flags(parser, max_steps=40, clock=0.2)
    parser.add_argument("--results", type=Path, default=None)
    args = parser.parse_args(argv)
    config = eval_config(args)
    env_config = evaluation.eval_env_config(config, EnvConfig())
    data = load_split(args.dataset, "eval", env_config, build=True)
    env = env_of(data, env_config)
    policy, meta = load_policy(args.checkpoint)
    env = evaluation.policy_env(env, saved_config(meta))
    latency = latency_of(args)
    tasks = list(range(0, env.num_tasks, args.task_stride))[: args.tasks]
    rows, timings = [], []
    for task in tasks:
        for mode in MODES:
            runtime = RuntimeConfig(mode=mode, max_steps=args.max_steps, greedy=args.greedy)
            row, episode = fly_task(env, data, task, policy, config, runtime, latency, args.clock)
            rows.append(row)
            timings.append(
                {
                    "task": task,
                    "mode": mode,
                    "wall_s": episode.wall_s,
                    "action_times_s": episode.action_times,
                    "cycles": {name: len(t) for name, t in episode.timings.items()},
                    "mean_cycle_s": {
                        name: float(np.mean(t)) if t else None
                        for name, t in episode.timings.items()
                    },
                    "errors": len(episode.errors),
                }
            )
            print(
                f"task {task:3d} {mode:5s}: steps {row['steps']:3d}  success {row['success']!s:5s}"
                f"  step latency {row['latency_s']:.2f} s  wall {episode.wall_s:.1f} s",
                flush=True,
            )
    summary = {}
    for mode in MODES:
        mine = [r for r in rows if r["method"] == f"runtime-{mode}"]
        spans = [t for t in timings if t["mode"] == mode]
        gaps = np.concatenate([np.diff([0.0, *t["action_times_s"]]) for t in spans]) / args.clock
        summary[mode] = {
            "episodes": len(mine),
            "success_rate": float(np.mean([r["success"] for r in mine])),
            "step_latency_s": float(np.mean(gaps)) if gaps.size else None,
            "step_latency_median_s": float(np.median(gaps)) if gaps.size else None,
            "decisions": int(sum(r["steps"] for r in mine)),
            "mapping_updates_per_decision": float(
                sum(t["cycles"]["mapping"] for t in spans) / max(sum(r["steps"] for r in mine), 1)
            ),
        }
    result = provenance(vars(args), tasks=tasks, rows=rows, timings=timings, summary=summary)
    out = args.results or result_path("async")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"\n{result['device']}, jax {result['jax_version']}, clock {args.clock} -> {out}")
    print("| mode | episodes | SR | step latency (s, mean / median) | map updates per decision |")
    print("|---|---|---|---|---|")
    for mode, s in summary.items():
        print(
            f"| {mode} | {s['episodes']} | {s['success_rate']:.2f} | "
            f"{s['step_latency_s']:.2f} / {s['step_latency_median_s']:.2f} | "
            f"{s['mapping_updates_per_decision']:.2f} |"
        )


if __name__ == "__main__":
    main()
