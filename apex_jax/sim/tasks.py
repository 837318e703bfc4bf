"""Tasks (episodes), APEX's train / eval splits, geodesic distances and the dataset directory.

A task is: a scene index; a start position (metres, scene frame: x east, y north, z up, origin at
the scene's low corner) and a start yaw (radians, counter-clockwise from +x, a multiple of
pi / 2: APEX snaps headings to the cardinal directions); a target class id (one of
`scenes.TARGETS`); the centres of *all* instances of that class in the scene (sorted by distance
from the start; the generator places at most `scenes.MAX_INSTANCES` = `TaskConfig.max_targets`
objects of a class, so none is dropped; NaN-padded in a `TaskBatch`) and their count; a text
description from a template table; the Euclidean distance from the start to the nearest
instance centre; and the geodesic distance (below).

Sampling rules (APEX, see the facts file "Environment"), all deterministic from a seed:
- altitude: the start is 6-10 m above the ground surface;
- distance: the nearest instance of the target class is 15-60 m (Euclidean, 3D) from the start;
- clearance: no occupied voxel has its centre within 3 m of the start (so the start is free);
- map region: the episode's 200 x 200 x 50 m map is centred on the start; starts are drawn so
  that its horizontal extent lies inside the scene: x, y in [100, W - 100] m ([100, 156] for the
  default 256 m scene). Where that band is narrower than `TaskConfig.min_start_band` (scenes
  smaller than about 220 m, e.g. test scenes), starts are drawn from [edge_margin,
  W - edge_margin] instead and the map region extends past the scene edge (which renders as
  empty air);
- the geodesic distance is finite; an eval task differs from every training task of its scene
  (another target class, or a start at least `min_task_separation` metres away).

Geodesic distance (`geodesic_distance`, computed offline at dataset build time): the scene is
coarsened to cubic cells of `cell_size` metres (2 m by default); a cell is free iff no occupied
voxel lies inside it; cells above `ceiling` (the highest map-region top any start can have:
ground + 10 m + 25 m, rounded up to a cell) are not part of the search. Moves go to any of the 26
neighbours at their metric length (cell_size x 1, sqrt 2 or sqrt 3), and only when every cell of
the move's bounding box is free (no cutting corners between obstacles). The goal set is every free
cell whose centre lies within `success_radius` (10 m) of some instance centre of the target class.
The geodesic is |start - centre of the start's cell| + the shortest path length from that cell
to the goal set (inf if the start's cell is not free or nothing is reachable). Every term is the
length of a real segment, so by the triangle inequality geodesic >= euclidean - success_radius.
scipy's Dijkstra is used when scipy is importable, an exact NumPy relaxation otherwise.

Splits (APEX): train = 9 scenes x 4 tasks; eval = 12 scenes x 10 tasks, the first 9 eval scenes
being the 9 training scenes ("seen") and the last 3 held-out scenes ("unseen"). Styles cycle
through `scenes.STYLES` over the scene index. `num_train_scenes` scales the training set.

Dataset directory (`build_dataset` / `save_dataset` / `load_dataset`):
- `scenes.npz`: `labels` uint8[S, X, Y, Z] (compressed);
- `tasks.json`: {"format_version", "tasks": [task dict, ...]} with every field of a task plus
  "id", "split" ("train" / "eval") and "seen";
- `meta.json`: format version, the scene spec, the class table, the task configuration, the
  seeds, per-scene style / seed / split and object centres, the split scene lists.

CLI: `python -m apex_jax.sim.tasks build DIR [--seed S] [--num-train-scenes N] ...` and
`python -m apex_jax.sim.tasks info DIR`.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import re
import sys
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from apex_jax.sim.scenes import (
    CLASSES,
    MAX_INSTANCES,
    STYLES,
    TARGETS,
    Scene,
    SceneSpec,
    build_scene,
    class_id,
)

FORMAT_VERSION = 1
"""Version of the dataset directory format written by `save_dataset`."""

SUCCESS_RADIUS = 10.0
"""APEX's success radius (m): within this distance of a target instance."""

DEFAULT_SPEC = SceneSpec()
"""The default scene size (256 x 256 x 64 voxels of 1 m)."""

_TARGET_IDS = frozenset(class_id(t) for t in TARGETS)


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """Task sampling rules (hashable). Distances in metres.

    altitude: start height range above the ground surface. distance: Euclidean start-to-nearest-
    target range. clearance: no occupied voxel centre within this radius of the start.
    map_extent: the episode's map region (x, y, z), centred on the start. min_start_band and
    edge_margin: the start band fallback for small scenes (module docstring). success_radius:
    goal radius of the geodesic. cell_size: geodesic search cell. max_targets: instances kept
    per task (nearest first; the default keeps all). min_task_separation: eval vs train task
    distinctness.
    """

    altitude: tuple[float, float] = (6.0, 10.0)
    distance: tuple[float, float] = (15.0, 60.0)
    clearance: float = 3.0
    map_extent: tuple[float, float, float] = (200.0, 200.0, 50.0)
    min_start_band: float = 20.0
    edge_margin: float = 10.0
    success_radius: float = SUCCESS_RADIUS
    cell_size: float = 2.0
    max_targets: int = MAX_INSTANCES
    min_task_separation: float = 10.0

    def to_dict(self) -> dict:
        """JSON-ready dict (inverse: `from_dict`)."""
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> TaskConfig:
        """The config of a `to_dict` dict (unknown keys are ignored)."""
        fields = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: tuple(v) if isinstance(v, list) else v
                      for k, v in d.items() if k in fields})


@dataclasses.dataclass(frozen=True, eq=False)
class Task:
    """One task. start: f32[3] metres (scene frame); yaw: radians (multiple of pi/2);
    target: class id; targets: f32[n, 3] all instance centres of the target class (nearest
    first, n <= max_targets); geodesic, euclidean: metres; split: "train" / "eval"; seen: the
    scene is a training scene."""

    scene: int
    start: np.ndarray
    yaw: float
    target: int
    targets: np.ndarray
    description: str
    geodesic: float
    euclidean: float
    split: str = "train"
    seen: bool = True

    def to_json(self, task_id: int | None = None) -> dict:
        """JSON-ready dict of every field (plus yaw_deg, target_name, num_targets, and "id"
        first when task_id is given): one record of tasks.json."""
        d = {
            "scene": int(self.scene),
            "start": [float(v) for v in self.start],
            "yaw": float(self.yaw),
            "yaw_deg": int(round(math.degrees(self.yaw))) % 360,
            "target": int(self.target),
            "target_name": CLASSES[self.target],
            "targets": [[float(v) for v in p] for p in self.targets],
            "num_targets": int(len(self.targets)),
            "description": self.description,
            "geodesic": float(self.geodesic),
            "euclidean": float(self.euclidean),
            "split": self.split,
            "seen": bool(self.seen),
        }
        if task_id is not None:
            d = {"id": int(task_id), **d}
        return d


class TaskBatch(NamedTuple):
    """N tasks as stacked arrays (a pytree of arrays: `jax.device_put` it as is).

    scene i32[N]; start f32[N, 3] metres (scene frame); yaw f32[N] radians; target i32[N] class
    ids; targets f32[N, MAX, 3] instance centres, NaN beyond num_targets; num_targets i32[N];
    geodesic f32[N] metres; euclidean f32[N] metres; seen bool[N] (scene used in training).
    """

    scene: np.ndarray
    start: np.ndarray
    yaw: np.ndarray
    target: np.ndarray
    targets: np.ndarray
    num_targets: np.ndarray
    geodesic: np.ndarray
    euclidean: np.ndarray
    seen: np.ndarray

    @property
    def num_tasks(self) -> int:
        """N (`len()` of a NamedTuple is its number of fields)."""
        return int(self.scene.shape[0])


def stack_tasks(tasks: Sequence[Task], max_targets: int) -> TaskBatch:
    """Stack tasks into a `TaskBatch`, padding instance lists to max_targets with NaN."""
    n = len(tasks)
    targets = np.full((n, max_targets, 3), np.nan, np.float32)
    for i, t in enumerate(tasks):
        if len(t.targets) > max_targets:
            raise ValueError(f"task {i} has {len(t.targets)} targets > max_targets {max_targets}")
        targets[i, : len(t.targets)] = t.targets
    return TaskBatch(
        scene=np.array([t.scene for t in tasks], np.int32).reshape(n),
        start=np.array([t.start for t in tasks], np.float32).reshape(n, 3),
        yaw=np.array([t.yaw for t in tasks], np.float32).reshape(n),
        target=np.array([t.target for t in tasks], np.int32).reshape(n),
        targets=targets,
        num_targets=np.array([len(t.targets) for t in tasks], np.int32).reshape(n),
        geodesic=np.array([t.geodesic for t in tasks], np.float32).reshape(n),
        euclidean=np.array([t.euclidean for t in tasks], np.float32).reshape(n),
        seen=np.array([t.seen for t in tasks], bool).reshape(n),
    )


def unstack_tasks(batch: TaskBatch, descriptions: Sequence[str], split: str) -> list[Task]:
    """Inverse of `stack_tasks` (padding dropped)."""
    out = []
    for i in range(batch.num_tasks):
        k = int(batch.num_targets[i])
        out.append(Task(
            scene=int(batch.scene[i]), start=batch.start[i].copy(), yaw=float(batch.yaw[i]),
            target=int(batch.target[i]), targets=batch.targets[i, :k].copy(),
            description=descriptions[i], geodesic=float(batch.geodesic[i]),
            euclidean=float(batch.euclidean[i]), split=split, seen=bool(batch.seen[i]),
        ))
    return out


# --------------------------------------------------------------------------------------------
# Descriptions
# --------------------------------------------------------------------------------------------

_COLOURS = ("red", "blue", "white", "green", "yellow", "black", "grey", "orange")

DESCRIPTIONS: dict[str, tuple[str, ...]] = {
    "car": ("a {colour} car parked on the street", "the {colour} car by the roadside",
            "a {colour} car parked near the houses"),
    "bus": ("a {colour} bus on the road", "the {colour} city bus driving down the street"),
    "tent": ("a {colour} tent near the trees", "the {colour} camping tent next to a campfire",
             "a {colour} tent pitched on the grass"),
    "umbrella": ("a {colour} beach umbrella on the sand", "the {colour} parasol by the water"),
    "beach chair": ("a {colour} beach chair on the sand",
                    "the {colour} deck chair next to an umbrella"),
    "playground": ("a children's playground with a slide", "the playground next to a sandbox"),
    "sandbox": ("a sandbox near the playground", "the children's sandbox"),
    "bench": ("a {colour} bench beside the path", "the {colour} bench near a lamp post"),
    "boat": ("a {colour} boat on the water", "the {colour} boat moored at the pier"),
    "pool": ("a swimming pool in a back garden", "the blue pool behind a house"),
    "picnic table": ("a wooden picnic table on the lawn", "the picnic table near the trees"),
    "fountain": ("a fountain in the middle of a plaza", "the fountain surrounded by benches"),
    "lamp post": ("a street lamp on the sidewalk", "the lamp post by the road"),
    "campfire": ("a campfire near the tents", "the campfire at the campsite"),
}
"""Templates per target class. Colours are decorative (label grids have no colour): any
instance of the class completes the task."""


def describe(target: str | int, rng: np.random.Generator) -> str:
    """A text description of a target class drawn from `DESCRIPTIONS`."""
    name = CLASSES[target] if isinstance(target, int | np.integer) else CLASSES[class_id(target)]
    templates = DESCRIPTIONS[name]
    text = templates[int(rng.integers(len(templates)))]
    text = text.format(colour=_COLOURS[int(rng.integers(len(_COLOURS)))])
    return re.sub(r"\ba (?=[aeiou])", "an ", text)


# --------------------------------------------------------------------------------------------
# Geodesic distance
# --------------------------------------------------------------------------------------------

# The 13 "positive" neighbour offsets of the 26-neighbourhood: each undirected edge once.
_OFFSETS = tuple(o for o in itertools.product((-1, 0, 1), repeat=3) if o > (0, 0, 0))


def _cell_factor(voxel_size: float, cell_size: float) -> int:
    f = cell_size / voxel_size
    if f < 1.0 - 1e-9 or abs(f - round(f)) > 1e-6:
        raise ValueError(
            f"cell_size {cell_size} must be a whole multiple of voxel_size {voxel_size}"
        )
    return int(round(f))


def coarse_free_space(labels: np.ndarray, voxel_size: float, cell_size: float = 2.0,
                      ceiling: float | None = None) -> np.ndarray:
    """bool[CX, CY, CZ]: cell (a, b, c) (cube of cell_size metres from the origin) is free iff
    no occupied (non-zero) voxel lies inside it. Only cells below `ceiling` metres (rounded up to
    whole cells; default the grid's top) are returned; partial cells at the grid's edge are
    padded with air."""
    labels = np.asarray(labels)
    if labels.ndim != 3:
        raise ValueError(f"labels must be [X, Y, Z], got shape {labels.shape}")
    f = _cell_factor(voxel_size, cell_size)
    nz = labels.shape[2] if ceiling is None else int(math.ceil(ceiling / cell_size - 1e-9)) * f
    nz = max(f, min(nz, int(math.ceil(labels.shape[2] / f)) * f))
    occ = labels[:, :, :nz] != 0
    pads = [(0, -n % f) for n in (occ.shape[0], occ.shape[1])] + [(0, nz - occ.shape[2])]
    if any(p[1] for p in pads):
        occ = np.pad(occ, pads)
    cx, cy, cz = (n // f for n in occ.shape)
    return ~occ.reshape(cx, f, cy, f, cz, f).any(axis=(1, 3, 5))


def _edge_slices(shape, offset):
    """Slices (sa, sb) with b = a + offset for every pair inside the grid, and the slices of
    every cell in the move's bounding box (the sub-offsets)."""
    def sl(d, e, n):
        return slice(max(0, -d) + e, n - max(0, d) + e)

    sa = tuple(sl(d, 0, n) for d, n in zip(offset, shape, strict=True))
    sb = tuple(sl(d, d, n) for d, n in zip(offset, shape, strict=True))
    boxes = [tuple(sl(d, e, n) for d, e, n in zip(offset, sub, shape, strict=True))
             for sub in itertools.product(*[(0, d) if d else (0,) for d in offset])]
    return sa, sb, boxes


def _edges(free: np.ndarray, cell_size: float):
    """(sa, sb, allowed bool[...], length) per positive offset: moves a <-> a + offset allowed
    where every cell of the move's bounding box is free."""
    for offset in _OFFSETS:
        sa, sb, boxes = _edge_slices(free.shape, offset)
        ok = free[boxes[0]].copy()
        for box in boxes[1:]:
            ok &= free[box]
        yield sa, sb, ok, cell_size * math.sqrt(sum(d * d for d in offset))


def _scipy_graph(free: np.ndarray, cell_size: float):
    from scipy.sparse import csr_matrix

    idx = np.arange(free.size, dtype=np.int64).reshape(free.shape)
    rows, cols, weights = [], [], []
    for sa, sb, ok, w in _edges(free, cell_size):
        rows.append(idx[sa][ok])
        cols.append(idx[sb][ok])
        weights.append(np.full(rows[-1].shape, w))
    r, c, w = (np.concatenate(x) if x else np.zeros(0) for x in (rows, cols, weights))
    return csr_matrix((w, (r, c)), shape=(free.size, free.size))


def _relax(free: np.ndarray, goal: np.ndarray, cell_size: float) -> np.ndarray:
    """Exact shortest-path distances by in-place Bellman-Ford sweeps (NumPy fallback)."""
    dist = np.where(goal & free, 0.0, np.inf)
    edges = list(_edges(free, cell_size))
    changed = True
    while changed:
        changed = False
        for sa, sb, ok, w in edges:
            da, db = dist[sa], dist[sb]
            for dst, src in ((da, db), (db, da)):
                cand = np.where(ok, src + w, np.inf)
                better = cand < dst
                if better.any():
                    dst[better] = cand[better]
                    changed = True
    return dist


def _have_scipy() -> bool:
    try:
        import scipy.sparse.csgraph  # noqa: F401
    except ImportError:
        return False
    return True


def distance_field(free: np.ndarray, goal: np.ndarray, cell_size: float,
                   method: str = "auto", graph=None) -> np.ndarray:
    """f64[CX, CY, CZ]: metres of the shortest 26-connected, no-corner-cutting path over free
    cells from each cell to the nearest goal cell (0 on free goal cells, inf where unreachable
    or not free). method: "scipy" (Dijkstra), "numpy" (relaxation) or "auto"."""
    free = np.asarray(free, bool)
    goal = np.asarray(goal, bool) & free
    if goal.shape != free.shape:
        raise ValueError(f"goal shape {goal.shape} != free shape {free.shape}")
    if method == "auto":
        method = "scipy" if _have_scipy() else "numpy"
    if not goal.any():
        return np.full(free.shape, np.inf)
    if method == "numpy":
        return _relax(free, goal, cell_size)
    if method != "scipy":
        raise ValueError(f"method must be 'auto', 'scipy' or 'numpy', got {method!r}")
    from scipy.sparse.csgraph import dijkstra

    graph = _scipy_graph(free, cell_size) if graph is None else graph
    dist = dijkstra(graph, directed=False, indices=np.flatnonzero(goal), min_only=True)
    return np.where(free.ravel(), dist, np.inf).reshape(free.shape)


def goal_cells(free: np.ndarray, targets: np.ndarray, cell_size: float,
               radius: float) -> np.ndarray:
    """bool[CX, CY, CZ]: free cells whose centre lies within `radius` m of some target centre
    (targets f32[N, 3] metres in the grid's frame; NaN rows are ignored)."""
    goal = np.zeros(free.shape, bool)
    shape = np.array(free.shape)
    for t in np.asarray(targets, np.float64).reshape(-1, 3):
        if not np.all(np.isfinite(t)):
            continue
        lo = np.clip(np.floor((t - radius) / cell_size).astype(int), 0, shape)
        hi = np.clip(np.floor((t + radius) / cell_size).astype(int) + 1, 0, shape)
        if np.any(hi <= lo):
            continue
        axes = [(np.arange(a, b) + 0.5) * cell_size - c for a, b, c in zip(lo, hi, t, strict=True)]
        d2 = axes[0][:, None, None] ** 2 + axes[1][None, :, None] ** 2 + axes[2][None, None] ** 2
        goal[lo[0]: hi[0], lo[1]: hi[1], lo[2]: hi[2]] |= d2 <= radius * radius
    return goal & free


class GeodesicOracle:
    """Geodesic distances in one scene (see the module docstring), caching the coarse free
    space, the search graph and one distance field per goal key (e.g. target class)."""

    def __init__(self, labels: np.ndarray, voxel_size: float, cell_size: float = 2.0,
                 ceiling: float | None = None, radius: float = SUCCESS_RADIUS,
                 method: str = "auto"):
        self.cell_size = float(cell_size)
        self.radius = float(radius)
        self.method = "scipy" if method == "auto" and _have_scipy() else (
            "numpy" if method == "auto" else method)
        self.free = coarse_free_space(labels, voxel_size, cell_size, ceiling)
        self._graph = None
        self._fields: dict = {}

    def field(self, targets: np.ndarray, key=None) -> np.ndarray:
        """Distance field f64[CX, CY, CZ] (metres) to the goal set of `targets` f32[N, 3]."""
        if key is not None and key in self._fields:
            return self._fields[key]
        goal = goal_cells(self.free, targets, self.cell_size, self.radius)
        if self.method == "scipy" and self._graph is None and goal.any():
            self._graph = _scipy_graph(self.free, self.cell_size)
        dist = distance_field(self.free, goal, self.cell_size, self.method, self._graph)
        if key is not None:
            self._fields[key] = dist
        return dist

    def distance(self, start, targets: np.ndarray, key=None) -> float:
        """Geodesic metres from `start` f[3] to the goal set of `targets`; inf if unreachable."""
        start = np.asarray(start, np.float64)
        cell = np.floor(start / self.cell_size).astype(int)
        if np.any(cell < 0) or np.any(cell >= self.free.shape) or not self.free[tuple(cell)]:
            return math.inf
        d = self.field(targets, key)[tuple(cell)]
        if not np.isfinite(d):
            return math.inf
        return float(np.linalg.norm(start - (cell + 0.5) * self.cell_size) + d)


def geodesic_distance(labels: np.ndarray, voxel_size: float, start, targets,
                      radius: float = SUCCESS_RADIUS, cell_size: float = 2.0,
                      ceiling: float | None = None, method: str = "auto") -> float:
    """Geodesic metres from `start` (f[3], scene frame) to within `radius` of the nearest of
    `targets` (f[N, 3]) over the free space of a label grid (module docstring); inf if none is
    reachable. Always >= (Euclidean distance to the nearest target) - radius."""
    oracle = GeodesicOracle(labels, voxel_size, cell_size, ceiling, radius, method)
    return oracle.distance(start, np.asarray(targets, np.float64).reshape(-1, 3))


# --------------------------------------------------------------------------------------------
# Task sampling
# --------------------------------------------------------------------------------------------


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
    sub = labels[lo[0]: hi[0], lo[1]: hi[1], lo[2]: hi[2]]
    axes = [(np.arange(a, b) + 0.5) * voxel_size - c for a, b, c in zip(lo, hi, p, strict=True)]
    d2 = axes[0][:, None, None] ** 2 + axes[1][None, :, None] ** 2 + axes[2][None, None] ** 2
    return not np.any(sub[d2 <= radius * radius])


def sample_tasks(scene: Scene, num_tasks: int, seed, *, scene_index: int = 0,
                 split: str = "train", seen: bool = True, config: TaskConfig = TaskConfig(),
                 oracle: GeodesicOracle | None = None, avoid: Sequence[Task] = (),
                 max_tries: int = 20000) -> list[Task]:
    """Draw `num_tasks` tasks in `scene` following the module's sampling rules.

    seed: anything `np.random.default_rng` accepts. Target classes are drawn among those with an
    instance 15-60 m from the start, favouring classes this call has used least. `avoid`: tasks
    (of this scene) the new ones must differ from. Raises RuntimeError if max_tries starts do
    not yield enough tasks.
    """
    rng = np.random.default_rng(seed)
    spec = scene.spec
    labels = scene.labels
    s = spec.voxel_size
    if oracle is None:
        oracle = GeodesicOracle(labels, s, config.cell_size, geodesic_ceiling(spec, config),
                                config.success_radius)
    classes = [(class_id(t), scene.objects[t].astype(np.float64)) for t in TARGETS
               if t in scene.objects and len(scene.objects[t])]
    if not classes and num_tasks:
        raise RuntimeError(f"scene {scene_index} ({scene.style}) has no target objects")
    lo, hi = start_band(spec, config)
    uses = dict.fromkeys((c for c, _ in classes), 0)
    tasks: list[Task] = []
    others = list(avoid)
    tries = 0
    while len(tasks) < num_tasks:
        tries += 1
        if tries > max_tries:
            raise RuntimeError(
                f"scene {scene_index} ({scene.style}, seed {scene.seed}): only {len(tasks)} of "
                f"{num_tasks} tasks after {max_tries} tries"
            )
        start = np.empty(3)
        start[:2] = rng.uniform(lo, hi)
        start[2] = spec.surface_z + rng.uniform(*config.altitude)
        start = start.astype(np.float32).astype(np.float64)
        if not is_clear(labels, s, start, config.clearance):
            continue
        nearest = {c: float(np.min(np.linalg.norm(pos - start, axis=1))) for c, pos in classes}
        eligible = [c for c, _ in classes
                    if config.distance[0] <= nearest[c] <= config.distance[1]]
        if not eligible:
            continue
        weights = np.array([1.0 / (1 + uses[c]) ** 2 for c in eligible])
        target = eligible[int(rng.choice(len(eligible), p=weights / weights.sum()))]
        if any(o.target == target and np.linalg.norm(o.start - start)
               < config.min_task_separation for o in others):
            continue
        positions = dict(classes)[target]
        geodesic = oracle.distance(start, positions, key=target)
        if not math.isfinite(geodesic):
            continue
        order = np.argsort(np.linalg.norm(positions - start, axis=1), kind="stable")
        kept = positions[order[: config.max_targets]].astype(np.float32)
        euclid = float(np.linalg.norm(kept[0].astype(np.float64) - start))
        task = Task(
            scene=scene_index, start=start.astype(np.float32),
            yaw=float(np.float32(int(rng.integers(4)) * math.pi / 2)), target=target,
            targets=kept, description=describe(target, rng),
            geodesic=float(np.float32(geodesic)), euclidean=float(np.float32(euclid)),
            split=split, seen=seen,
        )
        tasks.append(task)
        others.append(task)
        uses[target] += 1
    return tasks


# --------------------------------------------------------------------------------------------
# Dataset
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Dataset:
    """Scenes and tasks of one dataset.

    labels: uint8[S, X, Y, Z] label grids (scene frame, `scenes.grid(spec)`). train_tasks,
    eval_tasks: `TaskBatch`es (indices into labels in `.scene`); *_descriptions: their texts.
    scene_styles, scene_seeds: per scene. train_scenes: scene indices used for training;
    eval_scenes: scene indices of the eval suite (seen ones first); objects: per scene, class
    name -> f32[N, 3] object centres (metres). config: the task rules; seed: the dataset seed.
    """

    labels: np.ndarray
    spec: SceneSpec
    train_tasks: TaskBatch
    eval_tasks: TaskBatch
    train_descriptions: tuple[str, ...]
    eval_descriptions: tuple[str, ...]
    scene_styles: tuple[str, ...]
    scene_seeds: tuple[int, ...]
    train_scenes: tuple[int, ...]
    eval_scenes: tuple[int, ...]
    objects: tuple[dict[str, np.ndarray], ...]
    config: TaskConfig
    seed: int

    @property
    def num_scenes(self) -> int:
        """S, the number of scenes."""
        return int(self.labels.shape[0])

    @property
    def unseen_scenes(self) -> tuple[int, ...]:
        """Eval scenes never used in training."""
        return tuple(i for i in self.eval_scenes if i not in self.train_scenes)


def scene_seed(seed: int, index: int) -> int:
    """Seed of scene `index` of the dataset with seed `seed`."""
    return int(np.random.SeedSequence([int(seed), 0, int(index)]).generate_state(1)[0])


def make_dataset(seed: int = 0, num_train_scenes: int = 9, tasks_per_train_scene: int = 4,
                 num_unseen_scenes: int = 3, tasks_per_eval_scene: int = 10,
                 num_seen_eval_scenes: int | None = None, spec: SceneSpec = DEFAULT_SPEC,
                 config: TaskConfig = TaskConfig(), styles: Sequence[str] = STYLES,
                 verbose: bool = False) -> Dataset:
    """Generate scenes and tasks in memory (APEX's splits by default; module docstring).

    Scenes 0..num_train_scenes-1 are training scenes, the next num_unseen_scenes are held out.
    The eval suite covers the first num_seen_eval_scenes (default min(9, num_train_scenes))
    training scenes and the held-out ones. Scene i has style styles[i % len(styles)].
    """
    if num_train_scenes < 1 or num_unseen_scenes < 0:
        raise ValueError("need num_train_scenes >= 1 and num_unseen_scenes >= 0")
    seen_eval = min(9, num_train_scenes) if num_seen_eval_scenes is None else num_seen_eval_scenes
    if not 0 <= seen_eval <= num_train_scenes:
        raise ValueError(f"num_seen_eval_scenes must be in [0, {num_train_scenes}]")
    styles = tuple(styles)
    n_scenes = num_train_scenes + num_unseen_scenes
    labels = np.empty((n_scenes, *spec.shape), np.uint8)
    seeds, scene_styles, objects = [], [], []
    train, evals, train_desc, eval_desc = [], [], [], []
    ceiling = geodesic_ceiling(spec, config)
    eval_scenes = tuple(range(seen_eval)) + tuple(range(num_train_scenes, n_scenes))
    for i in range(n_scenes):
        t0 = time.perf_counter()
        style = styles[i % len(styles)]
        scene = build_scene(scene_seed(seed, i), style, spec)
        labels[i] = scene.labels
        seeds.append(scene.seed)
        scene_styles.append(style)
        objects.append(scene.objects)
        oracle = GeodesicOracle(scene.labels, spec.voxel_size, config.cell_size, ceiling,
                                config.success_radius)
        mine: list[Task] = []
        if i < num_train_scenes:
            mine = sample_tasks(scene, tasks_per_train_scene, [seed, 1, i], scene_index=i,
                                split="train", seen=True, config=config, oracle=oracle)
            train += mine
        if i in eval_scenes:
            evals += sample_tasks(scene, tasks_per_eval_scene, [seed, 2, i], scene_index=i,
                                  split="eval", seen=i < num_train_scenes, config=config,
                                  oracle=oracle, avoid=mine)
        if verbose:
            print(f"scene {i:3d} {style:12s} {time.perf_counter() - t0:6.2f} s", flush=True)
    train_desc = tuple(t.description for t in train)
    eval_desc = tuple(t.description for t in evals)
    return Dataset(
        labels=labels, spec=spec,
        train_tasks=stack_tasks(train, config.max_targets),
        eval_tasks=stack_tasks(evals, config.max_targets),
        train_descriptions=train_desc, eval_descriptions=eval_desc,
        scene_styles=tuple(scene_styles), scene_seeds=tuple(seeds),
        train_scenes=tuple(range(num_train_scenes)), eval_scenes=eval_scenes,
        objects=tuple(objects), config=config, seed=int(seed),
    )


def _write_atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_dataset(dataset: Dataset, path) -> Path:
    """Write `scenes.npz`, `tasks.json` and `meta.json` into directory `path` (created)."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    records = []
    for split, batch, desc in (("train", dataset.train_tasks, dataset.train_descriptions),
                               ("eval", dataset.eval_tasks, dataset.eval_descriptions)):
        for task in unstack_tasks(batch, desc, split):
            records.append(task.to_json(task_id=len(records)))
    split_of = {i: "train" for i in dataset.train_scenes}
    meta = {
        "format_version": FORMAT_VERSION,
        "kind": "apex_jax.sim dataset",
        "seed": dataset.seed,
        "spec": dataset.spec.to_dict(),
        "classes": list(CLASSES),
        "targets": list(TARGETS),
        "task_config": dataset.config.to_dict(),
        "num_scenes": dataset.num_scenes,
        "train_scenes": list(dataset.train_scenes),
        "eval_scenes": list(dataset.eval_scenes),
        "geodesic": {
            "cell_size": dataset.config.cell_size,
            "ceiling": geodesic_ceiling(dataset.spec, dataset.config),
            "success_radius": dataset.config.success_radius,
            "connectivity": "26-neighbour, metric step lengths, no corner cutting",
        },
        "scenes": [
            {"index": i, "seed": dataset.scene_seeds[i], "style": dataset.scene_styles[i],
             "split": split_of.get(i, "unseen"),
             "objects": {k: np.round(v.astype(np.float64), 4).tolist()
                         for k, v in dataset.objects[i].items()}}
            for i in range(dataset.num_scenes)
        ],
    }
    def write_npz(p):
        with open(p, "wb") as f:
            np.savez_compressed(f, labels=dataset.labels)

    _write_atomic(path / "scenes.npz", write_npz)
    _write_atomic(path / "tasks.json", lambda p: p.write_text(
        json.dumps({"format_version": FORMAT_VERSION, "tasks": records}, indent=1)))
    _write_atomic(path / "meta.json", lambda p: p.write_text(json.dumps(meta, indent=1)))
    return path


def build_dataset(path, seed: int = 0, num_train_scenes: int = 9, tasks_per_train_scene: int = 4,
                  num_unseen_scenes: int = 3, tasks_per_eval_scene: int = 10,
                  num_seen_eval_scenes: int | None = None, spec: SceneSpec = DEFAULT_SPEC,
                  config: TaskConfig = TaskConfig(), verbose: bool = False) -> Dataset:
    """`make_dataset(...)` then `save_dataset(..., path)`; returns the dataset."""
    dataset = make_dataset(seed, num_train_scenes, tasks_per_train_scene, num_unseen_scenes,
                           tasks_per_eval_scene, num_seen_eval_scenes, spec, config,
                           verbose=verbose)
    save_dataset(dataset, path)
    return dataset


# -- loading ------------------------------------------------------------------------------------


def _read_json(file: Path) -> dict:
    if not file.is_file():
        raise FileNotFoundError(f"dataset file {file} is missing")
    try:
        data = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{file}: not valid JSON ({e})") from e
    if not isinstance(data, dict):
        raise ValueError(f"{file}: expected a JSON object at the top level")
    version = data.get("format_version")
    if version != FORMAT_VERSION:
        raise ValueError(
            f"{file}: format_version {version!r}, this code reads version {FORMAT_VERSION}"
        )
    return data


_TASK_KEYS = ("scene", "start", "yaw", "target", "targets", "num_targets", "description",
              "geodesic", "euclidean", "split", "seen")


def _parse_task(file: Path, i: int, rec, n_scenes: int, max_targets: int) -> Task:
    def bad(msg):
        return ValueError(f"{file}: task {i}: {msg}")

    if not isinstance(rec, dict):
        raise bad("not a JSON object")
    missing = [k for k in _TASK_KEYS if k not in rec]
    if missing:
        raise bad(f"missing fields {missing}")
    try:
        start = np.asarray(rec["start"], np.float32)
        targets = np.asarray(rec["targets"], np.float32).reshape(-1, 3) if rec["targets"] else (
            np.zeros((0, 3), np.float32))
        scene, target, num = int(rec["scene"]), int(rec["target"]), int(rec["num_targets"])
        yaw, geo, euc = float(rec["yaw"]), float(rec["geodesic"]), float(rec["euclidean"])
    except (TypeError, ValueError) as e:
        raise bad(f"malformed field ({e})") from e
    if start.shape != (3,):
        raise bad(f"start must have 3 numbers, got shape {start.shape}")
    if not 0 <= scene < n_scenes:
        raise bad(f"scene {scene} outside [0, {n_scenes})")
    if target not in _TARGET_IDS:
        raise bad(f"target {target} is not a target class id")
    if num != len(targets) or not 1 <= num <= max_targets:
        raise bad(f"num_targets {num} inconsistent with {len(targets)} target positions "
                  f"(max {max_targets})")
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(targets)) and math.isfinite(geo)
            and math.isfinite(euc) and math.isfinite(yaw)):
        raise bad("non-finite number")
    if rec["split"] not in ("train", "eval"):
        raise bad(f"split {rec['split']!r} is not 'train' or 'eval'")
    return Task(scene=scene, start=start, yaw=yaw, target=target, targets=targets,
                description=str(rec["description"]), geodesic=geo, euclidean=euc,
                split=rec["split"], seen=bool(rec["seen"]))


def load_dataset(path) -> Dataset:
    """Read a dataset directory written by `save_dataset`.

    Raises FileNotFoundError for a missing directory or file, and ValueError (naming the file
    and the problem) for a wrong format version, unreadable / truncated npz, invalid JSON, a
    different class table, or shapes and indices that do not agree with each other.
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"dataset directory {path} does not exist")
    meta_file, tasks_file, npz_file = path / "meta.json", path / "tasks.json", path / "scenes.npz"
    meta = _read_json(meta_file)
    tasks_data = _read_json(tasks_file)
    if not npz_file.is_file():
        raise FileNotFoundError(f"dataset file {npz_file} is missing")
    try:
        spec = SceneSpec.from_dict(meta["spec"])
        config = TaskConfig.from_dict(meta["task_config"])
        n_scenes = int(meta["num_scenes"])
        scenes_meta = meta["scenes"]
        train_scenes = tuple(int(i) for i in meta["train_scenes"])
        eval_scenes = tuple(int(i) for i in meta["eval_scenes"])
        classes = meta["classes"]
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{meta_file}: missing or malformed field ({e!r})") from e
    if list(classes) != list(CLASSES):
        raise ValueError(f"{meta_file}: its class table differs from apex_jax.sim.scenes.CLASSES")
    if len(scenes_meta) != n_scenes:
        raise ValueError(f"{meta_file}: {len(scenes_meta)} scene entries but num_scenes "
                         f"{n_scenes}")
    try:
        with np.load(npz_file, allow_pickle=False) as z:
            if "labels" not in z.files:
                raise ValueError(f"{npz_file}: no 'labels' array (has {z.files})")
            labels = z["labels"]
    except ValueError as e:
        if str(npz_file) in str(e):
            raise
        raise ValueError(f"{npz_file}: corrupted or unreadable npz ({e})") from e
    except (OSError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise ValueError(f"{npz_file}: corrupted or unreadable npz ({e!r})") from e
    expected = (n_scenes, *spec.shape)
    if labels.dtype != np.uint8 or labels.shape != expected:
        raise ValueError(f"{npz_file}: labels are {labels.dtype}{list(labels.shape)}, meta.json "
                         f"says uint8{list(expected)}")
    if labels.max(initial=0) >= len(CLASSES):
        raise ValueError(f"{npz_file}: label {labels.max()} outside the class table")
    records = tasks_data.get("tasks")
    if not isinstance(records, list):
        raise ValueError(f"{tasks_file}: 'tasks' must be a list")
    tasks = [_parse_task(tasks_file, i, r, n_scenes, config.max_targets)
             for i, r in enumerate(records)]
    train = [t for t in tasks if t.split == "train"]
    evals = [t for t in tasks if t.split == "eval"]
    if any(t.scene not in train_scenes for t in train) or any(
            t.scene not in eval_scenes for t in evals):
        raise ValueError(f"{tasks_file}: a task's scene is not in its split's scene list "
                         f"in {meta_file}")
    try:
        objects = tuple(
            {k: np.asarray(v, np.float32).reshape(-1, 3) for k, v in s["objects"].items()}
            for s in scenes_meta)
        styles = tuple(str(s["style"]) for s in scenes_meta)
        seeds = tuple(int(s["seed"]) for s in scenes_meta)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{meta_file}: malformed scene entry ({e!r})") from e
    return Dataset(
        labels=labels, spec=spec,
        train_tasks=stack_tasks(train, config.max_targets),
        eval_tasks=stack_tasks(evals, config.max_targets),
        train_descriptions=tuple(t.description for t in train),
        eval_descriptions=tuple(t.description for t in evals),
        scene_styles=styles, scene_seeds=seeds, train_scenes=train_scenes,
        eval_scenes=eval_scenes, objects=objects, config=config, seed=int(meta.get("seed", 0)),
    )


# -- CLI ----------------------------------------------------------------------------------------


def _summary(ds: Dataset) -> str:
    lines = [f"{ds.num_scenes} scenes {list(ds.spec.shape)} at {ds.spec.voxel_size} m: "
             + ", ".join(f"{i}:{s}" for i, s in enumerate(ds.scene_styles))]
    for name, batch in (("train", ds.train_tasks), ("eval", ds.eval_tasks)):
        if batch.num_tasks == 0:
            lines.append(f"{name}: 0 tasks")
            continue
        names = sorted({CLASSES[t] for t in batch.target})
        lines.append(
            f"{name}: {batch.num_tasks} tasks ({int(batch.seen.sum())} seen), euclid "
            f"{batch.euclidean.min():.1f}-{batch.euclidean.max():.1f} m, geodesic "
            f"{batch.geodesic.min():.1f}-{batch.geodesic.max():.1f} m, targets: "
            + ", ".join(names))
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (`python -m apex_jax.sim.tasks -h`); returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m apex_jax.sim.tasks",
                                     description="Build or inspect an apex_jax dataset directory.")
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="generate scenes and tasks into DIR")
    b.add_argument("dir")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--num-train-scenes", type=int, default=9)
    b.add_argument("--tasks-per-train-scene", type=int, default=4)
    b.add_argument("--num-unseen-scenes", type=int, default=3)
    b.add_argument("--tasks-per-eval-scene", type=int, default=10)
    b.add_argument("--shape", type=int, nargs=3, default=list(SceneSpec().shape),
                   metavar=("X", "Y", "Z"), help="scene size in voxels")
    b.add_argument("--voxel-size", type=float, default=SceneSpec().voxel_size)
    b.add_argument("-q", "--quiet", action="store_true")
    i = sub.add_parser("info", help="summarise the dataset in DIR")
    i.add_argument("dir")
    args = parser.parse_args(argv)
    if args.command == "build":
        t0 = time.perf_counter()
        ds = build_dataset(args.dir, seed=args.seed, num_train_scenes=args.num_train_scenes,
                           tasks_per_train_scene=args.tasks_per_train_scene,
                           num_unseen_scenes=args.num_unseen_scenes,
                           tasks_per_eval_scene=args.tasks_per_eval_scene,
                           spec=SceneSpec(tuple(args.shape), args.voxel_size),
                           verbose=not args.quiet)
        print(_summary(ds))
        print(f"wrote {args.dir} in {time.perf_counter() - t0:.1f} s")
    else:
        try:
            ds = load_dataset(args.dir)
        except (FileNotFoundError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        print(_summary(ds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
