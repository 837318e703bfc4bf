"""3D voxel traversal (Amanatides & Woo, "A fast voxel traversal algorithm", 1987).

This is the TraceRay of the paper's algorithm 2 done exactly: instead of sampling points along a
ray, it lists every voxel the segment passes through (eq. 1's V(r)). The loop runs over traversal
*steps* with all rays vectorised inside each step, for a fixed number of steps, so the cost is
rays x steps with no per-ray control flow.

Robustness: the segment is clipped to the grid box first, then the walk is counted rather than
open-ended. The number of steps along each axis is known from the start and end voxels, so the
walk always ends exactly in the end voxel — rounding can only change the order of near-tied
steps, never add, skip or repeat a voxel.

Tie rule: when a ray crosses two or three voxel faces at the same parameter (it passes exactly
through an edge or corner), it steps the lowest axis first (x, then y, then z). Consecutive voxels
therefore always share a face, and a corner pass lists one extra voxel touched at an edge or point.
"""

from __future__ import annotations

import functools
import importlib.util
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from apex_jax.core.geometry import GridSpec, grid_box_interval, ravel_voxel, segment_in_grid

__all__ = [
    "BACKENDS",
    "DEFAULT_BACKEND",
    "advance_walk",
    "mark_voxels",
    "mark_frame",
    "max_traversal_steps",
    "min_per_slot",
    "start_walk",
    "traverse",
    "visible_mask",
    "Walk",
    "walk_voxels",
]

BACKENDS = ("jax", "warp")
"""Kernel backends of every ray-casting function (maps, render): pure XLA, or NVIDIA Warp."""
DEFAULT_BACKEND = "warp" if importlib.util.find_spec("warp") else "jax"
"""The default of every backend choice: Warp where it is installed (it is a dependency; about
twice the env steps/s of XLA on the CPU and six times on an H100), else XLA."""


class Walk(NamedTuple):
    """Per-ray state of a counted walk; every field has the rays' shape, per axis a tuple of 3."""

    voxel: jax.Array  # i32: flat index of the current voxel (C order over the grid)
    stride: tuple[jax.Array, jax.Array, jax.Array]  # i32: flat-index change of one step
    left: tuple[jax.Array, jax.Array, jax.Array]  # i32: steps still to take along the axis
    t_next: tuple[jax.Array, jax.Array, jax.Array]  # f32: segment parameter of the next face
    t_delta: tuple[jax.Array, jax.Array, jax.Array]  # f32: parameter between faces
    hits_grid: jax.Array  # bool: the segment meets the grid box


def max_traversal_steps(grid: GridSpec, max_range: float) -> int:
    """Upper bound on the voxels one segment of length <= max_range (m) can list in `grid`.

    A segment of length L crosses at most floor(L |u_a| / s) + 1 faces along axis a, and
    sum |u_a| <= sqrt(3); it also crosses at most shape_a - 1 faces along axis a inside the grid.
    """
    by_length = 4 + math.floor(math.sqrt(3.0) * max_range / grid.voxel_size)
    by_grid = 1 + sum(n - 1 for n in grid.shape)
    return min(by_length, by_grid)


def start_walk(origins: jax.Array, ends: jax.Array, grid: GridSpec) -> Walk:
    """Clip segments origins -> ends (world coords f32[..., 3]) to the grid box and set up the
    counted walk; `advance_walk` then takes one step. Segments that miss have hits_grid False."""
    p0, d = segment_in_grid(origins, ends, grid)
    finite = jnp.all(jnp.isfinite(p0) & jnp.isfinite(d), axis=-1)
    p0 = jnp.where(finite[..., None], p0, 0.0)
    d = jnp.where(finite[..., None], d, 0.0)
    moving = d != 0
    safe_d = jnp.where(moving, d, 1.0)
    t_lo, t_hi = grid_box_interval(p0, d, grid)
    t_enter = jnp.maximum(t_lo, 0.0)
    t_exit = jnp.minimum(t_hi, 1.0)
    hits_grid = finite & (t_enter <= t_exit)

    last = jnp.asarray(grid.shape, jnp.int32) - 1
    first_voxel = jnp.clip(jnp.floor(p0 + t_enter[..., None] * d).astype(jnp.int32), 0, last)
    last_voxel = jnp.clip(jnp.floor(p0 + t_exit[..., None] * d).astype(jnp.int32), 0, last)
    step = jnp.sign(last_voxel - first_voxel)
    left = jnp.where(hits_grid[..., None], jnp.abs(last_voxel - first_voxel), 0)
    # Parameter at which the ray leaves the current voxel through the face it steps across.
    face = first_voxel.astype(jnp.float32) + (step > 0)
    t_next = jnp.where(left > 0, (face - p0) / safe_d, jnp.inf)
    t_delta = jnp.where(moving, 1.0 / jnp.abs(safe_d), jnp.inf)

    def axes(x):
        return x[..., 0], x[..., 1], x[..., 2]

    _, ny, nz = grid.shape
    stride = step * jnp.asarray([ny * nz, nz, 1], jnp.int32)
    flat = ravel_voxel(first_voxel, grid)
    return Walk(flat, axes(stride), axes(left), axes(t_next), axes(t_delta), hits_grid)


def advance_walk(walk: Walk) -> Walk:
    """One traversal step: cross the nearest face among the axes that still have steps left."""
    tx, ty, tz = walk.t_next
    lx, ly, lz = walk.left
    # Axes with nothing left carry t_next = inf, so they are never chosen while another remains.
    go_x = (lx > 0) & (tx <= ty) & (tx <= tz)
    go_y = (ly > 0) & ~go_x & (ty <= tz)
    go_z = (lz > 0) & ~go_x & ~go_y
    moves = (go_x, go_y, go_z)
    voxel = walk.voxel + sum(jnp.where(m, s, 0) for s, m in zip(walk.stride, moves, strict=True))
    left = tuple(n - m.astype(jnp.int32) for n, m in zip(walk.left, moves, strict=True))
    t_next = tuple(
        jnp.where(n == 0, jnp.inf, t + jnp.where(m, dt, 0.0))
        for t, dt, m, n in zip(walk.t_next, walk.t_delta, moves, left, strict=True)
    )
    return walk._replace(voxel=voxel, left=left, t_next=t_next)


def walk_voxels(origins: jax.Array, ends: jax.Array, grid: GridSpec, max_steps: int) -> jax.Array:
    """The traversal as flat voxel indices i32[max_steps, ...]; grid.num_voxels marks no voxel.

    Step-major so that callers can scatter every step of every ray at once. origins, ends: world
    coordinates f32[..., 3] (any leading shape: rays of many environments are one batch here).
    """
    walk = start_walk(origins, ends, grid)
    total = sum(walk.left)

    def body(walk, step_index):
        listed = walk.hits_grid & (step_index <= total)
        return advance_walk(walk), jnp.where(listed, walk.voxel, grid.num_voxels)

    # Not unrolled: every step reads the previous step's state several times, so fusing unrolled
    # steps duplicates work exponentially (XLA CPU compile time explodes).
    return jax.lax.scan(body, walk, jnp.arange(max_steps))[1]


def traverse(
    origins: jax.Array, ends: jax.Array, grid: GridSpec, max_steps: int
) -> tuple[jax.Array, jax.Array]:
    """Every voxel each segment origin -> end passes through, in order.

    origins, ends: f32[R, 3] world coordinates (m). Returns ijk i32[R, max_steps, 3] and valid
    bool[R, max_steps]. Each segment is clipped to the grid box; valid voxels form a prefix of each
    row, starting at the voxel of the clipped start (a segment starting outside enters correctly)
    and ending with the voxel of the clipped end (points on the grid's upper faces count into the
    last voxel). Consecutive voxels share a face; none repeats; ties follow the module's rule
    (lowest axis first). Longer paths are truncated to max_steps (see `max_traversal_steps`).
    Segments that are non-finite or miss the grid list nothing.
    """
    origins = jnp.asarray(origins, jnp.float32)
    ends = jnp.asarray(ends, jnp.float32)
    for name, x in (("origins", origins), ("ends", ends)):
        if x.ndim != 2 or x.shape[-1] != 3:
            raise ValueError(f"{name} must have shape [R, 3], got {x.shape}")
    if origins.shape != ends.shape:
        raise ValueError(f"origins {origins.shape} and ends {ends.shape} must have the same shape")
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    return _traverse_jit(origins, ends, grid, max_steps)


@functools.partial(jax.jit, static_argnums=(2, 3))
def _traverse_jit(origins, ends, grid, max_steps):
    flat = jnp.moveaxis(walk_voxels(origins, ends, grid, max_steps), 0, 1)
    valid = flat < grid.num_voxels
    ijk = jnp.stack(jnp.unravel_index(jnp.where(valid, flat, 0), grid.shape), axis=-1)
    return ijk.astype(jnp.int32), valid


def visible_mask(
    origin: jax.Array,
    ends: jax.Array,
    grid: GridSpec,
    max_steps: int,
    backend: str = DEFAULT_BACKEND,
) -> jax.Array:
    """Eq. 1's visible set: bool[num_voxels] (flat, C order), true for every voxel that some
    segment origin f32[3] -> ends[r] f32[..., 3] (world, m) passes through, as `traverse` lists.

    Segments with a non-finite end cast nothing. backend "jax" walks all rays step by step and
    scatters into the mask; "warp" runs `backends.warp_raycast` (one thread per ray, early exit).
    """
    if backend == "warp":
        from apex_jax.core.backends import warp_raycast

        return warp_raycast.visible_mask(origin, ends, grid, max_steps)
    if backend != "jax":
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    walk = start_walk(jnp.broadcast_to(origin, ends.shape), ends, grid)
    total = sum(walk.left)

    def body(carry, step_index):
        walk, seen = carry
        listed = walk.hits_grid & (step_index <= total)
        voxel = jnp.where(listed, walk.voxel, grid.num_voxels).ravel()
        return (advance_walk(walk), seen.at[voxel].set(True, mode="drop")), None

    # Marking inside the loop keeps memory at one mask instead of rays x steps indices.
    seen = jnp.zeros(grid.num_voxels, jnp.bool_)
    return jax.lax.scan(body, (walk, seen), jnp.arange(max_steps))[0][1]


def mark_frame(
    origin: jax.Array,
    ends: jax.Array,
    point_voxel: jax.Array,
    point_depth: jax.Array,
    grid: GridSpec,
    max_steps: int,
    backend: str = DEFAULT_BACKEND,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """What one frame marks in the grid, each flat (C order) f32 / bool[num_voxels]:
    (visible: `visible_mask` of the segments origin -> ends, hit: `mark_voxels` of point_voxel,
    closest: `min_per_slot` of point_depth over point_voxel).

    ends f32[..., 3] (world, m; a non-finite end casts nothing); point_voxel i32[...] (the flat
    voxel of each ray's depth point, num_voxels for none) and point_depth f32[...] (positive m)
    share the rays' leading shape. backend "warp" does all three in one pass over the rays
    (`backends.warp_raycast.mark_frame`), with no scatter left to XLA; "jax" composes the three
    functions.
    """
    if backend == "warp":
        from apex_jax.core.backends import warp_raycast

        return warp_raycast.mark_frame(origin, ends, point_voxel, point_depth, grid, max_steps)
    return (
        visible_mask(origin, ends, grid, max_steps, backend),
        mark_voxels(point_voxel, grid.num_voxels),
        min_per_slot(point_voxel, point_depth, grid.num_voxels),
    )


def min_per_slot(flat: jax.Array, values: jax.Array, size: int) -> jax.Array:
    """f32[size]: min of the positive `values` landing in each slot of `flat` (same shape;
    out-of-range slots are dropped), +inf where none does.

    Positive floats order like their int32 bit patterns, so this is an integer scatter-min,
    which every backend does natively (a float scatter-min can lower to a compare-and-swap loop).
    """
    bits = jax.lax.bitcast_convert_type(values.astype(jnp.float32), jnp.int32)
    empty = jax.lax.bitcast_convert_type(jnp.float32(jnp.inf), jnp.int32)
    best = jnp.full(size, empty, jnp.int32).at[flat.ravel()].min(bits.ravel(), mode="drop")
    return jax.lax.bitcast_convert_type(best, jnp.float32)


def mark_voxels(flat: jax.Array, size: int) -> jax.Array:
    """bool[size]: which flat indices occur in `flat` (any shape; out-of-range ones are dropped).

    An idempotent scatter (every write stores True), so duplicate indices cost no contention.
    """
    return jnp.zeros(size, jnp.bool_).at[flat.ravel()].set(True, mode="drop")
