"""Warp kernel for the scene renderer of `apex_jax.sim.render` (same march, one thread per ray).

The pure-JAX march runs every ray for the full iteration count (vectorised across rays); here each
ray stops as soon as it hits, leaves the scene box or passes max_depth. Everything else is the same
arithmetic in the same order: the ray set-up (`render.start_rays`) is computed once in JAX and
passed in (including 1 / d), and each iteration jumps out of the longest-held of the four empty
boxes that `render.build_accel` certifies around the current voxel, with the closed-form face
times T_a(c) = (c - p0_a) * (1 / d_a), lowest axis first on ties; the jump of a voxel next to a
surface (distance 1) is one exact DDA step. The iteration bound is the same
`RenderParams.max_iterations`, so unresolved rays agree too; the tests hold the two backends to
identical outputs.

Batching: the kernel's arrays have an environment axis first (launch dims = (envs, rays)); the
stack of scenes is one array [S, voxels] that every environment indexes, never copied per
environment.
`march` is a `jax.custom_batching.custom_vmap` function: under `jax.vmap` its rule folds the
vmapped axis into the environment axis (and a vmapped scene stack into the stack, offsetting the
indices), so vmapping a per-environment simulator copies no scene. Runs inside `jax.jit` on CPU
and CUDA through `backends.jax_launcher` (on the CPU, environments split over threads).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import warp as wp

from apex_jax.core.backends import init_warp, jax_launcher

__all__ = ["march", "march_ray", "scene_vmap"]

init_warp()


@wp.func
def _face_time(c: int, p: float, d: float, inv: float) -> float:
    """Parameter of the face at integer grid coordinate c of one axis (inf when not moving)."""
    if d == 0.0:
        return float(wp.inf)
    return (float(c) - p) * inv


@wp.func
def _crossed(c: int, p: float, d: float, inv: float, t_exit: float, wins_ties: int) -> int:
    tc = _face_time(c, p, d, inv)
    if tc < t_exit or (tc == t_exit and wins_ties != 0):
        return 1
    return 0


@wp.func
def _other_axis_voxel(
    v: int, h: int, p: float, d: float, inv: float, t_exit: float, wins_ties: int
) -> int:
    """Voxel along a non-exit axis after the event at t_exit, inside the box's extent
    [v - h + 1, v + h - 1] (render._other_axis_voxel)."""
    if d == 0.0:
        return v
    lo = v - h + 1
    hi = v + h - 1
    g = int(wp.clamp(wp.floor(p + t_exit * d), float(lo), float(hi)))
    if d > 0.0:
        if g > v and _crossed(g, p, d, inv, t_exit, wins_ties) == 0:
            return g - 1
        if g < hi and _crossed(g + 1, p, d, inv, t_exit, wins_ties) != 0:
            return g + 1
        return g
    if g < v and _crossed(g + 1, p, d, inv, t_exit, wins_ties) == 0:
        return g + 1
    if g > lo and _crossed(g, p, d, inv, t_exit, wins_ties) != 0:
        return g - 1
    return g


@wp.func
def _exit_face(v: int, h: int, d: float) -> int:
    """Integer coordinate of the face through which the ray leaves [v - h + 1, v + h - 1]."""
    if d > 0.0:
        return v + h
    return v - h + 1


@wp.func
def _box_times(v: wp.vec3i, h: wp.vec3i, p: wp.vec3, d: wp.vec3, inv: wp.vec3) -> wp.vec3:
    """Exit-face time per axis of the box of half-widths h around voxel v."""
    return wp.vec3(
        _face_time(_exit_face(v[0], h[0], d[0]), p[0], d[0], inv[0]),
        _face_time(_exit_face(v[1], h[1], d[1]), p[1], d[1], inv[1]),
        _face_time(_exit_face(v[2], h[2], d[2]), p[2], d[2], inv[2]),
    )


@wp.func
def _box_exit(times: wp.vec3) -> float:
    return wp.min(wp.min(times[0], times[1]), times[2])


@wp.func
def march_ray(
    labels: wp.array2d(dtype=wp.uint8),
    accel: wp.array2d(dtype=wp.uint8),
    scene: int,
    p: wp.vec3,
    d: wp.vec3,
    inv: wp.vec3,
    v: wp.vec3i,
    t: float,
    nx: int,
    ny: int,
    nz: int,
    max_depth: float,
    max_iterations: int,
    skip_empty: int,
):
    """March one ray (`render.march_jax`'s march) from voxel v at parameter t through scene
    `scene` of the stack (labels [S, X * Y * Z], accel [S, 4 * X * Y * Z]: a two-dimensional
    index, whose byte offset Warp computes in 64 bits, so a stack may exceed 2^31 bytes).
    Returns (depth, label, voxel, iterations): the planar depth and label of the hit (max_depth
    and 0 for no return), the hit voxel's flat index within its scene (-1 for no return) and
    the iterations used (-1: unresolved)."""
    its = int(0)  # noqa: UP018 (a mutable Warp variable, not a constant)
    for _ in range(max_iterations):
        inside = v[0] >= 0 and v[0] < nx and v[1] >= 0 and v[1] < ny and v[2] >= 0 and v[2] < nz
        if not inside or not t < max_depth:
            break
        row = 4 * ((v[0] * ny + v[1]) * nz + v[2])
        k0 = int(accel[scene, row])
        k1 = int(accel[scene, row + 1])
        k2 = int(accel[scene, row + 2])
        k3 = int(accel[scene, row + 3])
        if skip_empty == 0:
            k0 = wp.min(k0, 1)
            k1 = wp.min(k1, 1)
            k2 = wp.min(k2, 1)
            k3 = wp.min(k3, 1)
        if k0 == 0:
            break
        k1 = wp.max(k1, 1)
        k2 = wp.max(k2, 1)
        k3 = wp.max(k3, 1)
        # The cube and the three one-voxel-thick layer squares (render._BOXES); keep the box the
        # ray stays in longest, the first on ties.
        half = wp.vec3i(k0, k0, k0)
        times = _box_times(v, half, p, d, inv)
        best_exit = _box_exit(times)
        h = wp.vec3i(1, k1, k1)
        tb = _box_times(v, h, p, d, inv)
        if _box_exit(tb) > best_exit:
            half = h
            times = tb
            best_exit = _box_exit(tb)
        h = wp.vec3i(k2, 1, k2)
        tb = _box_times(v, h, p, d, inv)
        if _box_exit(tb) > best_exit:
            half = h
            times = tb
            best_exit = _box_exit(tb)
        h = wp.vec3i(k3, k3, 1)
        tb = _box_times(v, h, p, d, inv)
        if _box_exit(tb) > best_exit:
            half = h
            times = tb
            best_exit = _box_exit(tb)
        # The DDA event that leaves the box: the first face, lowest axis first on ties.
        t_exit = _box_exit(times)
        if times[0] <= times[1] and times[0] <= times[2]:
            v = wp.vec3i(
                _exit_face(v[0], half[0], d[0]) - int(d[0] < 0.0),
                _other_axis_voxel(v[1], half[1], p[1], d[1], inv[1], t_exit, 0),
                _other_axis_voxel(v[2], half[2], p[2], d[2], inv[2], t_exit, 0),
            )
        elif times[1] <= times[2]:
            v = wp.vec3i(
                _other_axis_voxel(v[0], half[0], p[0], d[0], inv[0], t_exit, 1),
                _exit_face(v[1], half[1], d[1]) - int(d[1] < 0.0),
                _other_axis_voxel(v[2], half[2], p[2], d[2], inv[2], t_exit, 0),
            )
        else:
            v = wp.vec3i(
                _other_axis_voxel(v[0], half[0], p[0], d[0], inv[0], t_exit, 1),
                _other_axis_voxel(v[1], half[1], p[1], d[1], inv[1], t_exit, 1),
                _exit_face(v[2], half[2], d[2]) - int(d[2] < 0.0),
            )
        t = wp.max(t, t_exit)
        its += 1
    inside = v[0] >= 0 and v[0] < nx and v[1] >= 0 and v[1] < ny and v[2] >= 0 and v[2] < nz
    lab = wp.uint8(0)
    flat = int(-1)  # noqa: UP018 (a mutable Warp variable, not a constant)
    if inside and t < max_depth:
        flat = (v[0] * ny + v[1]) * nz + v[2]
        lab = labels[scene, flat]
        if lab == wp.uint8(0):
            its = -1  # still in empty space: unresolved within max_iterations
    if lab != wp.uint8(0):
        return t, lab, flat, its
    return max_depth, lab, -1, its


@wp.kernel
def _march_kernel(
    labels: wp.array2d(dtype=wp.uint8),
    accel: wp.array2d(dtype=wp.uint8),
    scene_index: wp.array(dtype=wp.int32),
    origins: wp.array(dtype=wp.vec3),
    dirs: wp.array2d(dtype=wp.vec3),
    inverses: wp.array2d(dtype=wp.vec3),
    start_voxel: wp.array2d(dtype=wp.vec3i),
    start_t: wp.array2d(dtype=wp.float32),
    nx: int,
    ny: int,
    nz: int,
    max_depth: float,
    max_iterations: int,
    skip_empty: int,
    depth: wp.array2d(dtype=wp.float32),
    label: wp.array2d(dtype=wp.uint8),
    voxel: wp.array2d(dtype=wp.int32),
    iterations: wp.array2d(dtype=wp.int32),
):
    env, ray = wp.tid()
    hit_depth, hit_label, hit_voxel, its = march_ray(
        labels,
        accel,
        scene_index[env],
        origins[env],
        dirs[env, ray],
        inverses[env, ray],
        start_voxel[env, ray],
        start_t[env, ray],
        nx,
        ny,
        nz,
        max_depth,
        max_iterations,
        skip_empty,
    )
    depth[env, ray] = hit_depth
    label[env, ray] = hit_label
    voxel[env, ray] = hit_voxel
    iterations[env, ray] = its


@functools.cache
def _kernel():
    return jax_launcher(
        _march_kernel, num_outputs=4, dims_from="start_t", shared=("labels", "accel")
    )


def _launch(static, labels, accel, index, origin, direction, inverse, voxel, t):
    """The kernel on any leading environment shape L = index.shape (flattened to the env axis)."""
    (nx, ny, nz), max_depth, max_iterations, skip_empty = static
    lead = index.shape
    envs = math.prod(lead)
    rays = t.shape[-1]
    outs = _kernel()(
        labels.reshape(labels.shape[0], -1),
        accel.reshape(accel.shape[0], -1),
        index.reshape(envs).astype(jnp.int32),
        origin.reshape(envs, 3).astype(jnp.float32),
        direction.reshape(envs, rays, 3).astype(jnp.float32),
        inverse.reshape(envs, rays, 3).astype(jnp.float32),
        voxel.reshape(envs, rays, 3).astype(jnp.int32),
        t.reshape(envs, rays).astype(jnp.float32),
        nx,
        ny,
        nz,
        max_depth,
        max_iterations,
        skip_empty,
        dims=(envs, rays),
    )
    return tuple(x.reshape(*lead, rays) for x in outs)


def scene_vmap(launch):
    """`launch(labels, accel, index, *env_args)` as a `jax.custom_batching.custom_vmap` function
    that batches without copying scenes: `launch` must accept any leading environment shape
    L = index.shape (env_args shaped [*L, ...]) and return outputs shaped [*L, ...]. Under
    `jax.vmap` the vmapped axis is folded into L, and a vmapped scene stack [N, S, ...] into one
    stack of N * S scenes with the indices offset (only a stack that is not vmapped while the
    other is gets broadcast, i.e. copied)."""

    @jax.custom_batching.custom_vmap
    def batched_launch(labels, accel, index, *env_args):
        return launch(labels, accel, index, *env_args)

    @batched_launch.def_vmap
    def _rule(axis_size, in_batched, labels, accel, index, *env_args):
        labels_b, accel_b, *env_b = in_batched

        def batched(x, b):
            return x if b else jnp.broadcast_to(x, (axis_size, *x.shape))

        index, *env_args = (batched(x, b) for x, b in zip((index, *env_args), env_b, strict=True))
        if labels_b or accel_b:
            labels, accel = batched(labels, labels_b), batched(accel, accel_b)
            scenes = labels.shape[1]
            labels = labels.reshape(axis_size * scenes, *labels.shape[2:])
            accel = accel.reshape(axis_size * scenes, *accel.shape[2:])
            offset = jnp.arange(axis_size, dtype=jnp.int32) * scenes
            index = index + offset.reshape((axis_size,) + (1,) * (index.ndim - 1))
        outs = batched_launch(labels, accel, index, *env_args)
        return outs, (True,) * len(outs)

    return batched_launch


@functools.cache
def _march_fn(static):
    """The scene-vmapped march for one static configuration (grid shape, range, iterations,
    skip)."""
    return scene_vmap(functools.partial(_launch, static))


def march(scene_labels, scene_accel, scene_index, start, grid, max_depth, params):
    """Warp version of `render.march_jax(..., count=True)`: one camera's rays (start: a
    `render.RayStart`) in scene scene_index (i32[]) of the stack u8[S, *grid.shape].
    Returns depth f32[R], label u8[R], voxel i32[R] (flat index of the hit voxel within its scene,
    -1 for no return), iterations i32[R]; vmappable without copying scenes."""
    static = (tuple(grid.shape), float(max_depth), params.max_iterations, int(params.skip_empty))
    return _march_fn(static)(
        scene_labels,
        scene_accel,
        scene_index,
        start.origin,
        start.direction,
        start.inverse,
        start.voxel,
        start.t,
    )
