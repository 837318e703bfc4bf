"""What a built training distribution holds, what it costs in memory, and whether any of the
evaluation suite reaches it.

    python -m benchmarks.distribution_report data/apex-v2-large --reference data/apex-v2

Reads a dataset directory (e.g. the apex-v2-large tier, `python -m apex_jax.cli.tasks build DIR
--tier apex-v2-large --offline`) and the committed suite it must leave alone, and reports: its
scenes and tasks (by style, per scene), the bytes of a scene and a task on the device and of
the files on disk, `sim.tasks.dataset.leaks`, and, against the reference: its evaluation tasks
equal to the reference's, the reference's held-out scenes (by seed and by grids) absent from
its training scenes, every training task distinct from the reference's seen evaluation tasks
(the builder's rule), and the reference's training tasks among its own. Writes
runs/benchmarks/distribution-<device>.json (or --out) and prints a summary last; exits 1 when
something leaks.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

from apex_jax.core.config import doc_summary
from apex_jax.experiments.benchmarking import provenance, result_path
from apex_jax.sim import offline, render
from apex_jax.sim.tasks import Dataset, load_dataset
from apex_jax.sim.tasks.dataset import grid_digest, leaks


def _task_keys(dataset: Dataset, split: str) -> list[tuple]:
    """Per task: (scene seed, goal class, goal instance, start rounded to the millimetre)."""
    tasks = dataset.tasks(split)
    return [
        (
            dataset.scene_seeds[int(tasks.scene[i])],
            int(tasks.target[i]),
            int(tasks.instance[i]),
            tuple(np.round(tasks.start[i].astype(np.float64), 3)),
        )
        for i in range(tasks.num_tasks)
    ]


def against_reference(dataset: Dataset, reference: Dataset) -> dict:
    """The checks against the committed suite (module docstring)."""
    same_eval = dataset.eval_tasks.num_tasks == reference.eval_tasks.num_tasks and all(
        np.array_equal(ours, theirs)
        for name, ours, theirs in zip(
            dataset.eval_tasks._fields, dataset.eval_tasks, reference.eval_tasks, strict=True
        )
        if name != "scene"
    )
    held_out = reference.unseen_scenes
    held_seeds = {reference.scene_seeds[i] for i in held_out}
    held_grids = {grid_digest(reference.labels[i], reference.instances[i]) for i in held_out}
    train = dataset.train_scenes
    seed_hits = [i for i in train if dataset.scene_seeds[i] in held_seeds]
    grid_hits = [
        i for i in train if grid_digest(dataset.labels[i], dataset.instances[i]) in held_grids
    ]
    # The builder's rule against every seen evaluation task of the reference: another goal, or
    # a start at least min_task_separation away.
    ours = dataset.train_tasks
    separation = reference.config.min_task_separation
    scene_of_seed = {dataset.scene_seeds[i]: i for i in train}
    repeats = 0
    seen = reference.eval_tasks
    for e in np.flatnonzero(seen.seen):
        scene = scene_of_seed.get(reference.scene_seeds[int(seen.scene[e])])
        if scene is None:
            continue
        same_goal = (
            (ours.scene == scene)
            & (ours.target == seen.target[e])
            & (ours.instance == seen.instance[e])
        )
        near = np.linalg.norm(ours.start - seen.start[e], axis=1) < separation
        repeats += int(np.sum(same_goal & near))
    mine = set(_task_keys(dataset, "train"))
    kept = sum(key in mine for key in _task_keys(reference, "train"))
    return {
        "eval_tasks_equal": bool(same_eval),
        "eval_descriptions_equal": dataset.eval_descriptions == reference.eval_descriptions,
        "train_scenes_with_a_held_out_seed": seed_hits,
        "train_scenes_with_held_out_grids": grid_hits,
        "train_tasks_repeating_a_seen_eval_task": repeats,
        "reference_train_tasks_included": f"{kept} of {reference.train_tasks.num_tasks}",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--reference", type=Path, default=Path("data/apex-v2"))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    dataset, reference = load_dataset(args.dataset), load_dataset(args.reference)
    tasks = dataset.train_tasks
    per_scene = np.bincount(tasks.scene, minlength=dataset.num_scenes)[list(dataset.train_scenes)]
    by_style = collections.Counter(dataset.scene_styles[int(s)] for s in tasks.scene)
    voxels = int(np.prod(dataset.labels.shape[1:]))
    scene_bytes = {
        "labels": voxels,
        "instances": voxels,
        "render structure": voxels * render.ACCEL_CHANNELS,
    }
    grid = offline.CoverageConfig().grid
    map_bytes = int(np.prod(grid.shape)) * 4
    device = {
        "scenes": dataset.num_scenes * sum(scene_bytes.values()),
        "offline maps": tasks.num_tasks * map_bytes,
    }
    files = {p.name: p.stat().st_size for p in sorted(args.dataset.iterdir()) if p.is_file()}
    found = leaks(dataset)
    checks = against_reference(dataset, reference)
    clean = (
        not found
        and checks["eval_tasks_equal"]
        and not checks["train_scenes_with_a_held_out_seed"]
        and not checks["train_scenes_with_held_out_grids"]
        and checks["train_tasks_repeating_a_seen_eval_task"] == 0
    )
    result = provenance(
        dataset=str(args.dataset),
        reference=str(args.reference),
        scenes={
            "train": len(dataset.train_scenes),
            "held_out": len(dataset.unseen_scenes),
            "all": dataset.num_scenes,
        },
        train_tasks=tasks.num_tasks,
        eval_tasks=dataset.eval_tasks.num_tasks,
        train_tasks_by_style=dict(sorted(by_style.items())),
        train_tasks_per_scene={
            "min": int(per_scene.min()),
            "median": float(np.median(per_scene)),
            "max": int(per_scene.max()),
            "scenes_with_none": int(np.sum(per_scene == 0)),
        },
        bytes_per_scene=scene_bytes,
        bytes_per_task_offline_map=map_bytes,
        device_bytes=device,
        file_bytes=files,
        leaks=found,
        against_reference=checks,
        clean=bool(clean),
    )
    out = args.out or result_path("distribution")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    gib = 2.0**30
    print(
        f"\n{args.dataset}: {dataset.num_scenes} scenes, {tasks.num_tasks} training tasks "
        f"({result['train_tasks_per_scene']}), {dataset.eval_tasks.num_tasks} evaluation tasks"
    )
    print(f"by style: {result['train_tasks_by_style']}")
    print(
        f"device: scenes {device['scenes'] / gib:.1f} GiB, offline maps "
        f"{device['offline maps'] / gib:.2f} GiB; files {sum(files.values()) / gib:.2f} GiB"
    )
    print(f"leaks: {found or 'none'}; against {args.reference}: {checks}")
    print(f"-> {out}")
    if not clean:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
