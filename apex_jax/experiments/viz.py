"""Pictures: a scene from above with a task's start, goal instance, distractors and a trajectory,
map slices, and learning curves.

    python -m apex_jax.experiments.viz DATASET_DIR --task 0  # random policy: runs/viz/task0.png

Matplotlib with the Agg backend (files only, no display).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from apex_jax.sim import scenes  # noqa: E402
from apex_jax.sim.picture import top_down  # noqa: E402

__all__ = ["main", "plot_learning_curve", "plot_map_slices", "plot_task"]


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
    {"episode_return": r, "success_rate": s}) is drawn as dashed lines. Saves a PNG at `path`."""
    runs = {"policy": runs} if isinstance(runs, list) else runs
    figure, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, name in zip(axes, ("episode_return", "success_rate"), strict=True):
        for label, rows in runs.items():
            ax.plot([row["env_steps"] for row in rows], [row[name] for row in rows], label=label)
        if baseline is not None and name in baseline:
            ax.axhline(baseline[name], color="gray", linestyle="--", label="random policy")
        rows = next(iter(runs.values()))
        stage_one = [row["env_steps"] for row in rows if row["stage"] == 1]
        if stage_one and rows[-1]["stage"] == 2:  # stage 2 starts where stage 1's last update ends
            ax.axvline(stage_one[-1], color="k", linewidth=0.8, linestyle=":", label="stage 2")
        ax.set_xlabel("env steps")
        ax.set_title(name.replace("_", " "))
        ax.legend(loc="best", fontsize=8)
    if title:
        figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=80)
    plt.close(figure)
    return Path(path)


def main(argv=None) -> None:
    import jax

    from apex_jax.core.geometry import world_to_grid
    from apex_jax.sim.env import EnvConfig, NavState
    from apex_jax.sim.splits import env_of, load_split

    parser = argparse.ArgumentParser(description="Draw a task, a random-policy flight and maps")
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--task", type=int, default=0)
    parser.add_argument("--split", default="train", choices=("train", "eval"))
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="PNG to write (default runs/viz/task<TASK>.png)")
    args = parser.parse_args(argv)
    if args.out is None:
        args.out = Path("runs/viz") / f"task{args.task}.png"

    config = EnvConfig(max_steps=args.steps + 1)
    # No offline maps built: the attraction panel stays empty.
    data = load_split(args.dataset, args.split, config, allow_empty_attraction=True)
    env, dataset = env_of(data, config, allow_empty_attraction=True), data.dataset
    state = env.reset_to(args.task, jax.random.PRNGKey(args.seed))
    step = jax.jit(lambda e, s, a: e.step(s, a))
    rng = np.random.default_rng(args.seed)
    nav: NavState = state.pipeline_state  # pyright: ignore[reportAssignmentType]  # see NavState
    path = [np.asarray(nav.position)]
    for _ in range(args.steps):  # a random policy that avoids turning around, for the picture
        previous = state
        state = step(env, state, np.int32(rng.choice([0, 0, 0, 1, 2, 4, 5])))
        if float(state.done):
            state = previous
            break
        path.append(np.asarray(state.pipeline_state.position))
    tasks = dataset.tasks(args.split)
    scene = int(tasks.scene[args.task])
    description = dataset.descriptions(args.split)[args.task]
    figure = plt.figure(figsize=(16, 5.5))
    grid = figure.add_gridspec(1, 4, width_ratios=(1.3, 1, 1, 1))
    plot_task(
        dataset,
        scene,
        tasks.start[args.task],
        tasks.goal[args.task],
        int(tasks.target[args.task]),
        np.asarray(path),
        f"{dataset.scene_styles[scene]}: {description}",
        ax=figure.add_subplot(grid[0]),
    )
    nav = state.pipeline_state  # pyright: ignore[reportAssignmentType]  # see NavState
    uav_level = int(np.floor(world_to_grid(nav.position - nav.origin, env.config.grid)[2]))
    plot_map_slices(
        nav.maps,
        levels=(None, None, uav_level),
        axes=[figure.add_subplot(grid[i]) for i in (1, 2, 3)],
    )
    figure.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.out, dpi=80)
    print(f"wrote {args.out} ({len(path) - 1} steps)")


if __name__ == "__main__":
    main()
