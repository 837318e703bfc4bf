"""`python -m apex_jax.cli.tasks build DIR ...`, `info DIR`, `stats DIR`: build a task-suite
directory (`sim.tasks`), summarise it, or report what rules that know nothing score on it
(`experiments.difficulty`)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence

from apex_jax.core.geometry import DETECTOR_CAMERA, EVAL_CAMERA
from apex_jax.core.raycast import BACKENDS, DEFAULT_BACKEND
from apex_jax.experiments import difficulty
from apex_jax.experiments.evaluation import EvalConfig
from apex_jax.sim import render
from apex_jax.sim.env import EnvConfig
from apex_jax.sim.scenes import (
    CLASSES,
    SceneSpec,
)
from apex_jax.sim.splits import build_offline
from apex_jax.sim.tasks.dataset import Dataset, load_dataset
from apex_jax.sim.tasks.tiers import DEFAULT_TIER, SPLIT_SIZES, TIERS, build_tier

__all__ = ["main"]


def _summary(ds: Dataset) -> str:
    styles = ", ".join(f"{i}:{s}" for i, s in enumerate(ds.scene_styles))
    if ds.num_scenes > 20:  # a large distribution: how many of each
        styles = ", ".join(
            f"{s} {ds.scene_styles.count(s)}" for s in dict.fromkeys(ds.scene_styles)
        )
    lines = [f"{ds.num_scenes} scenes {list(ds.spec.shape)} at {ds.spec.voxel_size} m: {styles}"]
    for name in ("train", "eval"):
        batch = ds.tasks(name)
        if batch.num_tasks == 0:
            lines.append(f"{name}: 0 tasks")
            continue
        names = sorted({CLASSES[t] for t in batch.target})
        lines.append(
            f"{name}: {batch.num_tasks} tasks ({int(batch.seen.sum())} seen), euclid "
            f"{batch.euclidean.min():.1f}-{batch.euclidean.max():.1f} m, geodesic "
            f"{batch.geodesic.min():.1f}-{batch.geodesic.max():.1f} m, route "
            f"{batch.route_length.min()}-{batch.route_length.max()} actions, goals: "
            + ", ".join(names)
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (`python -m apex_jax.cli.tasks -h`); returns the exit status."""
    parser = argparse.ArgumentParser(
        prog="python -m apex_jax.cli.tasks",
        description="Build or inspect an apex_jax dataset directory.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="generate scenes and tasks into DIR")
    b.add_argument("dir")
    b.add_argument(
        "--tier",
        default=DEFAULT_TIER,
        choices=tuple(TIERS),
        help=f"the suite's rules and split sizes (default: {DEFAULT_TIER}; sim.tasks.tiers)",
    )
    b.add_argument("--seed", type=int, default=0)
    for size in SPLIT_SIZES:
        b.add_argument(
            "--" + size.replace("_", "-"), type=int, default=None, help="default: the tier's"
        )
    b.add_argument(
        "--workers", type=int, default=1, help="scenes built in parallel processes (default 1)"
    )
    b.add_argument(
        "--shape",
        type=int,
        nargs=3,
        default=list(SceneSpec().shape),
        metavar=("X", "Y", "Z"),
        help="scene size in voxels",
    )
    b.add_argument("--voxel-size", type=float, default=SceneSpec().voxel_size)
    b.add_argument(
        "--backend",
        default=DEFAULT_BACKEND,
        choices=BACKENDS,
        help="renderer of the visibility checks (same result, warp is faster)",
    )
    b.add_argument(
        "--offline",
        action="store_true",
        help="also fly the training split's offline attraction maps (the env's default camera "
        "and grid: what train.py builds on first use)",
    )
    b.add_argument("-q", "--quiet", action="store_true")
    i = sub.add_parser("info", help="summarise the dataset in DIR")
    i.add_argument("dir")
    st = sub.add_parser("stats", help="the difficulty report of the dataset in DIR")
    st.add_argument("dir")
    st.add_argument("--out", default=None, help="also write the report (JSON, and .txt) here")
    st.add_argument("--backend", default=DEFAULT_BACKEND, choices=BACKENDS)
    st.add_argument(
        "--camera",
        type=int,
        default=EVAL_CAMERA.width,
        help=f"side of the square mapping frame of the flights (APEX: {EVAL_CAMERA.width})",
    )
    st.add_argument(
        "--detector-camera",
        type=int,
        default=DETECTOR_CAMERA.width,
        help=f"side of the grounding frame (APEX: {DETECTOR_CAMERA.width}; 0: the mapping frame)",
    )
    st.add_argument("--seeds", type=int, default=1, help="evaluation seeds of each policy")
    st.add_argument(
        "--max-steps", type=int, default=EvalConfig().max_steps, help="decisions per episode"
    )
    st.add_argument("--splits", nargs="+", default=["train", "eval"], choices=("train", "eval"))
    args = parser.parse_args(argv)
    if args.command == "build":
        t0 = time.perf_counter()
        try:
            ds = build_tier(
                args.tier,
                args.dir,
                seed=args.seed,
                spec=SceneSpec(tuple(args.shape), args.voxel_size),
                workers=args.workers,
                verbose=not args.quiet,
                params=render.RenderParams(backend=args.backend),
                **{size: getattr(args, size) for size in SPLIT_SIZES},
            )
        except ValueError as e:  # sizes or a shape the builder refuses
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(_summary(ds))
        print(f"wrote {args.dir} in {time.perf_counter() - t0:.1f} s")
        if args.offline:
            t1 = time.perf_counter()
            attr = build_offline(ds, args.dir, "train", EnvConfig(backend=args.backend))
            print(
                f"flew {attr.shape[0]} offline attraction maps of the training split in "
                f"{time.perf_counter() - t1:.1f} s"
            )
        return 0
    try:
        ds = load_dataset(args.dir)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.command == "info":
        print(_summary(ds))
        return 0

    def camera(side):
        return dataclasses.replace(EVAL_CAMERA, width=side, height=side)

    config = EvalConfig(
        max_steps=args.max_steps,
        camera=camera(args.camera),
        detector_camera=camera(args.detector_camera) if args.detector_camera else None,
    )
    print(
        difficulty.main(
            ds, args.dir, args.out, args.backend, config, args.seeds, tuple(args.splits)
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
