"""Scene renderer of the batched simulator: planar depth and label images from a label grid.

A scene is a label grid `labels u8[X, Y, Z]` (class id per voxel, 0 = air, anything else solid)
on a `GridSpec` (scene frame = world frame: x east, y north, z up). Per pixel, the ray of
`geometry.pixel_rays` rotated by the pose is marched through the grid and the renderer returns
the **planar** depth (along the optical axis, as AirSim's DepthPlanar) of the point where the ray
enters the first solid voxel, and that voxel's label (docs/architecture.md, "Simulator").

Conventions of the output:
- no return (nothing solid within `camera.max_depth`, or the ray leaves the scene box): depth is
  exactly `camera.max_depth`, label 0 (`geometry.valid_depth` calls it `no_return`);
- a camera inside a solid voxel: depth 0 (an invalid pixel for the maps) and that voxel's label;
- a non-finite pose: every pixel is a no return (depth max_depth, label 0), never NaN;
- a camera outside the scene box sees the scene from outside (rays enter through the box).

Parametrisation: rays are p(t) = p0 + t d in continuous grid coordinates, with d the world ray
of `pixel_rays` (forward component 1) divided by the voxel size, so the parameter t *is* the
planar depth in metres.

The march (one DDA concept, `raycast`'s tie rule). The state of a ray is its current voxel and the
parameter t at which it entered it. Face crossing times are always computed in closed form,
T_a(c) = (c - p0_a) * (1 / d_a) for the face at integer grid coordinate c of axis a; the exact DDA
(Amanatides-Woo) visits voxels in the order of these times, lowest axis first on ties (as
`raycast.advance_walk`). Empty-space skipping uses `accel = build_accel(labels)`: per voxel, four
capped Chebyshev distances to the nearest solid voxel, which certify four empty boxes around it
(the cube of (2k - 1)^3 voxels, and one-voxel-thick squares in its x, y and z layers, for rays
grazing facades, roofs and the ground). Each iteration takes the box the ray stays in longest
and jumps to the first event at which the exact DDA would leave that box: the exit face and axis
come from the box's faces; the other axes' voxels are the number of faces the DDA crosses before
that event, found from a floored guess corrected with the same closed-form face times. With
k = 1 (a voxel next to a surface) the box is the voxel and the jump *is* one DDA step. Every jump
lands on a state of the exact DDA, so the skipping march equals the plain march bit for bit
(`RenderParams(skip_empty=False)` uses k = min(k, 1)), whatever the rounding.

Cost: rays x `max_iterations` iterations per frame (64 x 64 x 48 = 196,608 per camera by
default), each one 4-byte gather (the label is gathered once after the loop), no per-ray control
flow (`lax.fori_loop` with a fixed count, all rays of all environments vectorised; the voxel is
carried packed in one int32 next to t, 8 bytes of state per ray). A ray that is still in empty
space after `max_iterations` iterations (it needed more) is reported as a no return;
`render_counted` marks it (-1) and RenderParams documents how the default was chosen.

Backends: "jax" (this module) and "warp" (`backends.warp_render`: one thread per ray, early exit,
the same march), identical outputs. `render_indexed` renders one environment that indexes a stack
of scenes; it is vmappable (`render_batch`) without copying scenes for either backend.
"""

from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core.checks import as_array, check_array, check_pose
from apex_jax.core.geometry import (
    Camera,
    GridSpec,
    Pose,
    body_to_world_rotation,
    grid_box_interval,
    pixel_rays,
    pose_is_finite,
    world_to_grid,
)
from apex_jax.core.raycast import BACKENDS, DEFAULT_BACKEND

__all__ = [
    "ACCEL_CHANNELS",
    "DEFAULT_MAX_ITERATIONS",
    "build_accel",
    "hit_instances",
    "march_jax",
    "RayStart",
    "render",
    "render_batch",
    "render_counted",
    "render_indexed",
    "RenderParams",
    "start_rays",
]

# Chosen by measurement (RenderParams' docstring): no ray of the measured scenes needed more.
DEFAULT_MAX_ITERATIONS = 48


@dataclasses.dataclass(frozen=True)
class RenderParams:
    """Static configuration of the renderer (hashable: pass as a static argument).

    max_iterations: fixed iteration count of the march (each iteration is one empty-space jump or
        one exact DDA face crossing near surfaces). Rays that need more are reported as no return
        (`render_counted` marks them -1). Default 48, measured with 64 x 64 cameras, 100 m range,
        1 m voxels on 256 x 256 x 64 scenes (`sim.scenes.generate_scene`, 4 styles x 2 seeds, and
        7 `tests/reference_render.city_scene`s; 1400 frames, 5.7 M rays; altitudes 1.5-50 m over
        the ground, pitch 0, -15, ..., -90 deg and random in [-90, +20] deg): rays needing more
        than N iterations were 7e-2 (N = 8), 3e-3 (16), 7e-5 (24), 4e-6 (32), 6e-7 (40) and none
        at 48 (maximum 46; mean 3.9, 99.9% <= 20). The plain DDA needs up to ~275 steps (mean
        ~60). With skip_empty=False use at least `sum(n - 1 for n in grid.shape) + 1`.
    skip_empty: use the acceleration structure (Chebyshev jumps). False: plain DDA (one voxel per
        iteration; the accel array still selects solid voxels), for tests and comparisons.
    backend: "jax" (vectorised fixed-count loop) or "warp" (`backends.warp_render`, one thread per
        ray with early exit; same outputs).
    """

    max_iterations: int = DEFAULT_MAX_ITERATIONS
    skip_empty: bool = True
    backend: str = DEFAULT_BACKEND

    def __post_init__(self):
        if not isinstance(self.max_iterations, int) or self.max_iterations < 0:
            raise ValueError(f"max_iterations must be an int >= 0, got {self.max_iterations!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")


ACCEL_CHANNELS = 4
# Half-widths (x, y, z) of the empty box that each accel channel certifies, by channel; "1" is the
# voxel itself along that axis. Channel 0: the cube; channels 1-3: the voxel's layer across x, y, z.
_BOXES = ((0, 0, 0), (None, 1, 1), (2, None, 2), (3, 3, None))


def build_accel(labels, max_distance: int = 255) -> np.ndarray:
    """Acceleration structure of a scene: u8[*labels.shape, 4], per voxel four capped
    Chebyshev (chessboard) distances in voxels to the nearest solid voxel (0 = solid):

    channel 0: in 3D. k certifies the empty cube of (2k - 1)^3 voxels centred on the voxel;
    channels 1, 2, 3: within the voxel's own layer across x, y, z (the plane x, y or z = const).
        k certifies the empty square of (2k - 1)^2 voxels in that layer, one voxel thick: the
        boxes that let rays grazing the ground, roofs or facades jump far.

    labels: u8[X, Y, Z] or a stack u8[S, X, Y, Z] (each scene on its own). Voxels outside the
    grid count as empty (a ray that leaves the box has no return anyway). Offline, on the host
    (NumPy + scipy.ndimage, a dependency of jax); returns a NumPy array. Any smaller positive
    value is also correct (only slower), so capping is always safe; max_distance=1 gives the
    plain DDA. Size: 4 bytes a voxel (16 MiB for 256 x 256 x 64). About 1 s a 320 x 320 x 64
    scene on one core; a stack's scenes are built in a thread per core (scipy's distance
    transform runs without the GIL: `benchmarks/accel_bench.py`).
    """
    from scipy import ndimage

    labels = np.asarray(labels)
    if labels.ndim not in (3, 4):
        raise ValueError(f"labels must have shape [X, Y, Z] or [S, X, Y, Z], got {labels.shape}")
    if not 1 <= max_distance <= 255:
        raise ValueError(f"max_distance must be in [1, 255], got {max_distance}")
    if labels.ndim == 4:
        # Each thread writes its scene into the stack (no second copy of a stack of GBs).
        out = np.empty((*labels.shape, ACCEL_CHANNELS), np.uint8)

        def one(i: int) -> None:
            out[i] = build_accel(labels[i], max_distance)

        with ThreadPoolExecutor(max_workers=os.cpu_count()) as pool:
            list(pool.map(one, range(labels.shape[0])))
        return out
    empty = labels == 0
    out = np.zeros((*labels.shape, ACCEL_CHANNELS), np.uint8)
    for channel in range(ACCEL_CHANNELS):
        footprint = np.ones((3, 3, 3), bool)
        if channel > 0:  # neighbours within the layer across axis channel - 1 only
            footprint = np.zeros((3, 3, 3), bool)
            index: list[slice | int] = [slice(None)] * 3
            index[channel - 1] = 1
            footprint[tuple(index)] = True
        # Distance from every empty voxel to the nearest solid one (the border is not solid);
        # -1 where the (layer's) component holds no solid voxel at all.
        # (scipy is unannotated: pyright types metric by its default, a str, and the result
        # by every return form)
        dist = ndimage.distance_transform_cdt(
            empty,
            metric=footprint,  # pyright: ignore[reportArgumentType]
        ).astype(np.int64)  # pyright: ignore[reportAttributeAccessIssue, reportOptionalMemberAccess]
        dist = np.where(dist < 0, max_distance, np.minimum(dist, max_distance))
        out[..., channel] = np.where(empty, dist, 0)
    return out


# ----------------------------------------------------------------------------------------------
# Ray set-up (shared by both backends)


class RayStart(NamedTuple):
    """Rays of one camera in grid coordinates and their marching start state (rays flattened)."""

    origin: jax.Array  # f32[3]: p0, the camera in continuous grid coordinates
    direction: jax.Array  # f32[R, 3]: d, grid units per metre of planar depth
    inverse: jax.Array  # f32[R, 3]: 1 / d where d != 0, else 0 (face times multiply by it)
    voxel: jax.Array  # i32[R, 3]: first voxel (floor(p0) inside the box, entry voxel otherwise)
    t: jax.Array  # f32[R]: its entry parameter (0 inside; +inf: the ray never meets the box)


def start_rays(
    pose: Pose, camera: Camera, grid: GridSpec, pixels: jax.Array | None = None
) -> RayStart:
    """Set up the march of every pixel ray of one camera (R = H * W rays, row-major), or of the
    pixels i32[R] only (flat indices row * W + column): each ray's set-up is the same
    per-ray arithmetic either way, so a subset's rays are the full frame's at those pixels."""
    finite = pose_is_finite(pose)
    safe_pose = Pose(
        jnp.where(finite, pose.position, 0.0),
        jnp.where(finite, pose.yaw, 0.0),
        jnp.where(finite, pose.pitch, 0.0),
    )
    rays = pixel_rays(camera).reshape(-1, 3)
    if pixels is not None:
        rays = rays[jnp.clip(pixels, 0, rays.shape[0] - 1)]
    direction = (rays @ body_to_world_rotation(safe_pose).T) / grid.voxel_size
    p0 = world_to_grid(safe_pose.position, grid)
    size = jnp.asarray(grid.shape, jnp.float32)

    inside = jnp.all((p0 >= 0) & (p0 < size))
    # A camera outside the box: slab-clip each ray to the box (as raycast.start_walk does).
    t_lo, t_exit = grid_box_interval(p0, direction, grid)
    t_enter = jnp.maximum(t_lo, 0.0)
    last = jnp.asarray(grid.shape, jnp.int32) - 1
    entry_voxel = jnp.clip(jnp.floor(p0 + t_enter[:, None] * direction).astype(jnp.int32), 0, last)
    voxel = jnp.where(inside, jnp.floor(p0).astype(jnp.int32), entry_voxel)
    t = jnp.where(inside, 0.0, jnp.where(t_enter < t_exit, t_enter, jnp.inf))
    t = jnp.where(finite, t, jnp.inf).astype(jnp.float32)
    moving = direction != 0
    inverse = jnp.where(moving, 1.0 / jnp.where(moving, direction, 1.0), 0.0)
    return RayStart(p0, direction, inverse, voxel, t)


# ----------------------------------------------------------------------------------------------
# The march (pure JAX)


def _face_time(c, p, inv, moving):
    """Closed-form parameter of the face at integer grid coordinate c (i32) along one axis:
    (c - p) * (1 / d), monotone in c (so the DDA's order is the order of these times)."""
    return jnp.where(moving, (c.astype(jnp.float32) - p) * inv, jnp.inf)


def _other_axis_voxel(v, h, p, d, inv, moving, positive, t_exit, wins_ties):
    """Voxel along a non-exit axis after the DDA event at t_exit: the faces it crosses before
    that event (face time < t_exit, or == t_exit when this axis is lower than the exit axis),
    within the box's extent [v - h + 1, v + h - 1] (half-width h). A floored guess, corrected by
    one either way."""
    lo, hi = v - h + 1, v + h - 1
    guess = jnp.clip(jnp.floor(p + t_exit * d), lo.astype(jnp.float32), hi.astype(jnp.float32))
    g = guess.astype(jnp.int32)

    def crossed(c):
        tc = _face_time(c, p, inv, moving)
        return (tc < t_exit) | ((tc == t_exit) & wins_ties)

    # Moving up, voxel g is entered through face g; moving down, through face g + 1.
    entry_face = jnp.where(positive, g, g + 1)
    next_face = jnp.where(positive, g + 1, g)
    back = jnp.where(positive, g > v, g < v) & ~crossed(entry_face)
    ahead = jnp.where(positive, g < hi, g > lo) & crossed(next_face)
    sign = jnp.where(positive, 1, -1)
    g = jnp.where(back, g - sign, jnp.where(ahead, g + sign, g))
    return jnp.where(moving, g, v)


def march_jax(
    scene_labels: jax.Array,
    scene_accel: jax.Array,
    scene_index: jax.Array,
    start: RayStart,
    grid: GridSpec,
    max_depth: float,
    params: RenderParams,
    count: bool = False,
):
    """March one camera's rays through scene `scene_index` of a stack (u8[S, X, Y, Z] each).

    Returns depth f32[R], label u8[R], voxel i32[R] (flat index of the hit voxel within its
    scene, -1 for no return: per-voxel attributes such as instance ids are gathered with it) and,
    if count, iterations i32[R] (the jumps / DDA steps the ray took; -1: still unresolved after
    params.max_iterations). Vmappable over scene_index and start without copying the stack (the
    gathers index the stack by (scene, voxel within it): a stack may exceed 2^31 bytes).
    """
    nx, ny, nz = grid.shape
    stack_labels = scene_labels.reshape(scene_labels.shape[0], -1)
    stack_accel = scene_accel.reshape(scene_accel.shape[0], -1, ACCEL_CHANNELS)
    scene = scene_index.astype(jnp.int32)
    p = tuple(start.origin[a] for a in range(3))
    d = tuple(start.direction[:, a] for a in range(3))
    inv = tuple(start.inverse[:, a] for a in range(3))
    moving = tuple(x != 0 for x in d)
    positive = tuple(x > 0 for x in d)
    max_depth = jnp.float32(max_depth)

    # The carried voxel is packed into one int32 (fewer loop outputs for XLA to fuse): each
    # coordinate clamped to [-1, n] (outside the grid is outside) with its own bit field.
    bits = tuple(max(1, int(n + 1).bit_length()) for n in grid.shape)
    shifts = (0, bits[0], bits[0] + bits[1])
    if sum(bits) > 31:
        raise ValueError(f"grid.shape {grid.shape} is too large to pack voxel coordinates")

    def pack(v):
        packed = (jnp.clip(v[0], -1, grid.shape[0]) + 1) << shifts[0]
        for a in (1, 2):
            packed = packed + ((jnp.clip(v[a], -1, grid.shape[a]) + 1) << shifts[a])
        return packed.astype(jnp.int32)

    def unpack(packed):
        return tuple(((packed >> shifts[a]) & ((1 << bits[a]) - 1)) - 1 for a in range(3))

    def locate(v, t):
        inside = (v[0] >= 0) & (v[0] < nx) & (v[1] >= 0) & (v[1] < ny) & (v[2] >= 0) & (v[2] < nz)
        flat = (jnp.clip(v[0], 0, nx - 1) * ny + jnp.clip(v[1], 0, ny - 1)) * nz + jnp.clip(
            v[2], 0, nz - 1
        )
        return inside & (t < max_depth), flat

    def body(_, carry):
        packed, t, its = carry
        v = unpack(packed)
        open_, flat = locate(v, t)
        k = stack_accel[scene, flat].astype(jnp.int32)  # [R, 4]: one 4-byte row per ray
        if not params.skip_empty:
            k = jnp.minimum(k, 1)
        move = open_ & (k[:, 0] > 0)
        k = jnp.maximum(k, 1)
        ks = tuple(k[:, c] for c in range(ACCEL_CHANNELS))
        one = jnp.ones_like(ks[0])

        # Face times of each box's exit face per axis (shared where boxes share a half-width).
        times = {}

        def face_time(a, channel):
            if (a, channel) not in times:
                h = one if channel is None else ks[channel]
                face = jnp.where(positive[a], v[a] + h, v[a] - h + 1)
                times[a, channel] = (h, _face_time(face, p[a], inv[a], moving[a]))
            return times[a, channel]

        boxes = [[face_time(a, box[a]) for a in range(3)] for box in _BOXES]
        exits = [jnp.minimum(jnp.minimum(b[0][1], b[1][1]), b[2][1]) for b in boxes]
        # The box the ray stays in longest (the first on ties): its half-widths and face times.
        best, best_exit = jnp.zeros_like(ks[0]), exits[0]
        for i in range(1, len(boxes)):
            better = exits[i] > best_exit
            best, best_exit = jnp.where(better, i, best), jnp.where(better, exits[i], best_exit)
        half, tf = [], []
        for a in range(3):
            h, tt = boxes[0][a]
            for i in range(1, len(boxes)):
                h = jnp.where(best == i, boxes[i][a][0], h)
                tt = jnp.where(best == i, boxes[i][a][1], tt)
            half.append(h)
            tf.append(tt)
        # The DDA event that leaves the box: the first face (lowest axis first on ties).
        tx, ty, tz = tf
        go = [(tx <= ty) & (tx <= tz)]
        go.append(~go[0] & (ty <= tz))
        go.append(~go[0] & ~go[1])
        t_exit = jnp.minimum(jnp.minimum(tx, ty), tz)
        wins_ties = (~go[0], go[2], jnp.zeros_like(go[0]))  # axis lower than the exit axis
        new_v = tuple(
            jnp.where(
                go[a],
                jnp.where(positive[a], v[a] + half[a], v[a] - half[a]),
                _other_axis_voxel(
                    v[a],
                    half[a],
                    p[a],
                    d[a],
                    inv[a],
                    moving[a],
                    positive[a],
                    t_exit,
                    wins_ties[a],
                ),
            )
            for a in range(3)
        )
        packed = jnp.where(move, pack(new_v), packed)
        t = jnp.where(move, jnp.maximum(t, t_exit), t)
        if count:
            its = its + move.astype(jnp.int32)
        return packed, t, its

    packed0 = pack(tuple(start.voxel[:, a] for a in range(3)))
    its0 = jnp.zeros(start.t.shape, jnp.int32) if count else jnp.zeros((), jnp.int32)
    # Not unrolled (see raycast.walk_voxels: unrolled steps blow up XLA CPU compile time).
    packed, t, its = jax.lax.fori_loop(0, params.max_iterations, body, (packed0, start.t, its0))
    open_, flat = locate(unpack(packed), t)
    label = stack_labels[scene, flat]
    hit = open_ & (label != 0)
    depth = jnp.where(hit, t, max_depth)
    label = jnp.where(hit, label, jnp.uint8(0)).astype(jnp.uint8)
    voxel = jnp.where(hit, flat, -1).astype(jnp.int32)
    if not count:
        return depth, label, voxel
    return depth, label, voxel, jnp.where(open_ & ~hit, -1, its)


# ----------------------------------------------------------------------------------------------
# Public functions


def hit_instances(scene_instances: jax.Array, scene_index: jax.Array, voxel: jax.Array):
    """u8[R]: the instance id of each ray's hit voxel (`march_jax`'s voxel i32[R], -1 for no
    return, which gets 0) in scene scene_index (i32[]) of the stack u8[S, X, Y, Z]."""
    flat = scene_instances.reshape(scene_instances.shape[0], -1)
    instance = flat[scene_index, jnp.maximum(voxel, 0)]
    return jnp.where(voxel >= 0, instance, jnp.uint8(0)).astype(jnp.uint8)


def _render_indexed_impl(
    scene_labels,
    scene_accel,
    scene_instances,
    scene_index,
    pose,
    camera,
    grid,
    params,
    count,
    pixels=None,
):
    start = start_rays(pose, camera, grid, pixels)
    if params.backend == "warp":
        from apex_jax.core.backends import warp_render

        depth, label, voxel, its = warp_render.march(
            scene_labels, scene_accel, scene_index, start, grid, camera.max_depth, params
        )
    else:
        depth, label, voxel, *its = march_jax(
            scene_labels, scene_accel, scene_index, start, grid, camera.max_depth, params, count
        )
        its = its[0] if count else None
    out = [depth, label]
    if scene_instances is not None:
        out.append(hit_instances(scene_instances, scene_index, voxel))
    if count:
        out.append(its)
    if pixels is not None:
        return tuple(out)
    return tuple(x.reshape(camera.height, camera.width) for x in out)


_STATIC = ("camera", "grid", "params", "count")
_render_indexed_jit = jax.jit(_render_indexed_impl, static_argnames=_STATIC)


def _render_batch_impl(
    scene_labels,
    scene_accel,
    scene_instances,
    scene_index,
    poses,
    camera,
    grid,
    params,
    count,
    pixels=None,
):
    def one(index, pose, frame_pixels):
        return _render_indexed_impl(
            scene_labels,
            scene_accel,
            scene_instances,
            index,
            pose,
            camera,
            grid,
            params,
            count,
            frame_pixels,
        )

    return jax.vmap(one)(scene_index, poses, pixels)


_render_batch_jit = jax.jit(_render_batch_impl, static_argnames=_STATIC)


def _check_static(camera, grid, params):
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a geometry.Camera, got {type(camera).__name__}")
    if not isinstance(grid, GridSpec):
        raise ValueError(f"grid must be a geometry.GridSpec, got {type(grid).__name__}")
    if not isinstance(params, RenderParams):
        raise ValueError(f"params must be a RenderParams, got {type(params).__name__}")
    if not (np.isfinite(camera.max_depth) and camera.max_depth > 0):
        raise ValueError(f"camera.max_depth must be finite and > 0, got {camera.max_depth}")


def _as_pose(pose):
    return Pose(*(jnp.asarray(x, jnp.float32) for x in pose))


def _check_scenes(scene_labels, scene_accel, grid, scene_instances=None):
    arrays = [
        ("scene_labels", scene_labels, tuple(grid.shape)),
        ("scene_accel", scene_accel, (*grid.shape, ACCEL_CHANNELS)),
    ]
    if scene_instances is not None:
        arrays.append(("scene_instances", scene_instances, tuple(grid.shape)))
    for name, x, tail in arrays:
        if not hasattr(x, "shape") or len(x.shape) != 1 + len(tail) or x.shape[0] < 1:
            raise ValueError(
                f"{name} must have shape [S, *{tail}], S >= 1, got {getattr(x, 'shape', x)}"
            )
        check_array(name, x, (x.shape[0], *tail), "u8")
    for name, x, _ in arrays[1:]:
        if x.shape[0] != scene_labels.shape[0]:
            raise ValueError(
                f"{name} holds {x.shape[0]} scenes, scene_labels {scene_labels.shape[0]}"
            )
    if int(np.prod(grid.shape)) * ACCEL_CHANNELS >= 2**31:  # int32 indices within a scene
        raise ValueError(
            f"a scene of {grid.shape} voxels has {int(np.prod(grid.shape)) * ACCEL_CHANNELS} "
            "bytes of render structure; indexing within a scene needs < 2^31"
        )


def _launch(
    jitted,
    scene_labels,
    scene_accel,
    scene_instances,
    scene_index,
    pose,
    camera,
    grid,
    params,
    count,
    **pixels,
):
    """Call a jitted renderer on checked arguments; out-of-range scene indices are clamped.
    pixels: render_batch's pixels=..., passed on."""
    index = jnp.clip(jnp.asarray(scene_index, jnp.int32), 0, scene_labels.shape[0] - 1)
    instances = None if scene_instances is None else jnp.asarray(scene_instances)
    return jitted(
        jnp.asarray(scene_labels),
        jnp.asarray(scene_accel),
        instances,
        index,
        _as_pose(pose),
        camera=camera,
        grid=grid,
        params=params,
        count=count,
        **pixels,
    )


def render(
    labels: jax.Array,
    accel: jax.Array,
    pose: Pose,
    camera: Camera,
    grid: GridSpec,
    params: RenderParams = RenderParams(),
    instances: jax.Array | None = None,
) -> tuple[jax.Array, ...]:
    """Render one camera: planar depth f32[H, W] and label image u8[H, W] (module docstring),
    and with `instances` (u8[*grid.shape], per-voxel instance ids) the instance image u8[H, W]
    (the id of the voxel each pixel hit; 0 for no return).

    labels, accel: u8[*grid.shape] (accel = build_accel(labels)); pose: geometry.Pose with
    position [3], yaw [], pitch [] (pitch -pi/2 looks straight down).
    """
    check_array("labels", labels, grid.shape, "u8")
    check_array("accel", accel, (*grid.shape, ACCEL_CHANNELS), "u8")
    if instances is not None:
        check_array("instances", instances, grid.shape, "u8")
        instances = jnp.asarray(instances)[None]
    return render_indexed(
        jnp.asarray(labels)[None],
        jnp.asarray(accel)[None],
        jnp.int32(0),
        pose,
        camera,
        grid,
        params,
        instances,
    )


def render_indexed(
    scene_labels: jax.Array,
    scene_accel: jax.Array,
    scene_index: jax.Array,
    pose: Pose,
    camera: Camera,
    grid: GridSpec,
    params: RenderParams = RenderParams(),
    scene_instances: jax.Array | None = None,
) -> tuple[jax.Array, ...]:
    """Render one environment's camera in scene `scene_index` (i32[]) of a stack of scenes
    (u8[S, *grid.shape] each). The per-environment form for simulators written for one env and
    batched with `jax.vmap` (scene_labels/scene_accel unbatched): no copy of any scene is made.
    Out-of-range indices are clamped to the stack. Returns depth f32[H, W], label u8[H, W] and,
    with scene_instances (u8[S, *grid.shape] per-voxel instance ids), instance u8[H, W] (0 for
    no return)."""
    _check_static(camera, grid, params)
    _check_scenes(scene_labels, scene_accel, grid, scene_instances)
    check_array("scene_index", as_array(scene_index), (), "i")
    check_pose("pose", pose)
    return _launch(
        _render_indexed_jit,
        scene_labels,
        scene_accel,
        scene_instances,
        scene_index,
        pose,
        camera,
        grid,
        params,
        count=False,
    )


def render_batch(
    scene_labels: jax.Array,
    scene_accel: jax.Array,
    scene_index: jax.Array,
    poses: Pose,
    camera: Camera,
    grid: GridSpec,
    params: RenderParams = RenderParams(),
    scene_instances: jax.Array | None = None,
    pixels: jax.Array | None = None,
) -> tuple[jax.Array, ...]:
    """`render_indexed` vmapped over environments: scene_index i32[B] into the stack
    u8[S, *grid.shape], poses with position [B, 3], yaw [B], pitch [B].
    Returns depth f32[B, H, W] and label u8[B, H, W] (and instance u8[B, H, W] with
    scene_instances).

    pixels: i32[B, R] renders only R pixels of each frame, flat indices row * camera.width +
    column in [0, H * W) (on device arrays, others are clamped); the outputs are then [B, R],
    each value the whole frame's at that pixel, bit for bit (every ray is set up and marched on
    its own: `start_rays`' pixels). A frame costs its R rays instead of H * W: the task
    builder's visibility checks render only the pixels an object can cover
    (`sim.visibility`)."""
    _check_static(camera, grid, params)
    _check_scenes(scene_labels, scene_accel, grid, scene_instances)
    if jnp.ndim(scene_index) != 1:
        raise ValueError(f"scene_index must have shape [B], got {tuple(jnp.shape(scene_index))}")
    check_array("scene_index", as_array(scene_index), tuple(jnp.shape(scene_index)), "i")
    check_pose("poses", poses, tuple(jnp.shape(scene_index)))
    chosen = {}
    if pixels is not None:
        frames = as_array(pixels)
        if frames.ndim != 2 or frames.shape[0] != jnp.shape(scene_index)[0]:
            raise ValueError(
                f"pixels must have shape [B, R] with B = {jnp.shape(scene_index)[0]}, got "
                f"{tuple(frames.shape)}"
            )
        check_array("pixels", frames, tuple(frames.shape), "i")
        if (
            isinstance(frames, np.ndarray)
            and frames.size
            and (frames.min() < 0 or frames.max() >= camera.width * camera.height)
        ):
            raise ValueError(f"pixels must lie in [0, {camera.width * camera.height})")
        chosen = {"pixels": jnp.asarray(frames, jnp.int32)}
    return _launch(
        _render_batch_jit,
        scene_labels,
        scene_accel,
        scene_instances,
        scene_index,
        poses,
        camera,
        grid,
        params,
        count=False,
        **chosen,
    )


def render_counted(
    labels: jax.Array,
    accel: jax.Array,
    pose: Pose,
    camera: Camera,
    grid: GridSpec,
    params: RenderParams = RenderParams(),
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`render` plus the iterations each ray used, i32[H, W] (-1: unresolved within
    params.max_iterations, reported as no return). For choosing max_iterations: with a large
    max_iterations, the fraction of rays needing more than N is the fraction N would get wrong."""
    _check_static(camera, grid, params)
    check_array("labels", labels, grid.shape, "u8")
    check_array("accel", accel, (*grid.shape, ACCEL_CHANNELS), "u8")
    check_pose("pose", pose)
    return _launch(
        _render_indexed_jit,
        jnp.asarray(labels)[None],
        jnp.asarray(accel)[None],
        None,
        jnp.int32(0),
        pose,
        camera,
        grid,
        params,
        count=True,
    )
