"""Loop-by-loop NumPy references for `apex_jax.sim.render` (does not import apex_jax).

Deliberately different from the fast code: float64 throughout; the camera frame is built from
its forward / left / up vectors rather than a rotation-matrix product; and the march lists every
face crossing of the ray inside the grid, sorts them, and classifies each interval between
consecutive crossings by the voxel containing its midpoint (no DDA stepping, no skipping). A
pixel whose ray passes within `EPS` voxels of a voxel edge or corner (at a crossing, the other
axes' coordinates lie near an integer), starts near a face, or hits near max_depth is reported as
ambiguous: float32 rounding may legitimately change its answer there.
"""

from __future__ import annotations

import math

import numpy as np

EPS = 1e-4  # voxels


def camera_rays(width, height, fov_deg, yaw, pitch):
    """World ray per pixel f64[H, W, 3] whose component along the optical axis is 1, so that the
    ray parameter is planar depth. Pixel (v, u) centre at (u + 0.5, v + 0.5); u right, v down."""
    f = width / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    forward = np.array([cp * cy, cp * sy, sp])
    left = np.array([-sy, cy, 0.0])
    up = np.array([-sp * cy, -sp * sy, cp])
    rays = np.zeros((height, width, 3))
    for v in range(height):
        for u in range(width):
            a = -(u + 0.5 - width / 2.0) / f
            b = -(v + 0.5 - height / 2.0) / f
            rays[v, u] = forward + a * left + b * up
    return rays


def _near_integer(x):
    return abs(x - round(x)) < EPS


def march_pixel(labels, p0, d, max_depth):
    """One ray p0 + t d (grid coordinates, t = planar depth in metres) through labels u8[X, Y, Z].

    Returns (depth, label, ambiguous, voxel): depth of the entry into the first solid voxel and
    that voxel's (i, j, k), or max_depth, 0 and None if none is entered before max_depth (outside
    the grid is empty).
    """
    shape = labels.shape
    events = []
    for axis in range(3):
        if d[axis] == 0.0:
            continue
        for c in range(shape[axis] + 1):
            t = (c - p0[axis]) / d[axis]
            if 0.0 < t < max_depth:
                events.append((t, axis))
    events.sort()
    inside = all(-EPS <= p0[a] <= shape[a] + EPS for a in range(3))
    ambiguous = inside and any(_near_integer(p0[a]) for a in range(3))
    bounds = [0.0] + [t for t, _ in events] + [max_depth]
    for i in range(len(bounds) - 1):
        t0, t1 = bounds[i], bounds[i + 1]
        if i > 0:
            axis = events[i - 1][1]
            q = [p0[a] + t0 * d[a] for a in range(3)]
            in_box = all(-EPS <= q[a] <= shape[a] + EPS for a in range(3))
            if in_box and any(_near_integer(q[b]) for b in range(3) if b != axis):
                ambiguous = True
        if t1 <= t0:
            continue
        mid = 0.5 * (t0 + t1)
        ijk = [math.floor(p0[a] + mid * d[a]) for a in range(3)]
        if all(0 <= ijk[a] < shape[a] for a in range(3)):
            lab = int(labels[ijk[0], ijk[1], ijk[2]])
            if lab != 0:
                if (max_depth - t0) * math.sqrt(sum(x * x for x in d)) < EPS:
                    ambiguous = True
                return t0, lab, ambiguous, tuple(ijk)
    return float(max_depth), 0, ambiguous, None


def render(
    labels,
    position,
    yaw,
    pitch,
    width,
    height,
    fov_deg,
    max_depth,
    voxel_size,
    origin,
    instances=None,
):
    """Planar depth f64[H, W], labels i64[H, W], ambiguous bool[H, W] for one camera, and with
    `instances` (a grid of labels' shape) the value of the hit voxel per pixel, i64[H, W]
    (0 for no return)."""
    rays = camera_rays(width, height, fov_deg, float(yaw), float(pitch))
    p0 = [(float(position[a]) - origin[a]) / voxel_size for a in range(3)]
    depth = np.zeros((height, width))
    label = np.zeros((height, width), np.int64)
    ambiguous = np.zeros((height, width), bool)
    instance = np.zeros((height, width), np.int64)
    for v in range(height):
        for u in range(width):
            d = [rays[v, u, a] / voxel_size for a in range(3)]
            depth[v, u], label[v, u], ambiguous[v, u], hit = march_pixel(labels, p0, d, max_depth)
            if hit is not None and instances is not None:
                instance[v, u] = int(instances[hit])
    if instances is None:
        return depth, label, ambiguous
    return depth, label, ambiguous, instance


def chebyshev_distance(labels, cap, layer_axis=None):
    """Per voxel, min over solid voxels j of max_a |i_a - j_a| (brute force), capped; 0 = solid.
    layer_axis: only solid voxels in the same layer across that axis (j[axis] == i[axis])."""
    solid = np.argwhere(labels != 0)
    out = np.zeros(labels.shape, np.int64)
    for idx in np.ndindex(labels.shape):
        if labels[idx] != 0:
            continue
        near = solid if layer_axis is None else solid[solid[:, layer_axis] == idx[layer_axis]]
        if len(near) == 0:
            out[idx] = cap
            continue
        out[idx] = min(cap, int(np.abs(near - np.asarray(idx)).max(axis=1).min()))
    return out


# ----------------------------------------------------------------------------------------------
# Test scenes


def random_boxes(rng, shape, n_boxes, max_label=20, ground=True):
    """Random axis-aligned boxes of random labels (and a ground layer at z = 0)."""
    labels = np.zeros(shape, np.uint8)
    if ground:
        labels[:, :, 0] = 1
    for _ in range(n_boxes):
        lo = [int(rng.integers(0, n)) for n in shape]
        size = [int(rng.integers(1, max(2, n // 3))) for n in shape]
        sl = tuple(slice(lo[a], min(shape[a], lo[a] + size[a])) for a in range(3))
        labels[sl] = rng.integers(2, max_label + 1)
    return labels


def random_voxels(rng, shape, density, max_label=20):
    """Independent random solid voxels."""
    solid = rng.random(shape) < density
    return np.where(solid, rng.integers(1, max_label + 1, shape), 0).astype(np.uint8)


def city_scene(seed, shape=(256, 256, 64)):
    """A quick city-like label grid (1 m voxels): ground (1), a road grid (2), buildings (3) in
    blocks, trees (4: trunk + canopy), cars on the roads (5), ponds (6)."""
    rng = np.random.default_rng(seed)
    nx, ny, nz = shape
    labels = np.zeros(shape, np.uint8)
    labels[:, :, 0] = 1
    period, road = 48, 10
    for start in range(0, max(nx, ny), period):
        labels[start : start + road, :, 0] = 2
        labels[:, start : start + road, 0] = 2
    for bx in range(road, nx, period):
        for by in range(road, ny, period):
            block = period - road
            for _ in range(rng.integers(1, 5)):
                w, h = rng.integers(6, 20, 2)
                x0 = bx + rng.integers(0, max(1, block - w))
                y0 = by + rng.integers(0, max(1, block - h))
                top = int(min(nz - 2, rng.integers(4, 50)))
                labels[x0 : x0 + w, y0 : y0 + h, 1:top] = 3
            for _ in range(rng.integers(2, 8)):
                x, y = bx + rng.integers(1, block - 2), by + rng.integers(1, block - 2)
                if x >= nx - 1 or y >= ny - 1 or labels[x, y, 1] != 0:
                    continue
                height = int(rng.integers(4, 12))
                labels[x, y, 1:height] = 4
                labels[x - 1 : x + 2, y - 1 : y + 2, height - 2 : height + 1] = 4
            if rng.random() < 0.3:
                x, y = bx + rng.integers(0, block - 8), by + rng.integers(0, block - 8)
                if not labels[x : x + 8, y : y + 6, 1].any():
                    labels[x : x + 8, y : y + 6, 0] = 6
    for _ in range(nx * ny // 1500):
        along = rng.integers(0, max(nx, ny) - 4)
        lane = rng.integers(0, max(nx, ny) // period) * period + rng.integers(1, road - 2)
        if rng.random() < 0.5:
            labels[along : along + 4, lane : lane + 2, 1:3] = 5
        else:
            labels[lane : lane + 2, along : along + 4, 1:3] = 5
    return labels


def ray_meets_box(origin, ray, lo, hi, max_depth):
    """True iff the ray origin + t ray (metres; t = planar depth when ray's optical-axis
    component is 1) passes through the closed box [lo, hi] for some t in [0, max_depth]: the
    slab test, one axis at a time."""
    t0, t1 = 0.0, max_depth
    for a in range(3):
        if ray[a] == 0.0:
            if not lo[a] <= origin[a] <= hi[a]:
                return False
            continue
        ta, tb = (lo[a] - origin[a]) / ray[a], (hi[a] - origin[a]) / ray[a]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 > t1:
            return False
    return True


def box_pixels(width, height, fov_deg, position, yaw, lo, hi, max_depth):
    """The pixels (v, u) of a level camera whose ray meets the box [lo, hi] within max_depth."""
    rays = camera_rays(width, height, fov_deg, yaw, 0.0)
    return {
        (v, u)
        for v in range(height)
        for u in range(width)
        if ray_meets_box(position, rays[v, u], lo, hi, max_depth)
    }
