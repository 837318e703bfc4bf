"""Warp kernel for what a frame marks in the grid (`core.raycast.mark_frame`: exploration
visibility, obstacle hits, closest depth point per voxel), one thread per ray.

The pure-JAX walk runs every ray for the full step bound (it is vectorised across rays); here each
ray walks only as far as it goes and stores straight into the visibility mask (an idempotent
store, so races between rays are harmless). The same thread marks its depth point's voxel as hit
and lowers that voxel's closest depth with an atomic min, so a frame costs one pass over its
rays and no XLA scatter. Same clipping, same counted walk, same tie rule
(lowest axis first) as `raycast.walk_voxels`; the tests hold the two to the same visible sets.
Runs inside `jax.jit` on CPU and CUDA through `backends.jax_launcher` (on the CPU, environments
split over threads); batches under `jax.vmap` (Warp folds vmapped axes into the first launch
dimension).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import warp as wp

from apex_jax.core.backends import init_warp, jax_launcher
from apex_jax.core.geometry import GridSpec, segment_in_grid

__all__ = ["mark_frame", "mark_point", "visible_mask", "walk_segment"]

init_warp()


@wp.func
def _clip_axis(p: float, d: float, size: float, t_lo: float, t_hi: float) -> wp.vec2:
    """Intersect [t_lo, t_hi] with the parameters where p + t d lies in the slab [0, size]."""
    if d != 0.0:
        ta = (0.0 - p) / d
        tb = (size - p) / d
        return wp.vec2(wp.max(t_lo, wp.min(ta, tb)), wp.min(t_hi, wp.max(ta, tb)))
    if p < 0.0 or p > size:
        return wp.vec2(1.0, 0.0)
    return wp.vec2(t_lo, t_hi)


@wp.func
def _unit_step(delta: int) -> int:
    if delta > 0:
        return 1
    if delta < 0:
        return -1
    return 0


@wp.func
def _next_face(voxel: int, step: int, p: float, d: float) -> float:
    if step == 0:
        return float(wp.inf)
    face = float(voxel)
    if step > 0:
        face = face + 1.0
    return (face - p) / d


@wp.func
def mark_point(
    hit: wp.array2d(dtype=wp.uint8),
    closest: wp.array2d(dtype=wp.float32),
    env: int,
    point: int,
    depth: float,
    size: int,
):
    """Eq. 4 and eq. 8's closest point for one ray: mark its depth point's voxel `point` (flat;
    outside [0, size) marks nothing) as hit and lower the voxel's closest depth to `depth`."""
    if point >= 0 and point < size:
        hit[env, point] = wp.uint8(1)
        wp.atomic_min(closest, env, point, depth)


@wp.func
def walk_segment(
    visible: wp.array2d(dtype=wp.uint8),
    env: int,
    p0: wp.vec3,
    d: wp.vec3,
    nx: int,
    ny: int,
    nz: int,
    max_steps: int,
):
    """Eq. 1's V(r) for one segment p0 -> p0 + d (grid coordinates): clip it to the grid box and
    mark every voxel of its counted walk in row `env` of `visible` (`raycast.walk_voxels`' walk,
    at most max_steps voxels). A non-finite segment marks nothing."""
    for axis in range(3):
        if not wp.isfinite(p0[axis]) or not wp.isfinite(d[axis]):
            return
    t = wp.vec2(0.0, 1.0)
    t = _clip_axis(p0[0], d[0], float(nx), t[0], t[1])
    t = _clip_axis(p0[1], d[1], float(ny), t[0], t[1])
    t = _clip_axis(p0[2], d[2], float(nz), t[0], t[1])
    if t[0] > t[1]:
        return
    entry = p0 + t[0] * d
    exit = p0 + t[1] * d
    ix = wp.clamp(int(wp.floor(entry[0])), 0, nx - 1)
    iy = wp.clamp(int(wp.floor(entry[1])), 0, ny - 1)
    iz = wp.clamp(int(wp.floor(entry[2])), 0, nz - 1)
    jx = wp.clamp(int(wp.floor(exit[0])), 0, nx - 1)
    jy = wp.clamp(int(wp.floor(exit[1])), 0, ny - 1)
    jz = wp.clamp(int(wp.floor(exit[2])), 0, nz - 1)
    sx = _unit_step(jx - ix)
    sy = _unit_step(jy - iy)
    sz = _unit_step(jz - iz)
    lx = (jx - ix) * sx
    ly = (jy - iy) * sy
    lz = (jz - iz) * sz
    tx = _next_face(ix, sx, p0[0], d[0])
    ty = _next_face(iy, sy, p0[1], d[1])
    tz = _next_face(iz, sz, p0[2], d[2])
    for _ in range(max_steps):
        visible[env, (ix * ny + iy) * nz + iz] = wp.uint8(1)
        if lx + ly + lz == 0:
            return
        if lx > 0 and tx <= ty and tx <= tz:
            ix += sx
            lx -= 1
            tx = wp.where(lx == 0, float(wp.inf), tx + 1.0 / wp.abs(d[0]))
        elif ly > 0 and ty <= tz:
            iy += sy
            ly -= 1
            ty = wp.where(ly == 0, float(wp.inf), ty + 1.0 / wp.abs(d[1]))
        else:
            iz += sz
            lz -= 1
            tz = wp.where(lz == 0, float(wp.inf), tz + 1.0 / wp.abs(d[2]))


@wp.kernel
def _mark_frame(
    directions: wp.array2d(dtype=wp.vec3),
    origins: wp.array(dtype=wp.vec3),
    point_voxel: wp.array2d(dtype=wp.int32),
    point_depth: wp.array2d(dtype=wp.float32),
    visible: wp.array2d(dtype=wp.uint8),
    hit: wp.array2d(dtype=wp.uint8),
    closest: wp.array2d(dtype=wp.float32),
    nx: int,
    ny: int,
    nz: int,
    max_steps: int,
):
    env, ray = wp.tid()
    mark_point(hit, closest, env, point_voxel[env, ray], point_depth[env, ray], nx * ny * nz)
    walk_segment(visible, env, origins[env], directions[env, ray], nx, ny, nz, max_steps)


@functools.cache
def _kernel():
    return jax_launcher(
        _mark_frame,
        num_outputs=3,
        dims_from="point_depth",
        in_out_argnames=("visible", "hit", "closest"),
    )


def mark_frame(
    origin: jax.Array,
    ends: jax.Array,
    point_voxel: jax.Array,
    point_depth: jax.Array,
    grid: GridSpec,
    max_steps: int,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Warp version of `raycast.mark_frame` (same arguments, same result)."""
    start, directions = segment_in_grid(origin, ends, grid)
    size = grid.num_voxels
    visible, hit, closest = _kernel()(
        directions.reshape(1, -1, 3),
        start.reshape(1, 3),
        point_voxel.reshape(1, -1).astype(jnp.int32),
        point_depth.reshape(1, -1).astype(jnp.float32),
        jnp.zeros((1, size), jnp.uint8),
        jnp.zeros((1, size), jnp.uint8),
        jnp.full((1, size), jnp.inf, jnp.float32),
        *grid.shape,
        max_steps,
    )
    return visible[0] > 0, hit[0] > 0, closest[0]


def visible_mask(origin: jax.Array, ends: jax.Array, grid: GridSpec, max_steps: int) -> jax.Array:
    """Warp version of `raycast.visible_mask` (same arguments, same result): `mark_frame` with
    no depth points."""
    rays = ends.shape[:-1]
    none = jnp.full(rays, grid.num_voxels, jnp.int32)
    return mark_frame(origin, ends, none, jnp.zeros(rays), grid, max_steps)[0]
