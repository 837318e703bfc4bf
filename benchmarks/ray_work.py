"""The work of one env step, counted: camera rays, scene-march iterations per ray, map-grid
voxels each ray's segment walks, and the bytes the step's arrays hold, for comparing an env
step's time with the card's limits (rays/s, bandwidth).

Environments of the training env fly random actions; after each step every environment's
frame is rendered again with iteration counts (`render.render_counted`, the same march) and its
map segments (camera -> depth point, or max depth for a no return, clipped to the map range, as
`maps.mark` casts them) are walked with `raycast.traverse`. Counts do not depend on the device.

    python -m benchmarks.ray_work --dataset data/apex --envs 16 --steps 10

Writes runs/benchmarks/ray-work-<device>.json (or --out) and prints a table last.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core import geometry, maps
from apex_jax.core.config import doc_summary
from apex_jax.core.raycast import max_traversal_steps, traverse
from apex_jax.experiments.benchmarking import provenance, result_path
from apex_jax.experiments.flags import positive_int
from apex_jax.sim import render
from apex_jax.sim.env import AerialObjectNav, EnvConfig
from apex_jax.sim.splits import open_env


def frame_counts(env: AerialObjectNav, nav, scene: int) -> tuple[np.ndarray, np.ndarray]:
    """(march iterations i32[R], map voxels walked i32[R]) of one environment's frame (`nav`,
    one env's NavState, in scene `scene`)."""
    cfg = env.config
    pose = geometry.make_pose(nav.position, nav.yaw)
    depth, _, iterations = render.render_counted(
        env.arrays.labels[scene], env.arrays.accel[scene], pose, cfg.camera, env.scene_grid
    )
    map_pose = geometry.make_pose(nav.position - nav.origin, nav.yaw)
    rays = geometry.pixel_rays(cfg.camera) @ geometry.body_to_world_rotation(map_pose).T
    hit, no_return = geometry.valid_depth(depth, cfg.camera)
    reach = jnp.minimum(
        jnp.where(hit, depth, cfg.camera.max_depth),
        cfg.map_params.max_range / jnp.linalg.norm(rays, axis=-1),
    )
    origin = map_pose.position
    ends = jnp.where((hit | no_return)[..., None], origin + reach[..., None] * rays, jnp.nan)
    steps = max_traversal_steps(cfg.grid, cfg.map_params.max_range)
    _, valid = traverse(
        jnp.broadcast_to(origin, ends.shape).reshape(-1, 3), ends.reshape(-1, 3), cfg.grid, steps
    )
    return np.asarray(iterations).ravel(), np.asarray(valid.sum(-1))


def step_bytes(env: AerialObjectNav) -> dict:
    """Bytes one environment's step reads or writes at least once, by part (arrays' sizes)."""
    cfg = env.config
    rays = cfg.camera.width * cfg.camera.height
    voxels = cfg.grid.num_voxels
    state = sum(x.nbytes for x in jax.tree.leaves(maps.init(cfg.grid, cfg.map_dtype)))
    return {
        "ray_setup_in": rays * (12 + 12 + 12 + 4),  # direction, 1 / d, start voxel, t
        "frame_out": rays * (4 + 1 + 4 + 4),  # depth, label, hit voxel, depth-point voxel
        "marks": voxels * (1 + 1 + 4),  # visible, hit, closest: zeroed, written, read
        "map_state": state,  # read and written by the fold (and by the auto-reset select)
        "offline_attr": voxels * 4,  # the task's offline map, read by the fold
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("--dataset", type=Path, default=Path("data/apex"))
    parser.add_argument("--envs", type=positive_int("--envs"), default=16)
    parser.add_argument("--steps", type=positive_int("--steps"), default=10)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    config = EnvConfig(backend="jax")
    env = open_env(args.dataset, "train", config)
    state = jax.jit(lambda e, k: jax.vmap(e.reset)(k))(
        env, jax.random.split(jax.random.PRNGKey(0), args.envs)
    )
    step = jax.jit(lambda e, s, a: jax.vmap(e.step)(s, a))
    rng = np.random.default_rng(0)
    iterations, voxels = [], []
    for _ in range(args.steps):
        state = step(env, state, jnp.asarray(rng.integers(0, env.action_size, args.envs)))
        nav = state.pipeline_state
        scenes = np.asarray(env.arrays.tasks.scene)[np.asarray(nav.task)]
        for i in range(args.envs):
            one = jax.tree.map(lambda x, i=i: x[i], nav)
            its, walked = frame_counts(env, one, int(scenes[i]))
            iterations.append(its)
            voxels.append(walked)
    its, walked = np.concatenate(iterations), np.concatenate(voxels)
    summary = {
        "frames": args.envs * args.steps,
        "rays_per_env_step": int(its.size // (args.envs * args.steps)),
        "march_iterations_mean": float(its[its >= 0].mean()),
        "march_iterations_p99": float(np.percentile(its[its >= 0], 99)),
        "march_unresolved_fraction": float(np.mean(its < 0)),
        "map_voxels_mean": float(walked.mean()),
        "map_voxels_p99": float(np.percentile(walked, 99)),
        "map_voxels_bound": max_traversal_steps(config.grid, config.map_params.max_range),
        "bytes_per_env_step": step_bytes(env),
    }
    result = provenance(config, **summary)
    out = args.out or result_path("ray-work")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    for key, value in summary.items():
        print(f"{key:28} {value}")


if __name__ == "__main__":
    main()
