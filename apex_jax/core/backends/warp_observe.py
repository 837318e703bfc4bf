"""Warp kernel that renders a frame and marks it in the maps' grid in one pass over its rays
(`sim.observe.render_and_mark`): one thread per camera ray marches the scene to the first solid
voxel (`warp_render.march_ray`: depth, label, hit voxel) and, from that depth, walks the map
grid's segment and marks the depth point (`warp_raycast.walk_segment` / `mark_point`: eq. 1's
visible set, eq. 4's hits, eq. 8's closest depth per voxel). The separate kernels read each
ray's depth back from memory and set the ray up again; here it stays in registers.

The map half repeats `core.maps.mark`'s arithmetic in its order (the ray's world direction is
the render's grid direction times the scene's voxel size, exactly the same when it is 1 m), so
the tests hold the fused kernel to the render followed by `maps.mark`.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import warp as wp

from apex_jax.core.backends import init_warp, jax_launcher
from apex_jax.core.backends.warp_raycast import mark_point, walk_segment
from apex_jax.core.backends.warp_render import march_ray, scene_vmap

__all__ = ["render_and_mark"]

init_warp()


@wp.kernel
def _observe_kernel(
    labels: wp.array2d(dtype=wp.uint8),
    accel: wp.array2d(dtype=wp.uint8),
    scene_index: wp.array(dtype=wp.int32),
    origins: wp.array(dtype=wp.vec3),
    dirs: wp.array2d(dtype=wp.vec3),
    inverses: wp.array2d(dtype=wp.vec3),
    start_voxel: wp.array2d(dtype=wp.vec3i),
    start_t: wp.array2d(dtype=wp.float32),
    map_position: wp.array(dtype=wp.vec3),
    pose_ok: wp.array(dtype=wp.int32),
    nx: int,
    ny: int,
    nz: int,
    max_depth: float,
    max_iterations: int,
    skip_empty: int,
    scene_voxel: float,
    map_ox: float,
    map_oy: float,
    map_oz: float,
    map_voxel: float,
    mx: int,
    my: int,
    mz: int,
    max_range: float,
    max_steps: int,
    visible: wp.array2d(dtype=wp.uint8),
    hit: wp.array2d(dtype=wp.uint8),
    closest: wp.array2d(dtype=wp.float32),
    depth: wp.array2d(dtype=wp.float32),
    label: wp.array2d(dtype=wp.uint8),
    voxel: wp.array2d(dtype=wp.int32),
    point_voxel: wp.array2d(dtype=wp.int32),
):
    env, ray = wp.tid()
    d = dirs[env, ray]
    hit_depth, hit_label, hit_voxel, _its = march_ray(
        labels,
        accel,
        scene_index[env],
        origins[env],
        d,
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
    size = mx * my * mz
    point = size
    map_origin = wp.vec3(map_ox, map_oy, map_oz)
    if pose_ok[env] != 0:
        position = map_position[env]
        world_ray = d * scene_voxel
        is_hit = hit_depth > 0.0 and hit_depth < max_depth
        if is_hit:
            coords = (position + hit_depth * world_ray - map_origin) / map_voxel
            if wp.isfinite(coords[0]) and wp.isfinite(coords[1]) and wp.isfinite(coords[2]):
                i = int(wp.floor(coords[0]))
                j = int(wp.floor(coords[1]))
                k = int(wp.floor(coords[2]))
                if i >= 0 and i < mx and j >= 0 and j < my and k >= 0 and k < mz:
                    point = (i * my + j) * mz + k
            mark_point(hit, closest, env, point, hit_depth, size)
        if is_hit or hit_depth >= max_depth:
            reach = max_depth
            if is_hit:
                reach = hit_depth
            reach = wp.min(reach, max_range / wp.length(world_ray))
            end = position + reach * world_ray
            walk_segment(
                visible,
                env,
                (position - map_origin) / map_voxel,
                (end - position) / map_voxel,
                mx,
                my,
                mz,
                max_steps,
            )
    point_voxel[env, ray] = point


@functools.cache
def _kernel():
    return jax_launcher(
        _observe_kernel,
        num_outputs=7,
        dims_from="start_t",
        in_out_argnames=("visible", "hit", "closest"),
        shared=("labels", "accel"),
    )


def _launch(static, labels, accel, index, origin, direction, inverse, voxel, t, position, ok):
    """The kernel on any leading environment shape L = index.shape (flattened to the env axis)."""
    scene_shape, max_depth, max_iterations, skip_empty, scene_voxel, map_grid, map_range, steps = (
        static
    )
    lead = index.shape
    envs = math.prod(lead)
    rays = t.shape[-1]
    size = math.prod(map_grid.shape)
    outs = _kernel()(
        labels.reshape(labels.shape[0], -1),
        accel.reshape(accel.shape[0], -1),
        index.reshape(envs).astype(jnp.int32),
        origin.reshape(envs, 3).astype(jnp.float32),
        direction.reshape(envs, rays, 3).astype(jnp.float32),
        inverse.reshape(envs, rays, 3).astype(jnp.float32),
        voxel.reshape(envs, rays, 3).astype(jnp.int32),
        t.reshape(envs, rays).astype(jnp.float32),
        position.reshape(envs, 3).astype(jnp.float32),
        ok.reshape(envs).astype(jnp.int32),
        *scene_shape,
        max_depth,
        max_iterations,
        skip_empty,
        scene_voxel,
        *(float(x) for x in map_grid.origin),
        float(map_grid.voxel_size),
        *map_grid.shape,
        map_range,
        steps,
        jnp.zeros((envs, size), jnp.uint8),
        jnp.zeros((envs, size), jnp.uint8),
        jnp.full((envs, size), jnp.inf, jnp.float32),
        dims=(envs, rays),
    )
    visible, hit, closest, depth, label, hit_voxel, point = outs
    per_ray = tuple(x.reshape(*lead, rays) for x in (depth, label, hit_voxel, point))
    per_voxel = tuple(x.reshape(*lead, size) for x in (visible > 0, hit > 0, closest))
    return per_ray + per_voxel


@functools.cache
def _observe_fn(static):
    return scene_vmap(functools.partial(_launch, static))


def render_and_mark(
    scene_labels: jax.Array,
    scene_accel: jax.Array,
    scene_index: jax.Array,
    start,
    scene_grid,
    max_depth: float,
    render_params,
    map_position: jax.Array,
    pose_ok: jax.Array,
    map_grid,
    max_range: float,
    max_steps: int,
) -> tuple[jax.Array, ...]:
    """One camera's rays (start: a `render.RayStart` on scene_grid) marched in scene
    scene_index (i32[]) of the stack u8[S, *scene_grid.shape], and marked in map_grid from the
    camera at map_position f32[3] (map frame, m; pose_ok bool[]: False marks nothing).
    Returns depth f32[R], label u8[R], voxel i32[R] (hit voxel within its scene, -1 for none),
    point_voxel i32[R], visible bool[V], hit bool[V], closest f32[V] (`maps.FrameMarks`, flat);
    vmappable without copying scenes."""
    static = (
        tuple(scene_grid.shape),
        float(max_depth),
        render_params.max_iterations,
        int(render_params.skip_empty),
        float(scene_grid.voxel_size),
        map_grid,
        float(max_range),
        int(max_steps),
    )
    return _observe_fn(static)(
        scene_labels,
        scene_accel,
        scene_index,
        start.origin,
        start.direction,
        start.inverse,
        start.voxel,
        start.t,
        map_position,
        pose_ok,
    )
