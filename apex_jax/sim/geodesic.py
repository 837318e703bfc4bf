"""Geodesic distances over a scene's free space (for SPL and for task sampling).

The scene is coarsened to cubic cells of `cell_size` metres (2 m by default); a cell is free iff
no occupied voxel lies inside it; cells above `ceiling` (the highest map-region top any start can
have) are not part of the search. Moves go to any of the 26 neighbours at their metric length
(cell_size x 1, sqrt 2 or sqrt 3), and only when every cell of the move's bounding box is free
(no cutting corners between obstacles). The goal set is every free cell whose centre lies within
`radius` (the success radius, 10 m) of the goal centre(s). The geodesic is |start - centre of the
start's cell| + the shortest path length from that cell to the goal set (inf if the start's cell
is not free or nothing is reachable). Every term is the length of a real segment, so by the
triangle inequality geodesic >= euclidean - radius. scipy's Dijkstra is used when scipy is
importable, an exact NumPy relaxation otherwise.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

__all__ = [
    "SUCCESS_RADIUS",
    "coarse_free_space",
    "distance_field",
    "geodesic_distance",
    "GeodesicOracle",
    "goal_cells",
]

SUCCESS_RADIUS = 10.0
"""APEX's success radius (m): within this distance of the goal instance."""

# The 13 "positive" neighbour offsets of the 26-neighbourhood: each undirected edge once.
_OFFSETS = tuple(o for o in itertools.product((-1, 0, 1), repeat=3) if o > (0, 0, 0))


def _cell_factor(voxel_size: float, cell_size: float) -> int:
    f = cell_size / voxel_size
    if f < 1.0 - 1e-9 or abs(f - round(f)) > 1e-6:
        raise ValueError(
            f"cell_size {cell_size} must be a whole multiple of voxel_size {voxel_size}"
        )
    return int(round(f))


def coarse_free_space(
    labels: np.ndarray, voxel_size: float, cell_size: float = 2.0, ceiling: float | None = None
) -> np.ndarray:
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
    # numpy's stub allows a scalar from any(axis=...); over 3 of 6 axes it is a 3-D array
    return ~occ.reshape(cx, f, cy, f, cz, f).any(axis=(1, 3, 5))  # pyright: ignore[reportReturnType]


def _edge_slices(shape, offset):
    """Slices (sa, sb) with b = a + offset for every pair inside the grid, and the slices of
    every cell in the move's bounding box (the sub-offsets)."""

    def sl(d, e, n):
        return slice(max(0, -d) + e, n - max(0, d) + e)

    sa = tuple(sl(d, 0, n) for d, n in zip(offset, shape, strict=True))
    sb = tuple(sl(d, d, n) for d, n in zip(offset, shape, strict=True))
    boxes = [
        tuple(sl(d, e, n) for d, e, n in zip(offset, sub, shape, strict=True))
        for sub in itertools.product(*[(0, d) if d else (0,) for d in offset])
    ]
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


def distance_field(
    free: np.ndarray, goal: np.ndarray, cell_size: float, method: str = "auto", graph=None
) -> np.ndarray:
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


def goal_cells(
    free: np.ndarray, targets: np.ndarray, cell_size: float, radius: float
) -> np.ndarray:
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
        goal[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] |= d2 <= radius * radius
    return goal & free


class GeodesicOracle:
    """Geodesic distances in one scene (see the module docstring), caching the coarse free
    space, the search graph and one distance field per goal key (e.g. target class)."""

    def __init__(
        self,
        labels: np.ndarray,
        voxel_size: float,
        cell_size: float = 2.0,
        ceiling: float | None = None,
        radius: float = SUCCESS_RADIUS,
        method: str = "auto",
    ):
        self.cell_size = float(cell_size)
        self.radius = float(radius)
        self.method = (
            "scipy"
            if method == "auto" and _have_scipy()
            else ("numpy" if method == "auto" else method)
        )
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


def geodesic_distance(
    labels: np.ndarray,
    voxel_size: float,
    start,
    targets,
    radius: float = SUCCESS_RADIUS,
    cell_size: float = 2.0,
    ceiling: float | None = None,
    method: str = "auto",
) -> float:
    """Geodesic metres from `start` (f[3], scene frame) to within `radius` of the nearest of
    `targets` (f[N, 3]) over the free space of a label grid (module docstring); inf if none is
    reachable. Always >= (Euclidean distance to the nearest target) - radius."""
    oracle = GeodesicOracle(labels, voxel_size, cell_size, ceiling, radius, method)
    return oracle.distance(start, np.asarray(targets, np.float64).reshape(-1, 3))
