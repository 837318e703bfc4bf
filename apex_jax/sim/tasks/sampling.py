"""Task sampling: hidden starts, certified routes and the distinctness rules (`TaskConfig`)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core.geometry import GridSpec
from apex_jax.sim import oracle, render, scenes, visibility
from apex_jax.sim.geodesic import GeodesicOracle
from apex_jax.sim.scenes import (
    CLASSES,
    Scene,
    SceneSpec,
    class_id,
)
from apex_jax.sim.tasks.episodes import Task, TaskConfig
from apex_jax.sim.tasks.goals import Goal, context_of, describable_goals, describe

__all__ = [
    "certified_route",
    "geodesic_ceiling",
    "is_clear",
    "sample_tasks",
    "scene_stack",
    "SceneStack",
    "start_band",
]


def start_band(spec: SceneSpec, config: TaskConfig = TaskConfig()) -> tuple[np.ndarray, np.ndarray]:
    """(lo f64[2], hi f64[2]) metres: the x, y range starts are drawn from (module docstring)."""
    extent = np.array(spec.extent[:2], np.float64)
    half = np.array(config.map_extent[:2], np.float64) / 2
    lo, hi = half.copy(), extent - half
    narrow = hi - lo < config.min_start_band
    lo[narrow] = config.edge_margin
    hi[narrow] = extent[narrow] - config.edge_margin
    if np.any(hi <= lo):
        raise ValueError(f"scene extent {tuple(extent)} m leaves no room for starts")
    return lo, hi


def geodesic_ceiling(spec: SceneSpec, config: TaskConfig = TaskConfig()) -> float:
    """Top (m, scene frame) of the geodesic search: the highest map-region ceiling of any start,
    ground + max altitude + half the map height, rounded up to a cell."""
    top = spec.surface_z + config.altitude[1] + config.map_extent[2] / 2
    return math.ceil(top / config.cell_size - 1e-9) * config.cell_size


def is_clear(labels: np.ndarray, voxel_size: float, point, radius: float) -> bool:
    """True iff `point` (metres) is inside the grid and no occupied voxel has its centre within
    `radius` metres of it."""
    p = np.asarray(point, np.float64)
    shape = np.array(labels.shape)
    if np.any(p < 0) or np.any(p >= shape * voxel_size):
        return False
    lo = np.clip(np.floor((p - radius) / voxel_size).astype(int), 0, shape)
    hi = np.clip(np.floor((p + radius) / voxel_size).astype(int) + 1, 0, shape)
    sub = labels[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    axes = [(np.arange(a, b) + 0.5) * voxel_size - c for a, b, c in zip(lo, hi, p, strict=True)]
    d2 = axes[0][:, None, None] ** 2 + axes[1][None, :, None] ** 2 + axes[2][None, None] ** 2
    return not np.any(sub[d2 <= radius * radius])


class SceneStack(NamedTuple):
    """One scene as the renderer and the collision check take it: stacks of one, on the JAX
    device (put there once: the visibility checks render thousands of frames of one scene),
    and the box of every instance, which bounds the pixels a check renders."""

    labels: jax.Array  # u8[1, X, Y, Z]
    accel: jax.Array  # u8[1, X, Y, Z, 4]
    instances: jax.Array  # u8[1, X, Y, Z]
    boxes: dict  # (class id, instance value) -> visibility.Box (`visibility.instance_boxes`)


def scene_stack(scene: Scene) -> SceneStack:
    """The `SceneStack` of a scene (builds its render acceleration structure and boxes)."""
    labels = scene.labels[None]
    return SceneStack(
        jnp.asarray(labels),
        jnp.asarray(render.build_accel(labels)),
        jnp.asarray(scene.instance_ids[None]),
        visibility.instance_boxes(scene.labels, scene.instance_ids, _scene_grid(scene)),
    )


# The start checks' quick frame (64 x 64) and their four headings.
_PREVIEW = 64
_HEADINGS = np.arange(4) * math.pi / 2


def _start_views(
    stack: SceneStack,
    scene: Scene,
    start,
    shown: Sequence[tuple[int, int]],
    config: TaskConfig,
    params: render.RenderParams,
) -> np.ndarray:
    """i64[len(shown)]: per instance (class id, instance value) of `shown`, the most pixels it
    covers in one of the four headings at `start`, in the view_camera frame or in a 64 x 64
    preview of it (the larger count: the rules were first checked on the preview, then on the
    full frame where the preview did not already decide)."""
    camera = config.view_camera
    cameras = [camera]
    if camera.width > _PREVIEW:
        cameras.insert(0, dataclasses.replace(camera, width=_PREVIEW, height=_PREVIEW))
    headings = len(_HEADINGS)
    targets = np.repeat([t for t, _ in shown], headings)
    values = np.repeat([v for _, v in shown], headings)
    boxes = [stack.boxes.get(key) for key in shown for _ in range(headings)]
    positions = np.tile(start, (len(targets), 1))
    yaws = np.tile(_HEADINGS, len(shown))
    most = np.zeros(len(shown), np.int64)
    for cam in cameras:
        pixels = visibility.instance_pixels(
            stack.labels,
            stack.accel,
            stack.instances,
            0,
            positions,
            yaws,
            targets,
            values,
            cam,
            _scene_grid(scene),
            params,
            boxes,
        )
        most = np.maximum(most, pixels.reshape(len(shown), headings).max(axis=1))
    return most


def _scene_grid(scene: Scene) -> GridSpec:
    return scenes.grid(scene.spec)


_VIEW_CANDIDATES = 16  # lattice poses rendered per batch when looking for the route's end
_VIEW_RANGE = (5.0, 30.0)  # metres from the goal at which a route may end
_VIEW_BEARING = math.radians(35.0)  # largest angle between the heading and the goal


def certified_route(
    stack: SceneStack,
    scene: Scene,
    start,
    yaw: float,
    goal: Goal,
    config: TaskConfig,
    params: render.RenderParams,
) -> tuple[int, ...] | None:
    """The fewest APEX actions (at most config.route_budget) from (start, yaw) to a lattice pose
    5-30 m from the goal, facing it within 35 degrees, whose evaluation frame shows the goal on
    at least min_view_fraction of its pixels with a box of min_view_box both ways; None if there
    is none, or if no state within the success radius of the goal is reachable within the
    budget."""
    routes = oracle.lattice_routes(
        stack.accel,
        0,
        _scene_grid(scene),
        start,
        yaw,
        config.map_grid,
        config.drone_radius,
        config.sweep_step,
    )
    reached = (routes.actions >= 0) & (routes.actions <= config.route_budget)
    gap = goal.centre - routes.positions  # [I, J, K, 3]
    if not np.any(reached & (np.linalg.norm(gap, axis=-1) <= config.success_radius)[..., None]):
        return None
    horizontal = np.linalg.norm(gap[..., :2], axis=-1)
    bearing = np.arctan2(gap[..., 1], gap[..., 0])[..., None] - routes.headings
    facing = np.abs(np.arctan2(np.sin(bearing), np.cos(bearing))) <= _VIEW_BEARING
    ok = (
        reached
        & facing
        & ((horizontal >= _VIEW_RANGE[0]) & (horizontal <= _VIEW_RANGE[1]))[..., None]
    )
    states = np.argwhere(ok)
    if not len(states):
        return None
    order = np.lexsort((horizontal[tuple(states[:, :3].T)], routes.actions[tuple(states.T)]))
    states = states[order]
    width = config.view_camera.width
    need = config.min_view_fraction * width * config.view_camera.height
    side = config.min_view_box * width
    for first in range(0, len(states), _VIEW_CANDIDATES):
        chunk = states[first : first + _VIEW_CANDIDATES]
        positions = routes.positions[tuple(chunk[:, :3].T)]
        yaws = routes.headings[chunk[:, 3]]
        padded = np.resize(np.arange(len(chunk)), _VIEW_CANDIDATES)  # one compiled batch size
        pixels, height, breadth = (
            np.asarray(x)[: len(chunk)]
            for x in visibility.instance_view(
                stack.labels,
                stack.accel,
                stack.instances,
                0,
                positions[padded],
                yaws[padded],
                goal.target,
                goal.instance,
                config.view_camera,
                _scene_grid(scene),
                params,
                stack.boxes.get((goal.target, goal.instance)),
            )
        )
        seen = np.flatnonzero((pixels >= need) & (height >= side) & (breadth >= side))
        if len(seen):
            node = chunk[seen[0]]
            return tuple(oracle.route(routes, tuple(node[:3]), int(node[3])))
    return None


def _distractors_in_map(scene: Scene, goal: Goal, start, config: TaskConfig) -> int:
    """Instances of the goal's category, the goal excepted, inside the map region of an episode
    starting at `start` and at least config.distractor_gap metres (horizontally) from the goal."""
    centres = scene.objects[CLASSES[goal.target]][:, :2].astype(np.float64)
    inside = np.all(np.abs(centres - start[:2]) <= np.array(config.map_extent[:2]) / 2, axis=1)
    apart = np.linalg.norm(centres - goal.centre[:2], axis=1) >= config.distractor_gap
    return int(np.sum(inside & apart))


def sample_tasks(
    scene: Scene,
    num_tasks: int,
    seed,
    *,
    scene_index: int = 0,
    split: str = "train",
    seen: bool = True,
    config: TaskConfig = TaskConfig(),
    geodesic: GeodesicOracle | None = None,
    stack: SceneStack | None = None,
    avoid: Sequence[Task] = (),
    max_tries: int = 20000,
    params: render.RenderParams = render.RenderParams(),
    rejections: dict[str, int] | None = None,
    at_least: int | None = None,
) -> list[Task]:
    """Draw `num_tasks` tasks in `scene` following the module's sampling rules.

    seed: anything `np.random.default_rng` accepts. Goals are drawn among `describable_goals`,
    favouring categories and goals this call has used least, among those in range of a start drawn
    uniformly in the start band.
    `avoid`: tasks (of this scene) the new ones must differ from. `geodesic`, `stack`: caches of
    the scene's geodesic search and render stack (built when None). `rejections`, if given,
    counts why candidate starts were refused. Raises RuntimeError if max_tries candidates
    yield fewer than `at_least` tasks (None: num_tasks); otherwise returns those found.
    """
    rng = np.random.default_rng(seed)
    spec = scene.spec
    s = spec.voxel_size
    if geodesic is None:
        geodesic = GeodesicOracle(
            scene.labels, s, config.cell_size, geodesic_ceiling(spec, config), config.success_radius
        )
    stack = scene_stack(scene) if stack is None else stack
    describable = describable_goals(scene, config.goal_classes)
    contexts = {
        (g.target, g.instance): context_of(g, scene, config.context_classes, config.context_radius)
        for g in describable
    }
    goals = [
        g
        for g in describable
        if not config.context_pixels or contexts[g.target, g.instance] is not None
    ]
    if not goals and num_tasks:
        raise RuntimeError(f"scene {scene_index} ({scene.style}) has no describable goal")
    counts = rejections if rejections is not None else {}
    lo, hi = start_band(spec, config)
    half = np.array(config.map_extent[:2]) / 2 - config.goal_margin
    uses_class: dict[int, int] = {}
    uses_goal: dict[tuple[int, int], int] = {}
    tasks: list[Task] = []
    others = list(avoid)

    def refuse(reason):
        counts[reason] = counts.get(reason, 0) + 1

    for _ in range(max_tries):
        if len(tasks) >= num_tasks:
            break
        start = np.empty(3)
        start[:2] = rng.uniform(lo, hi)
        start[2] = spec.surface_z + rng.uniform(*config.altitude)
        start = start.astype(np.float32).astype(np.float64)
        yaw = float(np.float32(int(rng.integers(4)) * math.pi / 2))
        eligible = [
            g
            for g in goals
            if config.distance[0] <= np.linalg.norm(g.centre - start) <= config.distance[1]
            and np.all(np.abs(g.centre[:2] - start[:2]) <= half)
            and _distractors_in_map(scene, g, start, config) >= config.min_distractors
        ]
        if not eligible:
            refuse("no goal in range")
            continue
        weights = np.array(
            [
                1.0
                / (
                    (1 + uses_class.get(g.target, 0)) ** 2
                    * (1 + uses_goal.get((g.target, g.instance), 0)) ** 2
                )
                for g in eligible
            ]
        )
        goal = eligible[int(rng.choice(len(eligible), p=weights / weights.sum()))]
        euclid = float(np.linalg.norm(goal.centre - start))
        if not is_clear(scene.labels, s, start, config.clearance):
            refuse("start not clear")
            continue
        if any(
            o.target == goal.target
            and o.instance == goal.instance
            and np.linalg.norm(o.start - start) < config.min_task_separation
            for o in others
        ):
            refuse("too close to a task with the same goal")
            continue
        distance = geodesic.distance(start, goal.centre[None], key=(goal.target, goal.instance))
        if not math.isfinite(distance):
            refuse("unreachable")
            continue
        context = contexts[goal.target, goal.instance]
        shown = [(goal.target, goal.instance)]
        if config.context_pixels and context is not None:
            shown.append((class_id(context[0]), context[1] + 1))
        pixels = _start_views(stack, scene, start, shown, config, params)
        if pixels[0] > config.max_start_pixels:
            refuse("goal visible at the start")
            continue
        if len(shown) > 1 and pixels[1] < config.context_pixels:
            refuse("context not visible at the start")
            continue
        route = certified_route(stack, scene, start, yaw, goal, config, params)
        if route is None:
            refuse("no certified route")
            continue
        same = len(scene.objects[CLASSES[goal.target]]) - 1
        task = Task(
            scene=scene_index,
            start=start.astype(np.float32),
            yaw=yaw,
            target=goal.target,
            instance=goal.instance,
            colour=goal.colour,
            goal=goal.centre.astype(np.float32),
            description=describe(goal, scene, contexts[goal.target, goal.instance]),
            geodesic=float(np.float32(distance)),
            euclidean=float(np.float32(euclid)),
            distractors=same,
            route=route,
            split=split,
            seen=seen,
        )
        tasks.append(task)
        others.append(task)
        uses_class[goal.target] = uses_class.get(goal.target, 0) + 1
        uses_goal[goal.target, goal.instance] = uses_goal.get((goal.target, goal.instance), 0) + 1
    if len(tasks) < (num_tasks if at_least is None else at_least):
        raise RuntimeError(
            f"scene {scene_index} ({scene.style}, seed {scene.seed}): only {len(tasks)} of "
            f"{num_tasks} tasks after {max_tries} tries (refused: {counts})"
        )
    return tasks
