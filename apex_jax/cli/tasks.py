"""`python -m apex_jax.cli.tasks build DIR ...`, `import-scene INPUT --labels MAP --out DIR`,
`info DIR`, `stats DIR`: build a task-suite directory (`sim.tasks`), make one from a mesh or a
labelled point cloud (`sim.scenes.importer`), summarise it, or report what rules that know
nothing score on it (`experiments.difficulty`)."""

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
from apex_jax.sim.scenes import CLASSES, SceneSpec, importer, scene_summary
from apex_jax.sim.splits import build_offline
from apex_jax.sim.tasks.dataset import Dataset, load_dataset, save_dataset, scene_dataset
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


def _import(args: argparse.Namespace) -> int:
    """`import-scene`: the scene, its tasks, the directory; one error line (exit 2) before
    anything is written."""
    t0 = time.perf_counter()
    try:
        names = importer.load_name_map(args.labels)
        scene = importer.import_scene(
            args.input,
            names,
            voxel_size=args.voxel_size,
            crop=args.crop,
            pad=args.pad,
            ground=args.ground,
            up=args.up,
            scale=args.scale,
        )
    except importer.SceneImportError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    spec = scene.spec
    counts = scene_summary(scene.labels)
    print(
        f"{args.input}: {spec.shape[0]} x {spec.shape[1]} x {spec.shape[2]} voxels of "
        f"{spec.voxel_size} m ({spec.extent[0]:.0f} x {spec.extent[1]:.0f} x "
        f"{spec.extent[2]:.0f} m, ground at {spec.surface_z} m) in "
        f"{time.perf_counter() - t0:.1f} s"
    )
    print("voxels: " + ", ".join(f"{k} {v}" for k, v in counts.items() if k != "air"))
    print("objects: " + ", ".join(f"{k} {len(v)}" for k, v in scene.objects.items()))
    tier = TIERS[args.tier]
    t1 = time.perf_counter()
    try:
        ds, refused = scene_dataset(
            scene,
            tier.config,
            args.eval_tasks,
            args.train_tasks,
            args.seed,
            render.RenderParams(backend=args.backend),
        )
    except (RuntimeError, ValueError) as e:  # no task the tier's rules allow
        print(f"error: {args.input} under {tier.name}'s rules: {e}", file=sys.stderr)
        return 2
    for split in ("eval", "train"):
        got = ds.tasks(split).num_tasks
        reasons = ", ".join(f"{k} {v}" for k, v in refused[split].items() if k != "tried")
        print(
            f"{split}: {got} of {getattr(args, split + '_tasks')} tasks from "
            f"{refused[split]['tried']} candidate starts (refused: {reasons or 'none'})"
        )
    save_dataset(ds, args.out, tier=tier.name)
    print(_summary(ds))
    print(f"wrote {args.out} in {time.perf_counter() - t1:.1f} s of sampling")
    if args.offline and ds.train_tasks.num_tasks:
        t2 = time.perf_counter()
        attr = build_offline(ds, args.out, "train", EnvConfig(backend=args.backend))
        print(f"flew {attr.shape[0]} offline attraction maps in {time.perf_counter() - t2:.1f} s")
    return 0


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
    m = sub.add_parser(
        "import-scene",
        help="a scene from a mesh or a labelled point cloud, and tasks on it, into DIR",
        description="Voxelise a mesh (GLB / glTF, OBJ, PLY) or a labelled point cloud (PLY, NPZ) "
        "through a JSON name map (sim.scenes.importer; docs/scenes.md) and sample a tier's "
        "evaluation and training tasks on it: a one-scene dataset that train.py, eval.py and "
        "cli.viz read like any other.",
    )
    m.add_argument("input", help="the mesh or point cloud")
    m.add_argument("--labels", required=True, help="the JSON name map (docs/scenes.md)")
    m.add_argument("--out", required=True, help="the dataset directory to write")
    m.add_argument(
        "--tier",
        default=DEFAULT_TIER,
        choices=tuple(TIERS),
        help=f"whose task rules sample the tasks (default: {DEFAULT_TIER})",
    )
    m.add_argument("--eval-tasks", type=int, default=10, help="evaluation tasks asked for")
    m.add_argument("--train-tasks", type=int, default=10, help="training tasks asked for")
    m.add_argument("--seed", type=int, default=0, help="the task sampler's seed")
    m.add_argument("--voxel-size", type=float, default=SceneSpec().voxel_size, help="metres")
    m.add_argument(
        "--crop",
        type=float,
        nargs=4,
        default=None,
        metavar=("X0", "Y0", "X1", "Y1"),
        help="keep this horizontal box of the input (metres, z up; default: all mapped data)",
    )
    m.add_argument("--pad", type=float, default=0.0, help="metres of ground added around it")
    m.add_argument(
        "--ground", type=float, default=None, help="the input's ground height (default: lowest)"
    )
    m.add_argument(
        "--up", choices=("y", "z"), default=None, help="vertical axis (default: y for glTF)"
    )
    m.add_argument("--scale", type=float, default=1.0, help="input units to metres")
    m.add_argument(
        "--offline", action="store_true", help="also fly the training split's offline maps"
    )
    m.add_argument("--backend", default=DEFAULT_BACKEND, choices=BACKENDS)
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
    if args.command == "import-scene":
        return _import(args)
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
