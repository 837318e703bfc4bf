"""Slow, independent NumPy references for the mapping core (geometry, traversal, maps, rewards).

These are deliberately written loop-by-loop (per pixel, per ray, per voxel, with Python dicts) and
in float64, and they do NOT import `apex_jax`: a bug copied from the fast vectorised code into its
own reference would be invisible to the tests. Configuration objects (`Camera`, `GridSpec`,
`MapParams`, `RewardParams`, `CropSpec`) are only read through their attributes (duck typing).

The implementation works in float32, so a point that lies within float32 rounding of a voxel face
may legitimately land on either side. Instead of hiding such cases, the references report them:
traversal results come as a "must" set (voxels the segment crosses with positive length) and a
"may" set (voxels the closed segment touches within `TOL` voxel sizes); map references also return
a mask of the voxels whose obstacle/attraction outcome depends on such a rounding.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

# Tolerance in grid units (fractions of a voxel). float32 coordinates of a few tens of voxels carry
# rounding errors around 1e-6 voxel, so 1e-4 separates rounding from real disagreements.
TOL = 1e-4


# ---------------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------------


def focal_length(camera) -> float:
    """fx = fy = W / (2 tan(fov / 2)), from the camera's horizontal field of view."""
    return camera.width / (2.0 * math.tan(math.radians(camera.fov_deg) / 2.0))


def camera_axes(yaw: float, pitch: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World directions of the body's forward, left and up axes, built geometrically.

    Forward is the unit vector at heading `yaw` (counter-clockwise from +x) raised by `pitch`
    (nose-up positive); left is horizontal, 90 degrees counter-clockwise from the heading; up
    completes the right-handed frame (forward x left).
    """
    forward = np.array(
        [math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)]
    )
    left = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    up = np.cross(forward, left)
    return forward, left, up


def classify_depth(d: float, max_depth: float) -> str:
    """'hit' (0 < d < max_depth, finite), 'no_return' (finite, d >= max_depth) or 'invalid'."""
    if not math.isfinite(d) or d <= 0.0:
        return "invalid"
    if d >= max_depth:
        return "no_return"
    return "hit"


def pixel_point(v: int, u: int, d: float, position, yaw: float, pitch: float, camera) -> np.ndarray:
    """World point at planar depth d along pixel (v, u)'s ray (pixel centre at (u+.5, v+.5))."""
    f = focal_length(camera)
    cx, cy = camera.width / 2.0, camera.height / 2.0
    forward, left, up = camera_axes(yaw, pitch)
    lateral = -(u + 0.5 - cx) / f  # image right is body -y
    vertical = -(v + 0.5 - cy) / f  # image down is body -z
    return np.asarray(position, np.float64) + d * (forward + lateral * left + vertical * up)


def pose_finite(position, yaw, pitch) -> bool:
    values = [float(c) for c in position] + [float(yaw), float(pitch)]
    return all(math.isfinite(c) for c in values)


def backproject(depth, position, yaw, pitch, camera) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel loop: world points [H, W, 3] (camera position where invalid) and hit mask."""
    depth = np.asarray(depth, np.float64)
    position = np.asarray(position, np.float64)
    points = np.zeros((camera.height, camera.width, 3))
    valid = np.zeros((camera.height, camera.width), bool)
    ok = pose_finite(position, yaw, pitch)
    for v in range(camera.height):
        for u in range(camera.width):
            d = float(depth[v, u])
            if ok and classify_depth(d, camera.max_depth) == "hit":
                points[v, u] = pixel_point(v, u, d, position, yaw, pitch, camera)
                valid[v, u] = True
            else:
                points[v, u] = position
    return points, valid


def project_point(point, position, yaw, pitch, camera) -> tuple[float, float, float]:
    """(u, v, planar depth) of a world point, u and v in continuous pixel units."""
    forward, left, up = camera_axes(yaw, pitch)
    rel = np.asarray(point, np.float64) - np.asarray(position, np.float64)
    x, y, z = float(rel @ forward), float(rel @ left), float(rel @ up)
    f = focal_length(camera)
    return camera.width / 2.0 - f * y / x, camera.height / 2.0 - f * z / x, x


def grid_coords(point, grid) -> np.ndarray:
    """Continuous grid coordinates: voxel i spans [i, i + 1) along each axis."""
    return np.array(
        [(float(point[a]) - grid.origin[a]) / grid.voxel_size for a in range(3)], np.float64
    )


def point_voxel(point, grid) -> tuple[int, int, int] | None:
    """Voxel containing a world point (half-open voxels), or None outside / non-finite."""
    ijk = []
    for a in range(3):
        c = (float(point[a]) - grid.origin[a]) / grid.voxel_size
        if not math.isfinite(c):
            return None
        i = math.floor(c)
        if i < 0 or i >= grid.shape[a]:
            return None
        ijk.append(i)
    return tuple(ijk)


def voxel_center(ijk, grid) -> np.ndarray:
    return np.array([grid.origin[a] + (ijk[a] + 0.5) * grid.voxel_size for a in range(3)])


def near_face(coords, tol: float = TOL) -> bool:
    """Whether a grid point lies within tol of a voxel face along some axis."""
    return any(abs(c - round(c)) < tol for c in coords)


def candidate_voxels(coords, shape, tol: float = TOL, clamp_upper: bool = False) -> set:
    """All voxels a float32 computation may put grid point `coords` in.

    Along each axis a coordinate within `tol` of an integer may floor to either side. With
    `clamp_upper`, the grid's upper face (and rounding just past either outer face) is clamped
    into the boundary voxel, as traversal does for clipped endpoints.
    """
    per_axis = []
    for a in range(3):
        options = set()
        for c in (coords[a] - tol, coords[a], coords[a] + tol):
            i = math.floor(c)
            if clamp_upper:
                i = min(max(i, 0), shape[a] - 1)
            if 0 <= i < shape[a]:
                options.add(i)
        per_axis.append(sorted(options))
    return set(itertools.product(*per_axis))


# ---------------------------------------------------------------------------------------------
# Traversal (brute force over the voxels of a small grid)
# ---------------------------------------------------------------------------------------------


def clip_to_box(p, q, shape, eps: float = 0.0) -> tuple[float, float] | None:
    """Liang-Barsky: parameter interval [t0, t1] of segment p->q (grid coords) inside the closed
    box [-eps, shape + eps]; None when the segment misses it or has a non-finite coordinate."""
    if not all(math.isfinite(c) for c in list(p) + list(q)):
        return None
    t0, t1 = 0.0, 1.0
    for a in range(3):
        d = q[a] - p[a]
        if d == 0.0:
            if p[a] < -eps or p[a] > shape[a] + eps:
                return None
            continue
        ta, tb = (-eps - p[a]) / d, (shape[a] + eps - p[a]) / d
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
    if t0 > t1:
        return None
    return t0, t1


def _axis_intervals(p: float, d: float, n: int, eps: float, closed: bool):
    """Parameter interval, for each voxel index i < n along one axis, where p + t d lies in the
    slab of voxel i: [i - eps, i + 1 + eps] when `closed`, else the voxel's half-open slab
    [i, i + 1) - except that a segment parallel to the slabs within eps of a face belongs to no
    slab (rounding decides which), so that only certain voxels count."""
    lo = np.full(n, -np.inf)
    hi = np.full(n, np.inf)
    for i in range(n):
        a, b = (i - eps, i + 1 + eps) if closed else (i, i + 1)
        if d != 0.0:
            t_a, t_b = (a - p) / d, (b - p) / d
            lo[i], hi[i] = min(t_a, t_b), max(t_a, t_b)
        else:
            # Parallel to this axis' faces: membership is decided by the constant coordinate.
            if closed:
                inside = a <= p <= b
            else:
                inside = i + eps < p < i + 1 - eps
            if not inside:
                lo[i], hi[i] = np.inf, -np.inf
    return lo, hi


def _segment_interval_grid(p, q, shape, eps: float, closed: bool):
    """[X, Y, Z] arrays of the segment parameter interval inside each voxel (empty if lo > hi)."""
    los, his = [], []
    for a in range(3):
        lo, hi = _axis_intervals(float(p[a]), float(q[a] - p[a]), shape[a], eps, closed)
        los.append(lo)
        his.append(hi)
    lo = np.maximum(np.maximum(los[0][:, None, None], los[1][None, :, None]), los[2][None, None, :])
    hi = np.minimum(np.minimum(his[0][:, None, None], his[1][None, :, None]), his[2][None, None, :])
    return np.maximum(lo, 0.0), np.minimum(hi, 1.0)


def overlap_lengths(p, q, shape) -> np.ndarray:
    """Length (grid units) of the segment p->q inside each voxel (half-open voxels). A segment
    lying within TOL of a face plane counts for neither side (see `_axis_intervals`); the hand
    tests pin down those cases exactly."""
    lo, hi = _segment_interval_grid(p, q, shape, TOL, closed=False)
    length = float(np.linalg.norm(np.asarray(q, np.float64) - np.asarray(p, np.float64)))
    return np.where(hi > lo, (np.maximum(hi - lo, 0.0) if length else 0.0) * length, 0.0)


def touch_mask(p, q, shape, eps: float = TOL) -> np.ndarray:
    """Voxels whose closed box, grown by eps, meets the closed segment p->q."""
    lo, hi = _segment_interval_grid(p, q, shape, eps, closed=True)
    return hi >= lo


def sampled_voxels(p, q, shape, n_samples: int = 1500, tol: float = TOL) -> set:
    """Second, independent check: voxels of dense samples along the segment (inside the closed
    grid box, upper face clamped), skipping samples within tol of any face (ambiguous)."""
    p, q = np.asarray(p, np.float64), np.asarray(q, np.float64)
    t = np.linspace(0.0, 1.0, n_samples)
    pts = p[None, :] + t[:, None] * (q - p)[None, :]
    upper = np.asarray(shape, np.float64)
    keep = np.all((pts >= 0.0) & (pts <= upper), axis=1)
    keep &= ~np.any(np.abs(pts - np.round(pts)) < tol, axis=1)
    ijk = np.minimum(np.floor(pts[keep]).astype(int), np.asarray(shape) - 1)
    flat = np.unique(np.ravel_multi_index(tuple(ijk.T), tuple(shape)))
    return {tuple(int(c) for c in v) for v in np.transpose(np.unravel_index(flat, tuple(shape)))}


def segment_sets(p, q, shape, tol: float = TOL) -> tuple[np.ndarray, np.ndarray]:
    """(must, may) bool[X, Y, Z] for the traversal of segment p->q (grid coordinates).

    must: voxels crossed with length > tol, plus the voxels of the clipped endpoints when those
    sit further than tol from every face (a zero-length segment lists its voxel). may: voxels the
    closed segment touches within tol (includes the tie rule's edge/corner voxels).
    """
    shape = tuple(shape)
    must = np.zeros(shape, bool)
    if clip_to_box(p, q, shape, tol) is None:  # also covers non-finite segments
        return must, must.copy()
    p, q = np.asarray(p, np.float64), np.asarray(q, np.float64)
    # A segment within tol of the grid box (but outside it) may list voxels: only `may` knows.
    may = touch_mask(p, q, shape, tol)
    clip = clip_to_box(p, q, shape)
    if clip is None:
        return must, may
    must |= overlap_lengths(p, q, shape) > tol
    for t in clip:
        ends = candidate_voxels(p + t * (q - p), shape, tol, clamp_upper=True)
        if len(ends) == 1:
            must[next(iter(ends))] = True
    return must, may | must


# ---------------------------------------------------------------------------------------------
# Maps
# ---------------------------------------------------------------------------------------------


def map_update(
    state: dict,
    depth,
    position,
    yaw: float,
    pitch: float,
    camera,
    grid,
    params,
    masks=None,
    scores=None,
    offline_attr=None,
    tol: float = TOL,
) -> dict:
    """Reference of `apex_jax.core.maps.update`, one pixel and one ray at a time.

    `state` holds NumPy arrays attr, attr_depth, expl, obst. Returns a dict with
    - attr, attr_depth, obst: the updated maps (float64 / bool);
    - expl_must: expl after adding the gain to every surely-visible voxel;
    - gain: the per-voxel gain gain * exp(-decay * distance);
    - visible_must, visible_may: bool[X, Y, Z] visibility bounds (see `segment_sets`);
    - hit: voxels containing a hit point; distance: |voxel centre - camera position|;
    - ambiguous: voxels whose obstacle / attraction result depends on a point within tol of a
      face (compare those only loosely).
    """
    shape = tuple(grid.shape)
    depth = np.asarray(depth, np.float64)
    position = np.asarray(position, np.float64)
    attr = np.array(state["attr"], np.float64)
    attr_depth = np.array(state["attr_depth"], np.float64)
    expl = np.array(state["expl"], np.float64)
    obst = np.array(state["obst"], bool)
    hit = np.zeros(shape, bool)
    ambiguous = np.zeros(shape, bool)
    visible_must = np.zeros(shape, bool)
    visible_may = np.zeros(shape, bool)

    distance = np.zeros(shape)
    for ijk in itertools.product(*(range(n) for n in shape)):
        distance[ijk] = float(np.linalg.norm(voxel_center(ijk, grid) - position))
    gain = params.gain * np.exp(-params.decay * distance)

    pixels_in_voxel: dict[tuple, list] = {}
    if pose_finite(position, yaw, pitch):
        camera_g = grid_coords(position, grid)
        for v in range(camera.height):
            for u in range(camera.width):
                d = float(depth[v, u])
                kind = classify_depth(d, camera.max_depth)
                if kind == "invalid":
                    continue
                point = pixel_point(
                    v, u, d if kind == "hit" else camera.max_depth, position, yaw, pitch, camera
                )
                if kind == "hit":
                    g = grid_coords(point, grid)
                    if near_face(g, tol):
                        for c in candidate_voxels(g, shape, tol):
                            ambiguous[c] = True
                    ijk = point_voxel(point, grid)
                    if ijk is not None:
                        obst[ijk] = True
                        hit[ijk] = True
                        pixels_in_voxel.setdefault(ijk, []).append((v, u, d))
                # The exploration ray: camera -> point, cut at max_range (Euclidean).
                end = point
                length = float(np.linalg.norm(point - position))
                if length > params.max_range:
                    end = position + (point - position) * (params.max_range / length)
                must, may = segment_sets(camera_g, grid_coords(end, grid), shape, tol)
                visible_must |= must
                visible_may |= may

    if masks is not None and offline_attr is not None:
        raise ValueError("masks and offline_attr are exclusive")
    for ijk, pixels in pixels_in_voxel.items():
        if masks is not None:
            counts = []
            for k in range(len(scores)):
                usable = math.isfinite(float(scores[k]))
                counts.append(sum(1 for (v, u, _) in pixels if usable and masks[k][v][u]))
            best = max(counts) if counts else 0
            if best == 0:
                continue
            owner = counts.index(best)  # first maximum = lowest k on ties
            d_new = min(d for (v, u, d) in pixels if masks[owner][v][u])
            if d_new < attr_depth[ijk]:
                attr[ijk] = float(scores[owner])
                attr_depth[ijk] = d_new
        elif offline_attr is not None:
            d_new = min(d for (_, _, d) in pixels)
            if d_new < attr_depth[ijk]:
                value = float(offline_attr[ijk])
                attr[ijk] = value if math.isfinite(value) else 0.0
                attr_depth[ijk] = d_new

    return {
        "attr": attr,
        "attr_depth": attr_depth,
        "obst": obst,
        "expl_must": np.where(visible_must, expl + gain, expl),
        "gain": gain,
        "visible_must": visible_must,
        "visible_may": visible_may,
        "hit": hit,
        "distance": distance,
        "ambiguous": ambiguous,
    }


def crop(volume, position, yaw: float, grid, side: int, levels: int, pad: float) -> np.ndarray:
    """Egocentric nearest-neighbour crop [levels, side, side] of one map, sample by sample."""
    volume = np.asarray(volume, np.float64)
    g = grid_coords(position, grid)
    heading = (math.cos(yaw), math.sin(yaw))
    right = (math.sin(yaw), -math.cos(yaw))
    out = np.zeros((levels, side, side))
    for k in range(levels):
        for r in range(side):
            for c in range(side):
                ahead = (side - 1) / 2.0 - r
                rightward = c - (side - 1) / 2.0
                x = g[0] + ahead * heading[0] + rightward * right[0]
                y = g[1] + ahead * heading[1] + rightward * right[1]
                z = g[2] + k - (levels - 1) / 2.0
                i, j, m = math.floor(x), math.floor(y), math.floor(z)
                if 0 <= i < grid.shape[0] and 0 <= j < grid.shape[1] and 0 <= m < grid.shape[2]:
                    out[k, r, c] = volume[i, j, m]
                else:
                    out[k, r, c] = pad
    return out


def crop_ambiguous(position, yaw: float, grid, side: int, levels: int, tol: float = TOL):
    """bool[levels, side, side]: samples within tol of a cell face (their cell may flip)."""
    g = grid_coords(position, grid)
    heading = (math.cos(yaw), math.sin(yaw))
    right = (math.sin(yaw), -math.cos(yaw))
    out = np.zeros((levels, side, side), bool)
    for k in range(levels):
        for r in range(side):
            for c in range(side):
                ahead = (side - 1) / 2.0 - r
                rightward = c - (side - 1) / 2.0
                coords = (
                    g[0] + ahead * heading[0] + rightward * right[0],
                    g[1] + ahead * heading[1] + rightward * right[1],
                    g[2] + k - (levels - 1) / 2.0,
                )
                out[k, r, c] = near_face(coords, tol)
    return out


def image_observation(depth, position, yaw: float, camera, grid, attraction, side: int):
    """The "images" observation (the "w/o 3D map" ablation), pixel by pixel: (image f64[2, side,
    side], ambiguous bool[side, side]).

    depth [H, W]: planar metres of a level camera at `position` (the grid's frame) and `yaw`.
    attraction [X, Y, Z]: the score read at the voxel holding each pixel's depth point (0 for a
    pixel without one: no return, invalid, or a point outside the grid). Channel 0: depth /
    max_depth for a hit, 1 otherwise; channel 1: that score for a hit, 0 otherwise; each output
    pixel is the mean over its (H / side) x (W / side) block of the frame. ambiguous: blocks with
    a depth point within TOL of a voxel face (float32 may put it in the neighbour voxel).
    """
    rows, cols = camera.height // side, camera.width // side
    image = np.zeros((2, side, side))
    ambiguous = np.zeros((side, side), bool)
    for v in range(camera.height):
        for u in range(camera.width):
            d = float(depth[v, u])
            scaled, score = 1.0, 0.0
            if classify_depth(d, camera.max_depth) == "hit":
                scaled = d / camera.max_depth
                point = pixel_point(v, u, d, position, yaw, 0.0, camera)
                voxel = point_voxel(point, grid)
                score = 0.0 if voxel is None else float(attraction[voxel])
                if near_face(grid_coords(point, grid)):
                    ambiguous[v // rows, u // cols] = True
            image[0, v // rows, u // cols] += scaled / (rows * cols)
            image[1, v // rows, u // cols] += score / (rows * cols)
    return image, ambiguous


# ---------------------------------------------------------------------------------------------
# Rewards (paper eq. 5-7)
# ---------------------------------------------------------------------------------------------


def attraction_reward(attr, visible, distance, params) -> float:
    total = 0.0
    for ijk in itertools.product(*(range(n) for n in np.shape(attr))):
        if visible[ijk] and distance[ijk] < params.d_thresh:
            value = float(attr[ijk])
            if value >= params.key_score:
                value += params.key_bonus
            total += value * (1.0 - float(distance[ijk]) / params.d_thresh)
    return params.attr_weight * total


def exploration_reward(expl_before, visible, distance, params) -> float:
    total = 0.0
    for ijk in itertools.product(*(range(n) for n in np.shape(expl_before))):
        if visible[ijk] and distance[ijk] < params.d_thresh:
            weight = 1.0 - float(distance[ijk]) / params.d_thresh
            total += (params.epsilon - float(expl_before[ijk])) * weight
    return total


def sparse_reward(success: bool, failure: bool, params) -> float:
    if success:
        return params.success_reward
    if failure:
        return params.failure_penalty
    return 0.0
