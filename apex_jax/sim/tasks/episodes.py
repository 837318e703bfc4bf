"""Task records: the sampling configuration, one task (`Task`), the batched arrays the env reads
(`TaskBatch`) and the conversions between them."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from apex_jax.core.geometry import EVAL_CAMERA, MAP_GRID, Camera, GridSpec
from apex_jax.sim import motion
from apex_jax.sim.geodesic import SUCCESS_RADIUS
from apex_jax.sim.scenes import (
    CLASSES,
    COLOURS,
    TARGETS,
    SceneSpec,
    class_id,
)
from apex_jax.sim.tasks.goals import CONTEXT_CLASSES, CONTEXT_RADIUS

__all__ = [
    "DEFAULT_SPEC",
    "FORMAT_VERSION",
    "stack_tasks",
    "Task",
    "TaskBatch",
    "TaskConfig",
    "unstack_tasks",
]

FORMAT_VERSION = 3
"""Version of the dataset directory format written by `save_dataset`."""

DEFAULT_SPEC = SceneSpec()
"""The default scene size (320 x 320 x 64 voxels of 1 m): the 200 m map region centred on a start
stays inside it for starts in a 120 m square band, which holds enough describable goals within
60 m of a start in every style."""

_TARGET_IDS = frozenset(class_id(t) for t in TARGETS)


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """Task sampling rules (hashable; module docstring). Distances in metres.

    altitude: start height range above the ground surface. distance: Euclidean start-to-goal
    range. clearance: no occupied voxel centre within this radius of the start. map_grid: the
    episode's map in the start-centred map frame (the env's grid: APEX's 200 x 200 x 50 m at
    5 m); goal_margin: the goal lies this far inside its horizontal sides. min_start_band,
    edge_margin: the start band fallback for small scenes. success_radius: goal radius of the
    geodesic and of the route check. cell_size: geodesic search cell. min_task_separation:
    starts of tasks sharing a goal, and seen eval vs train starts with the same goal.
    view_camera: the frames of the hidden-start and route checks (the evaluation camera; a test
    or a quick build may pass a smaller one). route_budget: the longest certified route, in
    actions. min_view_fraction: share of the frame the goal covers at the route's end.
    min_view_box: the least height and width of its pixel box there (fraction of the width).
    drone_radius, sweep_step: the environment's collision model (`EnvConfig`'s).
    goal_classes: the categories a goal may have (empty: every target class).
    min_distractors, distractor_gap: the least number of other instances of the goal's category
    that lie inside the episode's map region and at least distractor_gap metres from the goal
    (candidates elsewhere that an agent must check).
    context_classes, context_radius: what the description may name as the goal's surroundings
    (`goals.context_of`). context_pixels: when > 0, the goal must have such a context object and
    it must cover at least this many pixels of one start heading's view_camera frame (what
    points to the goal is visible from the start); 0: no such rule. max_start_pixels: the most
    pixels of the goal that one start heading's view_camera frame may show (0: hidden; a few
    pixels are a speck no detector confirms: `min_view_box` asks for a box of 15 x 15 px at
    256 x 256). confirm_box: when above the detector's own `min_box_fraction`, the least side
    (fraction of the frame's width) of a box the evaluation's detector confirms this suite's
    goals on (`sim.perception.detector.suite_detector`); 0: the detector's rule alone.
    """

    altitude: tuple[float, float] = (6.0, 10.0)
    distance: tuple[float, float] = (20.0, 60.0)
    clearance: float = 3.0
    map_grid: GridSpec = MAP_GRID
    goal_margin: float = 10.0
    min_start_band: float = 20.0
    edge_margin: float = 10.0
    success_radius: float = SUCCESS_RADIUS
    cell_size: float = 2.0
    min_task_separation: float = 30.0
    view_camera: Camera = EVAL_CAMERA
    route_budget: int = 100
    min_view_fraction: float = 0.002
    min_view_box: float = 1.5 * 20.0 / 512.0
    drone_radius: float = motion.DRONE_RADIUS
    sweep_step: float = motion.SWEEP_STEP
    goal_classes: tuple[str, ...] = ()
    min_distractors: int = 0
    distractor_gap: float = 15.0
    context_classes: tuple[str, ...] = CONTEXT_CLASSES
    context_radius: float = CONTEXT_RADIUS
    context_pixels: int = 0
    max_start_pixels: int = 0
    confirm_box: float = 0.0

    def __post_init__(self):
        unknown = [c for c in self.goal_classes if c not in TARGETS]
        if unknown:
            raise ValueError(f"TaskConfig.goal_classes: {unknown} are not target classes")
        unknown = [c for c in self.context_classes if c not in CLASSES]
        if unknown:
            raise ValueError(f"TaskConfig.context_classes: unknown classes {unknown}")
        if min(self.min_distractors, self.context_pixels, self.max_start_pixels) < 0:
            raise ValueError(
                "TaskConfig: min_distractors, context_pixels and max_start_pixels must be >= 0"
            )
        if not 0.0 <= self.confirm_box < 1.0:
            raise ValueError(f"TaskConfig.confirm_box must be in [0, 1), got {self.confirm_box!r}")

    @property
    def map_extent(self) -> tuple[float, float, float]:
        """Metres (x, y, z) of the episode's map region, centred on the start."""
        return self.map_grid.extent


@dataclasses.dataclass(frozen=True, eq=False)
class Task:
    """One task. start: f32[3] metres (scene frame); yaw: radians (multiple of pi/2); target:
    goal category (class id); instance: the goal's instance value (1 + index into the scene's
    objects of that class); colour: its colour id (0 = uncoloured); goal: f32[3] its centre;
    geodesic, euclidean: start-to-goal metres; distractors: other instances of the category in
    the scene; route: certified APEX actions (module docstring); split: "train" / "eval"; seen:
    the scene is a training scene."""

    scene: int
    start: np.ndarray
    yaw: float
    target: int
    instance: int
    colour: int
    goal: np.ndarray
    description: str
    geodesic: float
    euclidean: float
    distractors: int
    route: tuple[int, ...]
    split: str = "train"
    seen: bool = True

    def to_json(self, task_id: int | None = None) -> dict:
        """JSON-ready dict of every field (plus yaw_deg, target_name and colour_name, and "id"
        first when task_id is given): one record of tasks.json."""
        d = {
            "scene": int(self.scene),
            "start": [float(v) for v in self.start],
            "yaw": float(self.yaw),
            "yaw_deg": int(round(math.degrees(self.yaw))) % 360,
            "target": int(self.target),
            "target_name": CLASSES[self.target],
            "instance": int(self.instance),
            "colour": int(self.colour),
            "colour_name": COLOURS[self.colour],
            "goal": [float(v) for v in self.goal],
            "description": self.description,
            "geodesic": float(self.geodesic),
            "euclidean": float(self.euclidean),
            "distractors": int(self.distractors),
            "route": [int(a) for a in self.route],
            "split": self.split,
            "seen": bool(self.seen),
        }
        if task_id is not None:
            d = {"id": int(task_id), **d}
        return d


class TaskBatch(NamedTuple):
    """N tasks as stacked arrays (a pytree of arrays: `jax.device_put` it as is).

    scene i32[N]; start f32[N, 3] metres (scene frame); yaw f32[N] radians; target i32[N] goal
    category ids; instance i32[N] goal instance values; colour i32[N] goal colour ids; goal
    f32[N, 3] goal centres (m); geodesic f32[N] metres; euclidean f32[N] metres; distractors
    i32[N]; route i32[N, L] certified APEX actions, -1 after route_length; route_length i32[N];
    seen bool[N] (scene used in training).
    """

    scene: np.ndarray
    start: np.ndarray
    yaw: np.ndarray
    target: np.ndarray
    instance: np.ndarray
    colour: np.ndarray
    goal: np.ndarray
    geodesic: np.ndarray
    euclidean: np.ndarray
    distractors: np.ndarray
    route: np.ndarray
    route_length: np.ndarray
    seen: np.ndarray

    @property
    def num_tasks(self) -> int:
        """N (`len()` of a NamedTuple is its number of fields)."""
        return int(self.scene.shape[0])


def stack_tasks(tasks: Sequence[Task], route_budget: int) -> TaskBatch:
    """Stack tasks into a `TaskBatch`, padding routes to route_budget actions with -1."""
    n = len(tasks)
    route = np.full((n, route_budget), -1, np.int32)
    for i, t in enumerate(tasks):
        if len(t.route) > route_budget:
            raise ValueError(f"task {i} has a route of {len(t.route)} > {route_budget} actions")
        route[i, : len(t.route)] = t.route

    def column(name, dtype, shape=()):
        return np.array([getattr(t, name) for t in tasks], dtype).reshape(n, *shape)

    return TaskBatch(
        scene=column("scene", np.int32),
        start=column("start", np.float32, (3,)),
        yaw=column("yaw", np.float32),
        target=column("target", np.int32),
        instance=column("instance", np.int32),
        colour=column("colour", np.int32),
        goal=column("goal", np.float32, (3,)),
        geodesic=column("geodesic", np.float32),
        euclidean=column("euclidean", np.float32),
        distractors=column("distractors", np.int32),
        route=route,
        route_length=np.array([len(t.route) for t in tasks], np.int32).reshape(n),
        seen=column("seen", bool),
    )


def unstack_tasks(batch: TaskBatch, descriptions: Sequence[str], split: str) -> list[Task]:
    """Inverse of `stack_tasks` (padding dropped)."""
    return [
        Task(
            scene=int(batch.scene[i]),
            start=batch.start[i].copy(),
            yaw=float(batch.yaw[i]),
            target=int(batch.target[i]),
            instance=int(batch.instance[i]),
            colour=int(batch.colour[i]),
            goal=batch.goal[i].copy(),
            description=descriptions[i],
            geodesic=float(batch.geodesic[i]),
            euclidean=float(batch.euclidean[i]),
            distractors=int(batch.distractors[i]),
            route=tuple(int(a) for a in batch.route[i, : batch.route_length[i]]),
            split=split,
            seen=bool(batch.seen[i]),
        )
        for i in range(batch.num_tasks)
    ]
