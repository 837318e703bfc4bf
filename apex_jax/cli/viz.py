"""`python -m apex_jax.cli.viz DATASET --task T`: draw a task, a short random flight and the
maps it built (`experiments.viz`)."""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

from apex_jax.core.geometry import world_to_grid
from apex_jax.experiments.viz import plot_map_slices, plot_task, plt
from apex_jax.sim.env import EnvConfig, NavState
from apex_jax.sim.splits import env_of, load_split

__all__ = ["main"]


def main(argv=None) -> None:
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
