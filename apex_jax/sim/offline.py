"""Offline attraction maps (paper appendix E.1): one complete attraction map per task.

Before training, the authors flew a scripted coverage path over each task's search area with the
full perception pipeline and stored the resulting attraction map; during RL each newly observed
voxel copies its value from it, so no VLM runs inside the loop. Here the "full pipeline" is the
simulated perception (`sim.perception.captions.perceive` on rendered labels) feeding the online
attraction update (`maps.update` with masks and scores: majority ownership, closest observation
first).

The coverage path, in the episode's map frame: a lawnmower lattice of waypoints `spacing` metres
apart over the map's horizontal extent, at each of `altitudes` (metres above the start), with a
full turn (four headings) at every waypoint, the camera pitched down by `pitch_deg`.

    python -m apex_jax.cli.offline DATASET_DIR     # writes DATASET_DIR/offline_{train,eval}.npz
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core import maps
from apex_jax.core.geometry import MAP_GRID, TRAIN_CAMERA, Camera, GridSpec, Pose
from apex_jax.sim import render, scenes
from apex_jax.sim.perception import captions
from apex_jax.sim.tasks import Dataset

__all__ = [
    "FORMAT_VERSION",
    "build_offline_maps",
    "coverage_poses",
    "CoverageConfig",
    "load_offline_maps",
    "offline_path",
    "save_offline_maps",
]

FORMAT_VERSION = 2


@dataclasses.dataclass(frozen=True)
class CoverageConfig:
    """Scripted coverage flight. spacing: metres between lattice lines (25). altitudes: metres
    relative to the task's start (0 and +15). headings: turns per waypoint (4 = a full turn).
    pitch_deg: camera pitch (-30: looking down, to see the ground objects). num_masks: objects
    the simulated CAP reports per frame (8). camera: the training camera. grid: the episode map
    the maps are built on (the env's grid). perception: the CAP +
    SEG error model (the authors flew the real pipeline, errors included); seed: its noise
    (each task folds in its index, each frame its number; persistent errors per task)."""

    spacing: float = 25.0
    altitudes: tuple[float, ...] = (0.0, 15.0)
    headings: int = 4
    pitch_deg: float = -30.0
    num_masks: int = 8
    camera: Camera = TRAIN_CAMERA
    grid: GridSpec = MAP_GRID
    perception: captions.PerceptionParams = captions.PerceptionParams()
    seed: int = 0


def coverage_poses(config: CoverageConfig = CoverageConfig()) -> Pose:
    """Map-frame poses of the coverage path: Pose(position f32[N, 3], yaw f32[N], pitch f32[N])."""
    half_x, half_y, _ = (0.5 * e for e in config.grid.extent)
    xs = np.arange(-half_x + config.spacing / 2, half_x, config.spacing)
    ys = np.arange(-half_y + config.spacing / 2, half_y, config.spacing)
    poses = []
    for z in config.altitudes:
        for row, x in enumerate(xs):
            for y in ys if row % 2 == 0 else ys[::-1]:  # lawnmower: alternate leg directions
                for h in range(config.headings):
                    poses.append((x, y, z, 2 * math.pi * h / config.headings))
    poses = np.asarray(poses, np.float32)
    pitch = np.full(len(poses), math.radians(config.pitch_deg), np.float32)
    return Pose(jnp.asarray(poses[:, :3]), jnp.asarray(poses[:, 3]), jnp.asarray(pitch))


@functools.partial(jax.jit, static_argnames=("config", "scene_grid", "render_params", "map_params"))
def _fly(
    labels,
    accel,
    instances,
    colours,
    index,
    scene,
    start,
    target,
    colour,
    *,
    config,
    scene_grid,
    render_params,
    map_params,
):
    """Attraction maps f32[B, *config.grid.shape] of B tasks (index i32[B]: their numbers in
    the split, which seed their perception noise; scene, start, target, colour: theirs)."""
    path = coverage_poses(config)
    camera, grid = config.camera, config.grid

    def fly(index, scene, start, target, colour):
        task_key, identity = jax.random.split(
            jax.random.fold_in(jax.random.PRNGKey(config.seed), index)
        )

        def frame(state, inputs):
            pose, number = inputs
            world = Pose(pose.position + start, pose.yaw, pose.pitch)
            depth, image, instance = render.render_indexed(
                labels, accel, scene, world, camera, scene_grid, render_params, instances
            )
            masks, scores = captions.perceive(
                image,
                instance,
                depth,
                colours[scene],
                target,
                colour,
                jax.random.fold_in(task_key, number),
                config.num_masks,
                config.perception,
                identity_key=identity,
            )
            state, _ = maps.update(
                state, depth, pose, camera, grid, map_params, masks=masks, scores=scores
            )
            return state, None

        steps = jnp.arange(path.yaw.shape[0])
        return jax.lax.scan(frame, maps.init(grid), (path, steps))[0].attr

    return jax.vmap(fly)(index, scene, start, target, colour)


def build_offline_maps(
    dataset: Dataset,
    split: str = "train",
    config: CoverageConfig = CoverageConfig(),
    render_params: render.RenderParams = render.RenderParams(),
    map_params: maps.MapParams = maps.MapParams(),
    batch: int = 256,
    accel=None,
) -> np.ndarray:
    """Attraction maps f32[T, X, Y, Z] for the split's T tasks (map frame centred on each start).

    Voxels never observed on the coverage flight stay 0. Tasks fly `batch` at a time (one
    compiled program; the last batch is padded), task i with the noise of its number i in the
    split, so a map does not depend on `batch`. accel: the dataset's render structure
    (`render.build_accel` of its labels, built here when None; `sim.env.scene_accel` keeps it
    for the env).
    """
    if not isinstance(batch, int) or batch < 1:
        raise ValueError(f"batch must be a positive int, got {batch!r}")
    tasks = dataset.tasks(split)
    arrays = (
        jnp.asarray(dataset.labels),
        jnp.asarray(render.build_accel(dataset.labels) if accel is None else accel),
        jnp.asarray(dataset.instances),
        jnp.asarray(dataset.colour_tables),
    )
    fields = (np.arange(tasks.num_tasks), tasks.scene, tasks.start, tasks.target, tasks.colour)
    out = np.zeros((tasks.num_tasks, *config.grid.shape), np.float32)
    batch = min(batch, tasks.num_tasks)
    for first in range(0, tasks.num_tasks, batch):
        rows = np.resize(np.arange(first, min(first + batch, tasks.num_tasks)), batch)
        maps_ = _fly(
            *arrays,
            *(jnp.asarray(np.asarray(f)[rows]) for f in fields),
            config=config,
            scene_grid=scenes.grid(dataset.spec),
            render_params=render_params,
            map_params=map_params,
        )
        count = min(batch, tasks.num_tasks - first)
        out[first : first + count] = np.asarray(maps_)[:count]
    return out


def offline_path(dataset_dir, split: str) -> Path:
    return Path(dataset_dir) / f"offline_{split}.npz"


def save_offline_maps(dataset_dir, split: str, attr: np.ndarray, config: CoverageConfig) -> Path:
    """Write offline_{split}.npz beside the dataset (temp file, then rename)."""
    path = offline_path(dataset_dir, split)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(
        tmp, attr=attr.astype(np.float32), version=FORMAT_VERSION, config=repr(config)
    )
    tmp.replace(path)
    return path


def load_offline_maps(dataset_dir, split: str, num_tasks: int, grid: GridSpec):
    """f32[T, X, Y, Z] from offline_{split}.npz; clear errors if missing, corrupt or mismatched."""
    path = offline_path(dataset_dir, split)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: no offline attraction maps; build them with "
            f"`python -m apex_jax.cli.offline {dataset_dir}`"
        )
    try:
        with np.load(path) as data:
            attr, version = data["attr"], int(data["version"])
    except Exception as error:
        raise ValueError(f"{path}: unreadable offline maps ({error})") from error
    if version != FORMAT_VERSION:
        raise ValueError(f"{path}: format version {version}, expected {FORMAT_VERSION}")
    if attr.shape != (num_tasks, *grid.shape) or not np.all(np.isfinite(attr)):
        raise ValueError(
            f"{path}: maps of shape {attr.shape} (finite: "
            f"{bool(np.all(np.isfinite(attr)))}), expected {(num_tasks, *grid.shape)}"
        )
    return attr
