"""One frame of the simulator: the camera's render and what it marks in the maps' grid, from one
march of its rays.

`render_and_mark` returns the frame `render.render_indexed` returns and the `maps.FrameMarks`
that `maps.mark` finds in it; `maps.fold` then updates the maps. With both backends "warp" it is
one Warp kernel (`core.backends.warp_observe`: each thread marches its ray through the scene and,
from the depth it found, walks the map grid), so the frame's rays are set up and read once; any
other backend pair composes the render and `maps.mark`, the reference the tests hold the fused
kernel to.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from apex_jax.core import maps
from apex_jax.core.geometry import Camera, GridSpec, Pose, pose_is_finite
from apex_jax.core.raycast import max_traversal_steps
from apex_jax.sim import render

__all__ = ["render_and_mark"]


def render_and_mark(
    scene_labels: jax.Array,
    scene_accel: jax.Array,
    scene_instances: jax.Array | None,
    scene_index: jax.Array,
    pose: Pose,
    map_offset: jax.Array,
    camera: Camera,
    scene_grid: GridSpec,
    map_grid: GridSpec,
    render_params: render.RenderParams,
    map_params: maps.MapParams,
) -> tuple[tuple[jax.Array, ...], maps.FrameMarks]:
    """Render one environment's camera and mark its frame in the map grid (eq. 1 and 4).

    scene_labels, scene_accel, scene_instances (or None), scene_index, camera, scene_grid,
    render_params: as `render.render_indexed`, pose: the camera in the scene frame (m, rad).
    map_offset f32[3]: the scene position of the map frame's origin (the episode's start), so
    the camera is at pose.position - map_offset in map_grid's frame. Returns (depth f32[H, W],
    labels u8[H, W][, instances u8[H, W]]) and the frame's `maps.FrameMarks` on map_grid with
    map_params (clipping range). Traceable and vmappable (no scene is copied under vmap).
    """
    pose = Pose(*(jnp.asarray(x, jnp.float32) for x in pose))
    map_pose = Pose(pose.position - map_offset, pose.yaw, pose.pitch)
    if render_params.backend != "warp" or map_params.backend != "warp":
        frame = render.render_indexed(
            scene_labels,
            scene_accel,
            scene_index,
            pose,
            camera,
            scene_grid,
            render_params,
            scene_instances,
        )
        return frame, maps.mark(frame[0], map_pose, camera, map_grid, map_params)

    from apex_jax.core.backends import warp_observe

    index = jnp.clip(jnp.asarray(scene_index, jnp.int32), 0, scene_labels.shape[0] - 1)
    start = render.start_rays(pose, camera, scene_grid)
    pose_ok = pose_is_finite(map_pose)
    depth, label, voxel, point_voxel, visible, hit, closest = warp_observe.render_and_mark(
        scene_labels,
        scene_accel,
        index,
        start,
        scene_grid,
        camera.max_depth,
        render_params,
        jnp.where(pose_ok, map_pose.position, 0.0),
        pose_ok,
        map_grid,
        map_params.max_range,
        max_traversal_steps(map_grid, map_params.max_range),
    )
    frame = [depth, label]
    if scene_instances is not None:
        frame.append(render.hit_instances(scene_instances, index, voxel))
    image = (camera.height, camera.width)
    frame = tuple(x.reshape(image) for x in frame)
    return frame, maps.FrameMarks(visible, hit, closest, point_voxel.reshape(image))
