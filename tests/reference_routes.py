"""Slow reference for `apex_jax.sim.oracle` (does not import apex_jax): breadth-first search over
APEX's action lattice with a dict frontier, and a swept collision check that samples the segment
and looks for solid voxels in a cube around each sample directly in the label grid (no
acceleration structure)."""

from __future__ import annotations

import math
from collections import deque

import numpy as np


def blocked(labels, voxel_size, point, radius):
    """A solid voxel within ceil(radius / voxel) voxels (Chebyshev) of the point's voxel; points
    outside the grid are free."""
    ijk = [math.floor(point[a] / voxel_size) for a in range(3)]
    if any(not 0 <= ijk[a] < labels.shape[a] for a in range(3)):
        return False
    reach = math.ceil(radius / voxel_size)
    lo = [max(0, ijk[a] - reach) for a in range(3)]
    hi = [min(labels.shape[a], ijk[a] + reach + 1) for a in range(3)]
    return bool(np.any(labels[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] != 0))


def move_clear(labels, voxel_size, a, b, samples, radius):
    """Every one of `samples` evenly spaced points of segment a -> b is free."""
    for n in range(samples):
        t = n / (samples - 1)
        point = [a[k] + t * (b[k] - a[k]) for k in range(3)]
        if blocked(labels, voxel_size, point, radius):
            return False
    return True


def bfs(labels, voxel_size, start, yaw, node_range, samples, radius):
    """{(i, j, k, h): fewest actions} over the lattice start + (10 i, 10 j, 5 k), headings
    yaw + h pi/2; node_range: ((i0, i1), (j0, j1), (k0, k1)) half-open offset ranges."""

    def position(i, j, k):
        return (start[0] + 10.0 * i, start[1] + 10.0 * j, start[2] + 5.0 * k)

    def inside(i, j, k):
        return all(lo <= v < hi for v, (lo, hi) in zip((i, j, k), node_range, strict=True))

    dist = {(0, 0, 0, 0): 0}
    queue = deque([(0, 0, 0, 0)])
    while queue:
        i, j, k, h = queue.popleft()
        here = position(i, j, k)
        angle = yaw + h * math.pi / 2
        di, dj = round(math.cos(angle)), round(math.sin(angle))
        nexts = [(i, j, k, (h + 1) % 4), (i, j, k, (h - 1) % 4), (i, j, k, (h + 2) % 4)]
        for target in ((i + di, j + dj, k), (i, j, k + 1), (i, j, k - 1)):
            if inside(*target) and move_clear(
                labels, voxel_size, here, position(*target), samples, radius
            ):
                nexts.append((*target, h))
        for state in nexts:
            if state not in dist:
                dist[state] = dist[(i, j, k, h)] + 1
                queue.append(state)
    return dist
