"""Is an object instance in view? Pixel counts of one instance in rendered frames.

The task builder (`sim.tasks`) renders frames at the evaluation camera to check that a goal is
hidden at the start (at most a speck of it in any of the start's headings), that the landmark
its description names is in view there, and that a certified route ends where the goal is seen.
A pixel shows the instance when the renderer's first hit voxel has the instance's class and
instance value (`render.render_batch` with the scene's instance grid).

Only pixels whose ray passes through the instance's box can show it. Given that box
(`instance_boxes`), `instance_view` renders just the pixels of its projection in each frame,
grown by one pixel (`render.render_batch`'s pixels: bit for bit the full frame's rays there): a
small object 60-100 m away covers a few dozen of the 65,536 pixels of a 256 x 256 frame, and a frame
that cannot see the box at all (behind the camera, beyond its range, outside its view) renders
nothing. The counts are the full frame's, exactly.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core.geometry import Camera, GridSpec, intrinsics, make_pose
from apex_jax.sim import render

__all__ = ["instance_boxes", "instance_pixels", "instance_view", "pixel_windows"]

Box = tuple[np.ndarray, np.ndarray]
"""An axis-aligned box (lo f64[3], hi f64[3]) in metres, scene frame."""

_MARGIN = 1  # pixels added around a box's projection (float32 rays against float64 corners)
_NEAR = 1e-3  # metres: a box reaching this close to the image plane may cover any pixel


def instance_boxes(labels: np.ndarray, instances: np.ndarray, grid: GridSpec) -> dict:
    """{(class id, instance value): Box} of every instance in one scene: the box of its voxels
    (u8[X, Y, Z] label and instance grids on `grid`), in metres of the scene frame."""
    labels, instances = np.asarray(labels), np.asarray(instances)
    flat = np.flatnonzero(instances)
    key = labels.ravel()[flat].astype(np.int64) * 256 + instances.ravel()[flat]
    order = np.argsort(key, kind="stable")
    key, flat = key[order], flat[order]
    cuts = np.flatnonzero(np.diff(key)) + 1
    coords = np.stack(np.unravel_index(flat, labels.shape), axis=1)
    origin, size = np.asarray(grid.origin, np.float64), float(grid.voxel_size)
    boxes = {}
    for lo_i, hi_i in zip(np.r_[0, cuts], np.r_[cuts, len(key)], strict=True):
        if hi_i <= lo_i:
            continue
        voxels = coords[lo_i:hi_i]
        k = int(key[lo_i])
        boxes[(k // 256, k % 256)] = (
            origin + voxels.min(axis=0) * size,
            origin + (voxels.max(axis=0) + 1) * size,
        )
    return boxes


def _box_array(box, n: int) -> np.ndarray:
    """f64[N, 2, 3]: per frame the (lo, hi) corners of its box, NaN where it has none."""
    out = np.full((n, 2, 3), np.nan)
    if box is None:
        return out
    if len(box) == 2 and np.ndim(box[0]) == 1:  # one Box for every frame
        out[:] = np.asarray(box, np.float64)
        return out
    if len(box) != n:
        raise ValueError(f"box: one Box, or one (or None) per frame ({n}), got {len(box)}")
    for i, b in enumerate(box):
        if b is not None:
            out[i] = np.asarray(b, np.float64)
    return out


# The 12 edges of a box as pairs of corner numbers (corner c takes hi on axis a where bit a is set).
_EDGES = np.array([(c, c | 1 << a) for c in range(8) for a in range(3) if not c >> a & 1])
_CORNERS = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)], bool)


def pixel_windows(box, positions, yaws, camera: Camera) -> np.ndarray:
    """i64[N, 4]: per level frame (pitch 0; positions f[N, 3] metres, yaws f[N] radians) the
    pixel rows [r0, r1) and columns [c0, c1) outside which no ray meets its box: the
    projection of the part of the box in front of the camera (its corners there and where its
    edges cross the plane 1 mm ahead), grown by one pixel; the whole frame where the box comes
    within a few millimetres of the camera or the frame has no box; an empty window (r1 = r0,
    c1 = c0) where nothing of the box lies ahead, within camera.max_depth and in view. box:
    one Box for all frames, a sequence of N Boxes or Nones, or None (whole frames)."""
    positions = np.asarray(positions, np.float64).reshape(-1, 3)
    yaws = np.asarray(yaws, np.float64).reshape(-1)
    n = len(yaws)
    boxes = _box_array(box, n)
    lo, hi = boxes[:, 0], boxes[:, 1]
    rel = np.where(_CORNERS[None], hi[:, None], lo[:, None]) - positions[:, None]  # [N, 8, 3]
    cos, sin = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    forward = rel[..., 0] * cos + rel[..., 1] * sin
    left = -rel[..., 0] * sin + rel[..., 1] * cos
    up = rel[..., 2]
    # where an edge crosses the plane forward = _NEAR
    fa, fb = forward[:, _EDGES[:, 0]], forward[:, _EDGES[:, 1]]
    crossing = (fa < _NEAR) != (fb < _NEAR)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(crossing, (_NEAR - fa) / (fb - fa), 0.0)

    def with_crossings(x):  # [N, 8] at the corners -> [N, 20], then where the edges cross
        a, b = x[:, _EDGES[:, 0]], x[:, _EDGES[:, 1]]
        return np.concatenate([x, a + share * (b - a)], axis=1)

    depth = np.concatenate([forward, np.full_like(share, _NEAR)], axis=1)
    side, height = with_crossings(left), with_crossings(up)
    ahead = np.concatenate([forward >= _NEAR, crossing], axis=1)
    fx, fy, cx, cy = intrinsics(camera)
    safe = np.where(ahead, depth, 1.0)
    u = cx - fx * side / safe  # continuous image coordinates of the points ahead
    v = cy - fy * height / safe
    out = np.stack(
        [
            np.floor(np.where(ahead, v, np.inf).min(axis=1)) - _MARGIN,
            np.ceil(np.where(ahead, v, -np.inf).max(axis=1)) + _MARGIN,
            np.floor(np.where(ahead, u, np.inf).min(axis=1)) - _MARGIN,
            np.ceil(np.where(ahead, u, -np.inf).max(axis=1)) + _MARGIN,
        ],
        axis=1,
    )
    # A ray's points within the view lie within `reach` x their planar depth of the camera:
    # a box that close to it may be hit nearer than _NEAR.
    reach = math.sqrt(1.0 + (cx / fx) ** 2 + (cy / fy) ** 2)
    gap = np.linalg.norm(np.maximum(np.maximum(lo - positions, positions - hi), 0.0), axis=1)
    with np.errstate(invalid="ignore"):
        whole = ~(gap > _NEAR * reach)  # NaN (no box) too
        unseen = ~whole & (~ahead.any(axis=1) | (forward.min(axis=1) > camera.max_depth + 1.0))
    limits = np.array([camera.height, camera.height, camera.width, camera.width], np.float64)
    out = np.where(whole[:, None], [0.0, camera.height, 0.0, camera.width], out)
    out = np.clip(np.nan_to_num(out, nan=0.0, posinf=limits.max(), neginf=0.0), 0.0, limits)
    out = out.astype(np.int64)
    empty = unseen | (out[:, 1] <= out[:, 0]) | (out[:, 3] <= out[:, 2])
    out[:, 1] = np.where(empty, out[:, 0], out[:, 1])
    out[:, 3] = np.where(empty, out[:, 2], out[:, 3])
    return out


def _bucket(count: int, most: int, first: int = 64, factor: int = 4) -> int:
    """A compiled batch size for `count` items: first * factor^k, at most `most` (pixels a
    frame: 64, 256, ..., the frame; frames: 1, 2, 4, ..., the frames asked for)."""
    size = first
    while size < count:
        size *= factor
    return min(size, most)


@functools.partial(jax.jit, static_argnames=("camera", "grid", "params"))
def _view(
    labels,
    accel,
    instances,
    scene,
    positions,
    yaws,
    pixels,
    valid,
    target,
    value,
    camera,
    grid,
    params,
):
    index = jnp.full(yaws.shape, scene, jnp.int32)
    _, label, instance = render.render_batch(
        labels, accel, index, make_pose(positions, yaws), camera, grid, params, instances, pixels
    )
    mine = valid & (label == target[:, None]) & (instance == value[:, None])  # [N, R]
    rows, cols = pixels // camera.width, pixels % camera.width

    def extent(along):
        first = jnp.min(jnp.where(mine, along, camera.width + camera.height), axis=1)
        last = jnp.max(jnp.where(mine, along, -1), axis=1)
        return jnp.where(jnp.any(mine, axis=1), last - first + 1, 0)

    return jnp.sum(mine, axis=1, dtype=jnp.int32), extent(rows), extent(cols)


def instance_view(
    labels,
    accel,
    instances,
    scene: int,
    positions,
    yaws,
    target,
    value,
    camera: Camera,
    grid: GridSpec,
    params: render.RenderParams = render.RenderParams(),
    box=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pixels, box height, box width), each i32[N]: how instance `value` of class `target`
    (ints, or one per frame i[N]) appears in N level frames (pitch 0): its pixel count and the
    rows and columns its pixel bounding box spans (0 where it is not in view).

    labels, instances: u8[S, *grid.shape] scene stack and its instance grids; accel: its
    `render.build_accel`; scene: stack index; positions f[N, 3] (scene frame, m) and yaws f[N]
    (rad) of the cameras; camera: the frame to render (e.g. the evaluation camera). box: the
    instance's box (`instance_boxes`), or one Box or None per frame; where given, only the
    pixels that can show the instance are rendered (module docstring: the same counts); None
    renders the whole frames.
    """
    windows = pixel_windows(box, positions, yaws, camera)
    n = len(windows)
    heights, widths = windows[:, 1] - windows[:, 0], windows[:, 3] - windows[:, 2]
    areas = heights * widths
    zeros = np.zeros(n, np.int32)
    shown = np.flatnonzero(areas)  # frames that may show the instance; the others show none
    if not len(shown):
        return zeros, zeros, zeros
    frames = _bucket(len(shown), n, first=1, factor=2)  # padded with copies of the first
    rendered = np.resize(shown, frames)
    windows, widths, areas = windows[rendered], widths[rendered], areas[rendered]
    size = _bucket(int(areas.max()), camera.width * camera.height)
    k = np.arange(size)[None]
    step = np.maximum(widths, 1)[:, None]
    pixels = (windows[:, :1] + k // step) * camera.width + windows[:, 2:3] + k % step
    valid = k < areas[:, None]
    out = _view(
        labels,
        accel,
        instances,
        np.int32(scene),
        np.asarray(positions, np.float32).reshape(n, 3)[rendered],
        np.asarray(yaws, np.float32).reshape(n)[rendered],
        np.where(valid, pixels, 0).astype(np.int32),
        valid,
        np.broadcast_to(np.asarray(target, np.int32), (n,))[rendered],
        np.broadcast_to(np.asarray(value, np.uint8), (n,))[rendered],
        camera=camera,
        grid=grid,
        params=params,
    )
    counts = []
    for x in out:
        full = zeros.copy()
        full[shown] = np.asarray(x)[: len(shown)]
        counts.append(full)
    return tuple(counts)  # pyright: ignore[reportReturnType]


def instance_pixels(
    labels,
    accel,
    instances,
    scene: int,
    positions,
    yaws,
    target,
    value,
    camera: Camera,
    grid: GridSpec,
    params: render.RenderParams = render.RenderParams(),
    box=None,
) -> np.ndarray:
    """i32[N]: the pixel counts of `instance_view` (same arguments)."""
    return instance_view(
        labels, accel, instances, scene, positions, yaws, target, value, camera, grid, params, box
    )[0]
