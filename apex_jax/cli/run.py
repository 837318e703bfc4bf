"""Fly one task of the suite with the APEX agent runtime and the oracle perception backend.

    python -m apex_jax.cli.run --checkpoint runs/default --task 3            # asynchronous
    python -m apex_jax.cli.run --checkpoint runs/default --task 3 --sync     # stop-and-think

The world is the simulator (`agent.world.SimWorld`: the evaluation env's moves, collisions and
frames), the models are `agent.perception.OraclePerception` with the given latencies, and the
agent is `agent.runtime.Runtime` (three workers, or all in sequence with --sync). --clock
scales every modelled second, flights and model calls alike (1: real time; 0.1: ten times
faster). Prints the outcome, the step latency (time between consecutive actions, the paper's
Table 3) and each module's rate; with --out, appends the episode to OUT/episodes.jsonl in
eval.py's format and writes OUT/timings.json; with --video PATH, an MP4 of the flight (each
decision's mapping frame, the scene with the path and the goal, the maps the policy read;
`apex_jax.experiments.video`).
"""

from __future__ import annotations

import json
from pathlib import Path

from apex_jax.agent.policy import load_policy, saved_config
from apex_jax.agent.runtime import RuntimeConfig
from apex_jax.core.config import Parser, doc_summary
from apex_jax.experiments import evaluation, video
from apex_jax.experiments.evaluation import EvalConfig
from apex_jax.experiments.flags import add_runtime_flags, eval_config, latency_of, positive_int
from apex_jax.experiments.runtime_eval import fly_task
from apex_jax.experiments.training import DEFAULT_DATASET
from apex_jax.sim.env import EnvConfig
from apex_jax.sim.picture import StatePainter
from apex_jax.sim.splits import env_of, load_split

__all__ = ["main", "parse_args"]


def parse_args(argv=None):
    parser = Parser(prog="python -m apex_jax.cli.run", description=doc_summary(__doc__))
    parser.add_argument("--checkpoint", type=Path, required=True, help="a train.py run folder")
    parser.add_argument(
        "--task", type=positive_int("--task", 0), required=True, help="task index in the split"
    )
    parser.add_argument("--split", choices=("eval", "train"), default="eval", help="default: eval")
    parser.add_argument(
        "--dataset", type=Path, default=DEFAULT_DATASET, help=f"default: {DEFAULT_DATASET}"
    )
    parser.add_argument("--sync", action="store_true", help="stop-and-think instead of async")
    add_runtime_flags(parser, max_steps=EvalConfig().max_steps, clock=1.0)
    parser.add_argument(
        "--seed", type=positive_int("--seed", 0), default=0, help="perception noise and actions"
    )
    parser.add_argument("--out", type=Path, default=None, help="append the episode log here")
    parser.add_argument(
        "--video",
        type=Path,
        default=None,
        help="write an MP4 of the flight here (a GIF, suffix .gif, where imageio's ffmpeg "
        "plugin is missing)",
    )
    args = parser.parse_args(argv)
    policy = args.checkpoint if args.checkpoint.suffix == ".npz" else args.checkpoint / "policy.npz"
    if not policy.is_file():
        parser.error(f"argument --checkpoint: {policy} does not exist (train.py --out RUN_DIR)")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    config = eval_config(args)
    env_config = evaluation.eval_env_config(config, EnvConfig())
    data = load_split(args.dataset, args.split, env_config, build=True)
    env = env_of(data, env_config)
    if args.task >= env.num_tasks:
        raise SystemExit(
            f"agent.run: error: argument --task: the {args.split} split has {env.num_tasks} "
            f"tasks (0 to {env.num_tasks - 1}), got {args.task}"
        )
    policy, meta = load_policy(args.checkpoint)
    env = evaluation.policy_env(env, saved_config(meta))
    mode = "sync" if args.sync else "async"
    runtime = RuntimeConfig(mode=mode, max_steps=args.max_steps, greedy=args.greedy, seed=args.seed)
    latency = latency_of(args)
    print(f"task {args.task} ({args.split}), {mode}, clock {args.clock}", flush=True)
    recorder = video.ShotRecorder()
    row, episode = fly_task(
        env,
        data,
        args.task,
        policy,
        config,
        runtime,
        latency,
        args.clock,
        print,
        None if args.video is None else recorder.add,
    )
    print(
        f"success {row['success']}  detected {row['detected']}  collided {row['collided']}  "
        f"steps {row['steps']}  NE {row['ne_m']:.1f} m  path {row['path_m']:.1f} m"
    )
    rates = episode.rates_hz()
    print(
        f"step latency {row['latency_s']:.2f} s (modelled; {episode.step_latency_s():.3f} s wall)  "
        + "  ".join(f"{name} {rate * args.clock:.2f} Hz" for name, rate in rates.items())
        + f"  errors {len(episode.errors)}"
    )
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        with (args.out / "episodes.jsonl").open("a") as handle:
            handle.write(json.dumps(row) + "\n")
        timings = {
            "task": args.task,
            "mode": mode,
            "clock": args.clock,
            "wall_s": episode.wall_s,
            "action_times_s": episode.action_times,
            "timings_s": episode.timings,
            "errors": episode.errors,
        }
        (args.out / "timings.json").write_text(json.dumps(timings) + "\n")
    if args.video is not None:
        flight = video.Flight(
            f"{row['method']}, task {args.task}: {env.descriptions[args.task]}",
            args.task,
            recorder.shots,
            episode.position,
            episode.point,
            video.outcome_text(row),
        )
        path = video.write_video(args.video, [flight], StatePainter(env, video.PANEL))
        print(f"video of the {episode.steps} decisions -> {path}")
    return row


if __name__ == "__main__":
    main()
