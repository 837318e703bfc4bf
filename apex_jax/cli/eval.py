"""Score methods on the evaluation suite with the paper's metrics (Tables 1, 3 and 4 layout).

    python eval.py --checkpoint runs/s0 runs/s1 runs/s2 --methods apex,heuristic,fbe,random,no-tg

Every task of the eval split (the default tier apex-v2: 12 scenes x 10, 6 seen and 6 unseen;
apex-v1 in data/apex: 9 seen, 3 unseen) is flown once per method and seed for up to 200
decisions (--protocol uav-on: UAV-ON's 150 decisions, action set and 20 m) with online
attraction (simulated CAP + SEG with their error models) and target grounding
(`apex_jax.experiments.evaluation`). Policy methods run once per checkpoint (seed i flies
checkpoint i); the other methods run --seeds times (at least once per checkpoint). Means come
with 95 % bootstrap intervals over seeds and tasks. Writes under --out: episodes.jsonl (one row
per method, seed and task), summary.json (seen / unseen / overall per method), table.md (the
markdown tables printed last), trajectory PNGs of the first --plots tasks per method and, with
--video N, METHOD_episodes.mp4 of the first N episodes of each method this run flies (the first
seed's, flown again with the same keys: camera, scene with path and goal, the three maps;
`apex_jax.experiments.video`). A missing dataset is built first. --resume keeps the methods
(and seeds) already in --out/episodes.jsonl and runs the rest, so a long evaluation can go in
pieces: the files are rewritten whole after every seed of every method, so a run killed at any
point loses at most the seed it was flying.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from apex_jax.agent.methods import METHODS, actor, cpu_estimate_s, lookup
from apex_jax.agent.policy import load_policy, saved_config
from apex_jax.core.config import Parser, add_flags, doc_summary
from apex_jax.core.files import write_atomic
from apex_jax.core.geometry import EVAL_CAMERA
from apex_jax.core.raycast import BACKENDS
from apex_jax.experiments import evaluation, metrics
from apex_jax.experiments.flags import (
    CPU_FRAMES,
    add_compile_cache_flag,
    add_dataset_flag,
    eval_config,
    frame_side,
    positive_int,
    use_compile_cache,
)
from apex_jax.sim.env import EnvConfig
from apex_jax.sim.splits import env_of, load_split

__all__ = [
    "env_config",
    "main",
    "parse_args",
    "plot_episodes",
    "read_earlier",
    "run",
    "video_episodes",
    "write_results",
]

QUICK = {"camera": CPU_FRAMES[0], "detector_camera": CPU_FRAMES[1], "task_stride": 10}
"""--quick: one task per scene (every 10th), 64 x 64 mapping and 256 x 256 grounding frames, one
seed."""


DEFAULT_METHODS = tuple(name for name, method in METHODS.items() if method.policy != "images")
"""--methods' default: every method whose policy (if any) reads the maps, so that one set of
checkpoints serves them all."""


def parse_args(argv=None) -> argparse.Namespace:
    defaults = evaluation.EvalConfig()
    parser = Parser(description=doc_summary(__doc__))
    parser.add_argument(
        "--checkpoint",
        type=Path,
        nargs="*",
        default=[],
        help="train.py run folders (their policy.npz), one per training seed; "
        "needed by apex and no-tg (and by no-map: runs of train.py --observation images)",
    )
    parser.add_argument(
        "--methods",
        default=",".join(DEFAULT_METHODS),
        help=f"comma-separated, from {', '.join(METHODS)} (default: all but no-map, "
        "whose policy is an images run's: train.py --observation images)",
    )
    parser.add_argument(
        "--seeds",
        type=positive_int("--seeds"),
        default=1,
        help="runs of the methods without a policy (at least one per checkpoint; default: 1)",
    )
    add_dataset_flag(parser)
    parser.add_argument(
        "--out", type=Path, default=None, help="default: the first checkpoint's eval/, or runs/eval"
    )
    parser.add_argument(
        "--protocol",
        default="apex",
        choices=tuple(evaluation.PROTOCOLS),
        help="APEX's (200 decisions of its 6 actions, success within 10 m; the default) or "
        "UAV-ON's (150 decisions of its 8 actions with stop, success within 20 m); the oracle "
        "flies only APEX's, a policy only the action set it was trained on",
    )
    parser.add_argument(
        "--max-steps",
        type=positive_int("--max-steps"),
        default=None,
        help="decisions per episode (default: the protocol's)",
    )
    add_flags(parser, EnvConfig(), ("backend",), choices={"backend": BACKENDS})
    parser.add_argument(
        "--camera",
        type=frame_side,
        default=EVAL_CAMERA.width,
        help=f"side of the square mapping frame (APEX: 256; default: {EVAL_CAMERA.width})",
    )
    assert defaults.detector_camera is not None  # EvalConfig's default: APEX's detector frame
    parser.add_argument(
        "--detector-camera",
        type=frame_side,
        default=defaults.detector_camera.width,
        help="side of the frame grounding reads (APEX: 512; 0: the mapping frame; default: "
        f"{defaults.detector_camera.width})",
    )
    parser.add_argument(
        "--tasks", type=positive_int("--tasks"), default=None, help="only the first N eval tasks"
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="one task per scene, 64 x 64 mapping and 256 x 256 grounding frames, one seed: a "
        "few minutes on a 2-core CPU",
    )
    parser.add_argument(
        "--batch",
        type=positive_int("--batch"),
        default=40,
        help="tasks flown at once (default: 40)",
    )
    parser.add_argument("--greedy", action="store_true", help="argmax actions of the policy")
    parser.add_argument(
        "--plots", type=positive_int("--plots", 0), default=3, help="trajectory PNGs per method"
    )
    parser.add_argument(
        "--video",
        type=positive_int("--video", 0),
        default=0,
        help="an MP4 per method of its first N episodes, METHOD_episodes.mp4 (a GIF where "
        "imageio's ffmpeg plugin is missing); the first batch of tasks is flown again "
        "(default: 0, none)",
    )
    parser.add_argument(
        "--seed", type=positive_int("--seed", 0), default=0, help="first evaluation seed"
    )
    parser.add_argument(
        "--resume", action="store_true", help="reuse the episodes of methods already in --out"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace the evaluation already in --out"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress line")
    add_compile_cache_flag(parser)
    args = parser.parse_args(argv)
    if args.max_steps is None:
        args.max_steps = evaluation.PROTOCOLS[args.protocol]["max_steps"]
    try:
        eval_config(args)
    except ValueError as error:
        parser.error(f"argument --max-steps: {error}")
    if args.quick:
        args.camera, args.detector_camera = QUICK["camera"], QUICK["detector_camera"]
    methods = [name.strip() for name in args.methods.split(",") if name.strip()]
    unknown = [name for name in methods if name not in METHODS]
    if unknown or not methods:
        parser.error(
            f"argument --methods: unknown {unknown or 'empty list'}; choose from "
            f"{', '.join(METHODS)}"
        )
    args.methods = methods
    needs = ", ".join(name for name in methods if METHODS[name].policy is not None)
    if needs and not args.checkpoint:
        parser.error(f"argument --checkpoint: methods {needs} need a trained run (RUN_DIR ...)")
    for path in args.checkpoint:
        policy = path if path.suffix == ".npz" else path / "policy.npz"
        if not policy.is_file():
            parser.error(f"argument --checkpoint: {policy} does not exist (train.py --out RUN_DIR)")
    if args.resume and args.overwrite:
        parser.error("argument --overwrite: not allowed with --resume")
    args.out = args.out or (args.checkpoint[0] / "eval" if args.checkpoint else Path("runs/eval"))
    if (args.out / "episodes.jsonl").is_file() and not (args.resume or args.overwrite):
        parser.error(
            f"argument --out: {args.out} holds an evaluation; pass --resume to continue it or "
            "--overwrite to replace it"
        )
    return args


def env_config(args: argparse.Namespace) -> EnvConfig:
    """The evaluation env of the command line (`evaluation.eval_env_config`)."""
    return evaluation.eval_env_config(eval_config(args), EnvConfig(backend=args.backend))


def plot_episodes(env, dataset, method, tasks, record, trajectories, out_dir, count):
    """Top-down pictures of the first `count` episodes: path, start, goal, distractors,
    estimate."""
    from matplotlib.figure import Figure

    from apex_jax.experiments.viz import plot_task, plt

    split = env.arrays.tasks
    for i, task in enumerate(tasks[:count]):
        scene = int(split.scene[task])
        start = np.asarray(split.start[task])
        path = np.concatenate([start[None], trajectories[i, : max(int(record.steps[i]), 1)]])
        ax = plot_task(
            dataset,
            scene,
            start,
            np.asarray(split.goal[task]),
            int(split.target[task]),
            path,
            f"{method}, task {task}: {env.descriptions[task]} "
            f"({'success' if record.success[i] else 'failure'})",
        )
        if record.detected[i]:
            ax.scatter(
                [record.final_point[i, 0]],
                [record.final_point[i, 1]],
                marker="X",
                s=140,
                c="cyan",
                edgecolors="k",
                label="estimate",
                zorder=5,
            )
            ax.legend(loc="lower right", fontsize=8)
        figure = ax.figure
        assert isinstance(figure, Figure)  # plot_task's own figure, not a subfigure
        figure.savefig(out_dir / f"{method}_task{task:03d}.png", dpi=70)
        plt.close(figure)


def video_episodes(env, act, tasks, key, config, args, method: str, record) -> None:
    """OUT/METHOD_episodes.mp4 (or .gif) of the first --video episodes, flown again with the
    evaluation's keys and batch (`video.reflight`), checked against the scored `record`."""
    from apex_jax.experiments import video
    from apex_jax.sim.picture import StatePainter

    flights, rollout = video.reflight(env, act, tasks, key, config, args.video, args.batch, method)
    count = len(rollout.steps)
    same = np.array_equal(rollout.steps, record.steps[:count]) and np.array_equal(
        rollout.detected, record.detected[:count]
    )
    path = video.write_video(
        args.out / f"{method}_episodes.mp4", flights, StatePainter(env, video.PANEL)
    )
    decisions = sum(len(flight.shots) - 1 for flight in flights)
    print(
        f"{method}: video of {len(flights)} episodes ({decisions} decisions) -> {path}"
        + ("" if same else " (WARNING: the re-flown episodes differ from the scored ones)"),
        flush=True,
    )


def write_results(out: Path, args, config, rows, results, timing, tasks, seen) -> str:
    """episodes.jsonl, summary.json and table.md of the methods done so far, each replaced
    whole (a run killed meanwhile leaves the previous ones for --resume); returns the table."""
    write_atomic(
        out / "episodes.jsonl",
        lambda handle: handle.writelines(json.dumps(row) + "\n" for row in rows),
        "w",
    )
    summary = {
        "command": " ".join(["python", *sys.argv]),
        "device": jax.devices()[0].device_kind,
        "jax_version": jax.__version__,
        "checkpoints": [str(path) for path in args.checkpoint],
        "eval_config": {
            "protocol": args.protocol,
            "max_steps": config.max_steps,
            "camera": dataclasses.asdict(config.camera),
            "detector_camera": config.detector_camera
            and dataclasses.asdict(config.detector_camera),
        },
        "tasks": len(tasks),
        "seen": int(seen.sum()),
        "wall_s": timing,
        "results": results,
    }
    text = json.dumps(summary, indent=2) + "\n"
    write_atomic(out / "summary.json", lambda handle: handle.write(text), "w")
    table = f"{metrics.markdown_table(results)}\n\n{metrics.markdown_safety_table(results)}\n"
    write_atomic(out / "table.md", lambda handle: handle.write(table), "w")
    return table


def read_earlier(out: Path) -> tuple[list[dict], dict]:
    """(episode rows, wall seconds per method) of the evaluation in `out` that --resume
    continues; a file that does not parse is a ValueError naming it."""
    rows = evaluation.read_episode_rows(out / "episodes.jsonl")
    summary = out / "summary.json"
    try:
        timing = json.loads(summary.read_text()).get("wall_s", {}) if summary.is_file() else {}
    except (ValueError, AttributeError) as error:
        raise ValueError(f"{summary}: not an evaluation summary ({error})") from None
    return rows, timing


def main(argv=None) -> None:
    args = parse_args(argv)
    use_compile_cache(args)
    try:
        run(args)
    except (OSError, ValueError) as error:  # a bad file, a full disk: one line, exit status 1
        raise SystemExit(f"eval.py: error: {' '.join(str(error).split())}") from None


def run(args: argparse.Namespace) -> None:
    """Evaluate the methods of the parsed command line (module docstring)."""
    methods, out = args.methods, args.out
    loaded = [load_policy(path) for path in args.checkpoint]
    policies = [(act, saved_config(meta)) for act, meta in loaded]
    if args.overwrite:
        for name in (
            "episodes.jsonl",
            "summary.json",
            "table.md",
            *(p.name for p in out.glob("*_task*.png")),
            *(p.name for p in out.glob("*_episodes.*")),
        ):
            (out / name).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    config = eval_config(args)
    env_cfg = env_config(args)
    data = load_split(
        args.dataset, "eval", env_cfg, build=True, log=functools.partial(print, flush=True)
    )
    env, dataset = env_of(data, env_cfg), data.dataset
    stride = QUICK["task_stride"] if args.quick else 1
    tasks = np.arange(0, env.num_tasks, stride)[: args.tasks]
    seen = np.asarray(env.arrays.tasks.seen)[tasks]
    baseline_seeds = max(args.seeds, len(policies), 1)
    results, rows, timing = {}, [], {}
    earlier = []
    if args.resume and (out / "episodes.jsonl").is_file():
        earlier, timing = read_earlier(out)
        methods = list(dict.fromkeys([row["method"] for row in earlier] + methods))
    flies_policy = {name: lookup(name).policy is not None for name in methods}
    episodes = {
        name: len(tasks) * (len(policies) if flies_policy[name] else baseline_seeds)
        for name in methods
    }
    estimate = (cpu_estimate_s(episodes, args.max_steps) + 16 * len(methods)) / 60
    print(
        f"{sum(episodes.values())} episodes ({', '.join(f'{m} {n}' for m, n in episodes.items())})"
        f": about {estimate:.0f} min on a 2-core CPU at 64 x 64 / 256 x 256 frames, compiling "
        "included (measured per method; larger frames take longer, a GPU far less)",
        flush=True,
    )
    for number, name in enumerate(methods):
        uses_policy = flies_policy[name]
        records = []
        filmed = None  # (env, act, config, record) of the first seed, if flown here: the video's
        started = time.perf_counter()
        flown = env  # a policy's run: the env in the policy's observation mode
        if not uses_policy:  # one actor for every seed: the runner compiles once
            act, grounding = actor(name, env)
        for run in range(len(policies) if uses_policy else baseline_seeds):
            seed = args.seed + run
            kept = [row for row in earlier if row["method"] == name and row["seed"] == seed]
            if {row["task"] for row in kept} >= set(tasks.tolist()):
                records.append(evaluation.record_from_rows(kept, env.arrays.tasks.goal, tasks))
                rows += [row for row in kept if row["task"] in set(tasks.tolist())]
                continue
            if uses_policy:
                policy, network = policies[run]
                flown = evaluation.policy_env(env, network)
                act, grounding = actor(name, flown, policy, args.greedy)

            def progress(done, name=name, number=number, run=run, started=started):
                if not args.no_progress:
                    sys.stderr.write(
                        f"\r{name:10} [{number + 1}/{len(methods)}] seed {run}: "
                        f"{done}/{len(tasks)} tasks, "
                        f"{time.perf_counter() - started:6.1f} s"
                    )
                    sys.stderr.flush()

            record, rollout, trajectories = evaluation.evaluate(
                flown,
                act,
                tasks,
                jax.random.PRNGKey(seed),
                dataclasses.replace(config, grounding=grounding),
                args.batch,
                progress,
            )
            records.append(record)
            rows += evaluation.episode_rows(name, seed, tasks, record, rollout, seen)
            if run == 0:
                plot_episodes(env, dataset, name, tasks, record, trajectories, out, args.plots)
                filmed = (flown, act, dataclasses.replace(config, grounding=grounding), record)
            # Written after every seed: a run killed later resumes from here (--resume), so it
            # loses at most the seed it was flying.
            results[name] = metrics.summarize_seeds(records, seen)
            so_far = {**timing, name: timing.get(name, 0.0) + time.perf_counter() - started}
            write_results(out, args, config, rows, results, so_far, tasks, seen)
        if not args.no_progress:
            sys.stderr.write("\n")
        timing[name] = timing.get(name, 0.0) + time.perf_counter() - started
        if args.video and filmed is not None:  # after the timing: the method's wall is its own
            flown, act, grounded, record = filmed
            key = jax.random.PRNGKey(args.seed)
            video_episodes(flown, act, tasks, key, grounded, args, name, record)
        results[name] = metrics.summarize_seeds(records, seen)
        table = write_results(out, args, config, rows, results, timing, tasks, seen)
    print(
        f"\n{len(tasks)} tasks ({int(seen.sum())} seen), {args.max_steps} steps, "
        f"95 % intervals over seeds and tasks -> {out}\n"
    )
    print(table)


if __name__ == "__main__":
    main()
