"""Is an object instance in view? Pixel counts of one instance in rendered frames.

The task builder (`sim.tasks`) renders frames at the evaluation camera to check that a goal is
hidden at the start (no pixel of it in any of the start's headings) and that a certified route
ends where it is seen. A pixel shows the instance when the renderer's first hit voxel has the
instance's class and instance value (`render.render_batch` with the scene's instance grid).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from apex_jax.core.geometry import Camera, GridSpec, make_pose
from apex_jax.sim import render


@functools.partial(jax.jit, static_argnames=("camera", "grid", "params"))
def _view(labels, accel, instances, scene, positions, yaws, target, value, camera, grid, params):
    index = jnp.full(yaws.shape, scene, jnp.int32)
    _, label, instance = render.render_batch(
        labels, accel, index, make_pose(positions, yaws), camera, grid, params, instances
    )
    mine = (label == target) & (instance == value)  # [N, H, W]
    rows, cols = jnp.any(mine, axis=2), jnp.any(mine, axis=1)

    def extent(along):
        n = along.shape[1]
        first = jnp.argmax(along, axis=1)
        last = n - 1 - jnp.argmax(along[:, ::-1], axis=1)
        return jnp.where(jnp.any(along, axis=1), last - first + 1, 0)

    return jnp.sum(mine, axis=(1, 2), dtype=jnp.int32), extent(rows), extent(cols)


def instance_view(
    labels,
    accel,
    instances,
    scene: int,
    positions,
    yaws,
    target: int,
    value: int,
    camera: Camera,
    grid: GridSpec,
    params: render.RenderParams = render.RenderParams(),
):
    """(pixels, box height, box width), each i32[N]: how instance `value` of class `target`
    appears in N level frames (pitch 0): its pixel count and the rows and columns its pixel
    bounding box spans (0 where it is not in view).

    labels, instances: u8[S, *grid.shape] scene stack and its instance grids; accel: its
    `render.build_accel`; scene: stack index; positions f[N, 3] (scene frame, m) and yaws f[N]
    (rad) of the cameras; camera: the frame to render (e.g. the evaluation camera).
    """
    return _view(
        jnp.asarray(labels),
        jnp.asarray(accel),
        jnp.asarray(instances),
        jnp.int32(scene),
        jnp.asarray(positions, jnp.float32),
        jnp.asarray(yaws, jnp.float32),
        jnp.int32(target),
        jnp.uint8(value),
        camera=camera,
        grid=grid,
        params=params,
    )


def instance_pixels(
    labels,
    accel,
    instances,
    scene: int,
    positions,
    yaws,
    target: int,
    value: int,
    camera: Camera,
    grid: GridSpec,
    params: render.RenderParams = render.RenderParams(),
) -> jax.Array:
    """i32[N]: the pixel counts of `instance_view` (same arguments)."""
    return instance_view(
        labels, accel, instances, scene, positions, yaws, target, value, camera, grid, params
    )[0]


__all__ = ["instance_pixels", "instance_view"]
