"""Pictures: a scene from above with a task's start, goal instance, distractors and a trajectory,
map slices, and learning curves.

    python -m apex_jax.cli.viz DATASET_DIR --task 0  # random policy: runs/viz/task0.png

Matplotlib with the Agg backend (files only, no display).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from apex_jax.sim import scenes  # noqa: E402
from apex_jax.sim.picture import top_down  # noqa: E402

__all__ = ["plot_learning_curve", "plot_map_slices", "plot_task"]


def plot_task(
    dataset, scene: int, start, goal, target: int, trajectory=None, title: str = "", ax=None
):
    """Draw scene `scene` of a `sim.tasks.Dataset` from above with the start (triangle), the goal
    instance (star), the other instances of its category `target` (distractors, small
    crosses), the episode's map region (dashed) and an optional trajectory f32[T, 3] (metres,
    scene frame)."""
    labels = np.asarray(dataset.labels[scene])
    voxel_size = dataset.spec.voxel_size
    ax = ax or plt.subplots(figsize=(6, 6))[1]
    size_x, size_y = labels.shape[0] * voxel_size, labels.shape[1] * voxel_size
    ax.imshow(top_down(labels), extent=(0, size_x, 0, size_y))
    start = np.asarray(start)
    map_extent = dataset.config.map_extent[:2]
    ax.add_patch(
        Rectangle(
            (start[0] - map_extent[0] / 2, start[1] - map_extent[1] / 2),
            *map_extent,
            fill=False,
            ls="--",
            color="k",
            lw=1,
        )
    )
    goal = np.asarray(goal).reshape(3)
    same = dataset.objects[scene].get(scenes.CLASSES[target], np.zeros((0, 3)))
    others = same[np.linalg.norm(same - goal, axis=1) > 1e-3]
    ax.scatter(others[:, 0], others[:, 1], marker="x", s=25, c="k", label="distractors", zorder=3)
    ax.scatter(
        [goal[0]], [goal[1]], marker="*", s=220, c="gold", edgecolors="k", label="goal", zorder=4
    )
    if trajectory is not None:
        path = np.asarray(trajectory)
        ax.plot(path[:, 0], path[:, 1], "-o", color="crimson", ms=3, lw=1.5, label="trajectory")
    ax.scatter(
        [start[0]],
        [start[1]],
        marker="^",
        s=120,
        c="white",
        edgecolors="k",
        label="start",
        zorder=4,
    )
    ax.set(
        xlim=(0, size_x), ylim=(0, size_y), xlabel="x east (m)", ylabel="y north (m)", title=title
    )
    ax.legend(loc="lower right", fontsize=8)
    return ax


def plot_map_slices(map_state, levels=(None, None, None), axes=None):
    """Top views (north up) of the three maps (attraction, exploration, obstacle), each at its z
    level in `levels`, or the max over z where that is None. map_state: one env's `MapState`."""
    axes = axes if axes is not None else plt.subplots(1, 3, figsize=(12, 4))[1]
    for ax, name, cmap, level in zip(
        axes, ("attr", "expl", "obst"), ("magma", "viridis", "gray_r"), levels, strict=True
    ):
        volume = np.asarray(getattr(map_state, name), np.float32)
        view = volume.max(axis=2) if level is None else volume[:, :, level]
        image = ax.imshow(view.T[::-1], cmap=cmap)
        ax.set_title(f"{name} ({'max over z' if level is None else f'z = {level}'})")
        plt.colorbar(image, ax=ax, fraction=0.046)
    return axes


def plot_learning_curve(runs, path, title: str = "", baseline: dict | None = None):
    """Episode return and success rate per update against env steps (`training.train` rows) of
    one run (a list of rows) or several ({label: rows}, e.g. one per seed), with the
    curriculum's stage switch marked; `baseline` (e.g. a random policy's
    {"episode_return": r, "success_rate": s}) is drawn as dashed lines. Saves a PNG at `path`.
    No run, or a run without rows, is a ValueError."""
    runs = {"policy": runs} if isinstance(runs, list) else runs
    if not runs or not all(runs.values()):
        raise ValueError("plot_learning_curve needs at least one run with at least one row")
    figure, axes = plt.subplots(1, 2, figsize=(11, 4))
    try:
        for ax, name in zip(axes, ("episode_return", "success_rate"), strict=True):
            for label, rows in runs.items():
                steps = [row["env_steps"] for row in rows]
                ax.plot(steps, [row[name] for row in rows], label=label)
            if baseline is not None and name in baseline:
                ax.axhline(baseline[name], color="gray", linestyle="--", label="random policy")
            rows = next(iter(runs.values()))
            stage_one = [row["env_steps"] for row in rows if row["stage"] == 1]
            # Stage 2 starts where stage 1's last update ends.
            if stage_one and rows[-1]["stage"] == 2:
                ax.axvline(stage_one[-1], color="k", linewidth=0.8, linestyle=":", label="stage 2")
            ax.set_xlabel("env steps")
            ax.set_title(name.replace("_", " "))
            ax.legend(loc="best", fontsize=8)
        if title:
            figure.suptitle(title, fontsize=10)
        figure.tight_layout()
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(path, dpi=80)
    finally:  # also when a row lacks a metric: no figure is left open
        plt.close(figure)
    return Path(path)
