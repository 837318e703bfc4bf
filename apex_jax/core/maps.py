"""APEX's three 3D voxel maps (paper section 3.3, appendix A algorithm 2) and the policy's crops.

`update` folds one depth frame into a `MapState`:
- obstacle (eq. 4): a voxel containing any valid back-projected depth point becomes occupied;
- exploration (eq. 1-3): every voxel on a camera -> depth-point segment (3D DDA, endpoint
  included, clipped at `max_range`) gains `gain * exp(-decay * |p_v - t|)`, once per update;
- attraction (eq. 8): majority ownership among K masks, then closest observation first; or, in
  the offline mode used for training, each observed voxel copies a precomputed map's value under
  the same closest-first rule.

It also returns the visible set and the voxel distances that the rewards (eq. 5-7) need, so
nothing is traversed twice. All rays of a frame are walked together, step by step; the visible set
is an idempotent scatter into a mask followed by dense arithmetic over the grid.

Storage: `init(grid, dtype)` keeps attr, attr_depth and expl in float32 (the default), float16
or bfloat16. `update` reads them as float32, computes in float32 and rounds each result to its
field's dtype, so one update of a narrow state equals the float32 update of the same (widened)
state, rounded: each stored value is off by at most half a unit in the last place (relative
2^-11 for float16, 2^-8 for bfloat16; depths above 65504 m are inf in float16). Over n updates
the rounding adds up in the exploration map only (at most n half-units of its largest value;
attr and attr_depth are replaced, not accumulated), and a new observation whose depth lies
within half a unit of a stored depth may win or lose the closest-first rule (eq. 8) against
the float32 maps.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core import geometry
from apex_jax.core.checks import as_array, check_array, check_choice
from apex_jax.core.geometry import Camera, GridSpec, Pose
from apex_jax.core.raycast import (
    DEFAULT_BACKEND,
    mark_frame,
    mark_voxels,
    max_traversal_steps,
    min_per_slot,
)

__all__ = [
    "STORAGE_DTYPES",
    "crop",
    "Crops",
    "CropSpec",
    "fold",
    "FrameMarks",
    "init",
    "MapParams",
    "MapState",
    "mark",
    "pixel_voxels",
    "update",
    "update_batch",
    "update_obstacles",
    "UpdateInfo",
]


@dataclasses.dataclass(frozen=True)
class MapParams:
    """Exploration-map constants (hashable: passed as a static argument).

    decay: lambda of eq. 2, per metre. 0.06 is the authors' ray version (exp(-3 d / 50)).
    gain: scale of eq. 2's increment; the paper's equation has none, so 1.0.
    max_range: metres; rays are clipped to this length (the authors' ray version stops at 50 m).
    backend: traversal kernel, "jax" (pure XLA, the reference) or "warp" (`raycast.mark_frame`).
    """

    decay: float = 0.06
    gain: float = 1.0
    max_range: float = 50.0
    backend: str = DEFAULT_BACKEND


class MapState(NamedTuple):
    """The maps of one environment, each shaped like the grid (X, Y, Z).

    attr: attraction score (0 where never observed). attr_depth: depth (m) of the observation
    that set the score, +inf where never observed. expl: accumulated exploration score.
    obst: occupied.
    """

    attr: jax.Array
    attr_depth: jax.Array
    expl: jax.Array
    obst: jax.Array


class UpdateInfo(NamedTuple):
    """What one update saw, for the rewards; each field shaped like the grid (X, Y, Z).

    visible: traversed by some ray this update (eq. 1). hit: contains a depth point this update
    (eq. 4). distance: metres from each voxel centre to the camera (+inf for a non-finite pose).
    """

    visible: jax.Array
    hit: jax.Array
    distance: jax.Array


class CropSpec(NamedTuple):
    """Egocentric crop sizes (APEX: attraction/exploration 20 x 20 x 10, obstacle 8 x 8 x 4)."""

    attr_side: int = 20
    attr_levels: int = 10
    obst_side: int = 8
    obst_levels: int = 4


class Crops(NamedTuple):
    """Policy inputs, channels = z levels: attr, expl f32[levels, side, side]; obst likewise."""

    attr: jax.Array
    expl: jax.Array
    obst: jax.Array


STORAGE_DTYPES = ("float32", "float16", "bfloat16")
"""The dtypes a `MapState` may store attr, attr_depth and expl in (`init`'s dtype)."""


def init(grid: GridSpec, dtype: str = "float32") -> MapState:
    """Empty maps for `grid`: nothing observed, nothing explored, nothing occupied.

    dtype: storage of attr, attr_depth and expl, one of `STORAGE_DTYPES` (obst is bool).
    `update` computes in float32 and rounds its results to the state's dtypes, so a narrower
    type halves the map state's bytes (13 -> 7 a voxel) at the price of rounding (module
    docstring, "Storage")."""
    check_choice("dtype", dtype, STORAGE_DTYPES)
    return MapState(
        attr=jnp.zeros(grid.shape, dtype),
        attr_depth=jnp.full(grid.shape, jnp.inf, dtype),
        expl=jnp.zeros(grid.shape, dtype),
        obst=jnp.zeros(grid.shape, jnp.bool_),
    )


def _flat_voxels(points: jax.Array, active: jax.Array, grid: GridSpec) -> jax.Array:
    """Flat voxel index of each active point inside the grid; num_voxels (dropped) otherwise."""
    ijk, inside = geometry.world_to_voxel(points, grid)
    return jnp.where(active & inside, geometry.ravel_voxel(ijk, grid), grid.num_voxels)


def _center_distances(position: jax.Array, grid: GridSpec) -> jax.Array:
    """f32[num_voxels]: |voxel centre - position|, summed axis by axis (no [V, 3] centre array)."""
    squares = [
        jnp.square(
            grid.origin[a]
            + (jnp.arange(n, dtype=jnp.float32) + 0.5) * grid.voxel_size
            - position[a]
        )
        for a, n in enumerate(grid.shape)
    ]
    total = squares[0][:, None, None] + squares[1][None, :, None] + squares[2][None, None, :]
    return jnp.sqrt(total).ravel()


def _owned_observation(
    voxel: jax.Array, hit: jax.Array, depth: jax.Array, masks: jax.Array, scores: jax.Array, grid
) -> tuple[jax.Array, jax.Array]:
    """Majority ownership (algorithm 2): per voxel, the score of the mask with the most pixels
    there (ties -> lowest mask index) and the minimum depth of that mask's pixels there.

    voxel i32[H, W] flat voxel per pixel; masks bool[K, H, W]; scores f32[K].
    Returns (score f32[V], depth f32[V]); depth is +inf where no mask owns the voxel.
    """
    num_masks = masks.shape[0]
    usable = jnp.isfinite(scores)
    member = masks & hit[None] & usable[:, None, None]
    slot = voxel[None] * num_masks + jnp.arange(num_masks)[:, None, None]
    slot = jnp.where(member, slot, grid.num_voxels * num_masks)
    size = grid.num_voxels * num_masks
    counts = jnp.zeros(size, jnp.int32).at[slot.ravel()].add(1, mode="drop")
    closest = min_per_slot(slot, jnp.broadcast_to(depth, slot.shape), size)
    counts = counts.reshape(grid.num_voxels, num_masks)
    closest = closest.reshape(grid.num_voxels, num_masks)
    owner = jnp.argmax(counts, axis=1)
    owned = jnp.max(counts, axis=1) > 0
    d_new = jnp.where(owned, jnp.take_along_axis(closest, owner[:, None], axis=1)[:, 0], jnp.inf)
    return jnp.where(usable, scores, 0.0)[owner], d_new


def _depth_points(depth: jax.Array, pose: Pose, camera: Camera, grid: GridSpec):
    """(hit, no_return, pose_ok, position, world rays, depth with 0 off hits, flat voxel of each
    depth point): what every map reads of a frame; a non-finite pose hits nothing."""
    hit, no_return = geometry.valid_depth(depth, camera)
    pose_ok = geometry.pose_is_finite(pose)
    hit &= pose_ok
    no_return &= pose_ok
    position = jnp.where(pose_ok, pose.position, 0.0)
    rays = geometry.pixel_rays(camera) @ geometry.body_to_world_rotation(pose).T
    safe_depth = jnp.where(hit, depth, 0.0)
    point_voxel = _flat_voxels(position + safe_depth[..., None] * rays, hit, grid)
    return hit, no_return, pose_ok, position, rays, safe_depth, point_voxel


def pixel_voxels(depth: jax.Array, pose: Pose, camera: Camera, grid: GridSpec) -> jax.Array:
    """i32[H, W]: the flat voxel index (`geometry.ravel_voxel` on `grid`) holding each pixel's
    depth point, the voxel `update` marks for it (eq. 4) and whose attraction it sets (eq. 8);
    grid.num_voxels for a pixel without one (no return, an invalid depth, a point outside the
    grid, a non-finite pose). depth, pose, camera, grid: as `update`. Traceable (no checks)."""
    return _depth_points(depth, pose, camera, grid)[-1]


def _obstacles_core(obst: jax.Array, depth: jax.Array, pose: Pose, *, camera, grid) -> jax.Array:
    point_voxel = pixel_voxels(depth, pose, camera, grid)
    return obst | mark_voxels(point_voxel, grid.num_voxels).reshape(grid.shape)


_obstacles_jit = jax.jit(_obstacles_core, static_argnames=("camera", "grid"))


class FrameMarks(NamedTuple):
    """What one frame marks in the grid, before any map is touched (`mark`); `fold` adds it to
    the maps. visible: bool[num_voxels] (flat, C order), traversed by some ray (eq. 1). hit:
    bool[num_voxels], holds a valid depth point (eq. 4). closest: f32[num_voxels], the smallest
    planar depth (m) of the depth points in each voxel, +inf where none. point_voxel: i32[H, W],
    each pixel's depth-point voxel (`pixel_voxels`; num_voxels for none)."""

    visible: jax.Array
    hit: jax.Array
    closest: jax.Array
    point_voxel: jax.Array


def mark(
    depth: jax.Array, pose: Pose, camera: Camera, grid: GridSpec, params: MapParams
) -> FrameMarks:
    """The ray pass of `update` (eq. 1 and 4): every camera -> depth-point segment (to max_depth
    for a no return) clipped to params.max_range metres walked through `grid`, each depth point's
    voxel and closest depth. depth f32[H, W] planar metres, pose: the camera in the grid's frame
    (non-finite: nothing marked). Traceable (no checks); `sim.observe` fuses it with the render."""
    hit, no_return, _, position, rays, safe_depth, point_voxel = _depth_points(
        depth, pose, camera, grid
    )
    # A pixel that casts no ray gets a NaN end, which the walk skips.
    casts = hit | no_return
    planar_reach = jnp.where(hit, depth, camera.max_depth)
    planar_reach = jnp.minimum(planar_reach, params.max_range / jnp.linalg.norm(rays, axis=-1))
    ends = jnp.where(casts[..., None], position + planar_reach[..., None] * rays, jnp.nan)
    steps = max_traversal_steps(grid, params.max_range)
    visible, hit_voxels, closest = mark_frame(
        position, ends, point_voxel, safe_depth, grid, steps, params.backend
    )
    return FrameMarks(visible, hit_voxels, closest, point_voxel)


def fold(
    state: MapState,
    marks: FrameMarks,
    depth: jax.Array,
    pose: Pose,
    grid: GridSpec,
    params: MapParams,
    masks: jax.Array | None = None,
    scores: jax.Array | None = None,
    offline_attr: jax.Array | None = None,
) -> tuple[MapState, UpdateInfo]:
    """Fold a frame's `mark`s into the maps: exploration (eq. 2-3), obstacles (eq. 4) and
    attraction (eq. 8) in the attraction mode of `update`; returns what `update` returns. depth,
    pose: the frame the marks came from (pixels' depths for mask ownership, the camera position
    for eq. 2's distances). Traceable (no checks)."""
    pose_ok = geometry.pose_is_finite(pose)
    position = jnp.where(pose_ok, pose.position, 0.0)
    distance = jnp.where(pose_ok, _center_distances(position, grid), jnp.inf)
    gain = jnp.where(marks.visible, params.gain * jnp.exp(-params.decay * distance), 0.0)

    # Attraction (eq. 8): a candidate (score, depth) per voxel, kept only if closer. Stored maps
    # of a narrower type are read as float32 and the results rounded back (module docstring).
    attr = state.attr.ravel().astype(jnp.float32)
    attr_depth = state.attr_depth.ravel().astype(jnp.float32)
    if masks is not None and masks.shape[0] > 0:  # zero detections: nothing to attribute
        assert scores is not None  # given with masks (`_validate`)
        # A pixel without a depth point has point_voxel num_voxels, which no slot holds.
        has_point = marks.point_voxel < grid.num_voxels
        s_new, d_new = _owned_observation(marks.point_voxel, has_point, depth, masks, scores, grid)
    elif offline_attr is not None:
        s_new = jnp.nan_to_num(offline_attr.ravel(), nan=0.0, posinf=0.0, neginf=0.0)
        d_new = marks.closest
    else:
        s_new, d_new = attr, attr_depth
    closer = d_new < attr_depth

    def grid_shaped(x):
        return x.reshape(grid.shape)

    new_state = MapState(
        attr=grid_shaped(jnp.where(closer, s_new, attr)).astype(state.attr.dtype),
        attr_depth=grid_shaped(jnp.where(closer, d_new, attr_depth)).astype(state.attr_depth.dtype),
        expl=(state.expl.astype(jnp.float32) + grid_shaped(gain)).astype(state.expl.dtype),
        obst=state.obst | grid_shaped(marks.hit),
    )
    info = UpdateInfo(grid_shaped(marks.visible), grid_shaped(marks.hit), grid_shaped(distance))
    return new_state, info


def _update_core(
    state: MapState,
    depth: jax.Array,
    pose: Pose,
    masks: jax.Array | None,
    scores: jax.Array | None,
    offline_attr: jax.Array | None,
    *,
    camera: Camera,
    grid: GridSpec,
    params: MapParams,
) -> tuple[MapState, UpdateInfo]:
    marks = mark(depth, pose, camera, grid, params)
    return fold(state, marks, depth, pose, grid, params, masks, scores, offline_attr)


_STATIC = ("camera", "grid", "params")
_update_jit = jax.jit(_update_core, static_argnames=_STATIC)


def _update_batch_core(state, depth, pose, masks, scores, offline_attr, *, camera, grid, params):
    single = functools.partial(_update_core, camera=camera, grid=grid, params=params)
    return jax.vmap(single)(state, depth, pose, masks, scores, offline_attr)


_update_batch_jit = jax.jit(_update_batch_core, static_argnames=_STATIC)


def _validate_frame(depth, pose, camera: Camera, lead: tuple) -> tuple:
    """(depth, pose) as arrays after checking their shapes and dtypes (leading axes `lead`)."""
    if not isinstance(pose, Pose):
        raise ValueError(f"pose must be a geometry.Pose, got {type(pose).__name__}")
    pose = Pose(*map(as_array, pose))  # pyright: ignore[reportArgumentType]
    depth = as_array(depth)
    check_array("depth", depth, lead + (camera.height, camera.width), "f")
    check_array("pose.position", pose.position, lead + (3,), "f")
    check_array("pose.yaw", pose.yaw, lead, "f")
    check_array("pose.pitch", pose.pitch, lead, "f")
    return depth, pose


def _validate(state, depth, pose, masks, scores, offline_attr, camera, grid, batch):
    """Check every argument's shape and dtype before tracing; returns them as arrays."""
    if not isinstance(state, MapState):
        raise ValueError(f"state must be a MapState, got {type(state).__name__}")
    lead = batch
    # NumPy or jax arrays (checked below, then traced): not yet the jax.Arrays of the fields
    state = MapState(*map(as_array, state))  # pyright: ignore[reportArgumentType]
    for field, kind in zip(MapState._fields, "fffb", strict=True):
        check_array(f"state.{field}", getattr(state, field), lead + grid.shape, kind)
    depth, pose = _validate_frame(depth, pose, camera, lead)
    if masks is not None and offline_attr is not None:
        raise ValueError("give either masks/scores (online attraction) or offline_attr, not both")
    if (masks is None) != (scores is None):
        raise ValueError("masks and scores must be given together")
    if masks is not None:
        masks, scores = as_array(masks), as_array(scores)
        if masks.ndim != len(lead) + 3:
            raise ValueError(f"masks must have shape {lead + ('K', camera.height, camera.width)}")
        num_masks = masks.shape[len(lead)]
        check_array("masks", masks, lead + (num_masks, camera.height, camera.width), "b")
        check_array("scores", scores, lead + (num_masks,), "f")
    if offline_attr is not None:
        offline_attr = as_array(offline_attr)
        check_array("offline_attr", offline_attr, lead + grid.shape, "f")
    return state, depth, pose, masks, scores, offline_attr


def update(
    state: MapState,
    depth: jax.Array,
    pose: Pose,
    camera: Camera,
    grid: GridSpec,
    params: MapParams = MapParams(),
    masks: jax.Array | None = None,
    scores: jax.Array | None = None,
    offline_attr: jax.Array | None = None,
) -> tuple[MapState, UpdateInfo]:
    """Fold one planar depth frame into the three maps (eq. 1-4 and 8; algorithm 2).

    state: MapState on `grid`. depth: f32[H, W] planar metres (camera.height x camera.width);
    NaN, inf, zero and negative pixels are ignored, finite pixels >= camera.max_depth are "no
    return" (they clear their ray up to params.max_range, and mark nothing). pose: camera pose in
    the grid's frame; a non-finite pose leaves the maps unchanged. Attraction mode: masks bool[K,
    H, W] with scores f32[K] (online: majority ownership, closest first), or offline_attr f32[X,
    Y, Z] (training: observed voxels copy it, closest first), or neither (attraction unchanged).

    Returns the new MapState and an UpdateInfo (visible set, hit set, voxel distances).
    Jitted once per static (camera, grid, params, shapes); also callable inside a user's jit.
    """
    args = _validate(state, depth, pose, masks, scores, offline_attr, camera, grid, ())
    return _update_jit(*args, camera=camera, grid=grid, params=params)


def update_obstacles(
    obst: jax.Array, depth: jax.Array, pose: Pose, camera: Camera, grid: GridSpec
) -> jax.Array:
    """Eq. 4 alone: `obst` bool[X, Y, Z] with every voxel holding a valid depth point of the
    frame marked, exactly `update`'s obstacle map. The action decision module runs it on
    every frame while the slower mapping module updates the other two maps (paper sec. 3.6).
    depth, pose, camera, grid: as `update` (bad pixels and non-finite poses mark nothing)."""
    check_array("obst", as_array(obst), grid.shape, "b")
    frame, at = _validate_frame(depth, pose, camera, ())
    return _obstacles_jit(jnp.asarray(obst), frame, at, camera=camera, grid=grid)


def update_batch(
    state: MapState,
    depth: jax.Array,
    pose: Pose,
    camera: Camera,
    grid: GridSpec,
    params: MapParams = MapParams(),
    masks: jax.Array | None = None,
    scores: jax.Array | None = None,
    offline_attr: jax.Array | None = None,
) -> tuple[MapState, UpdateInfo]:
    """`update` over a leading batch axis B of every array argument (jax.vmap of it)."""
    if not hasattr(depth, "shape") or np.ndim(depth) != 3:
        raise ValueError(f"depth must have shape [B, {camera.height}, {camera.width}]")
    batch = (depth.shape[0],)
    args = _validate(state, depth, pose, masks, scores, offline_attr, camera, grid, batch)
    return _update_batch_jit(*args, camera=camera, grid=grid, params=params)


def _crop_volume(volume, origin_cells, yaw, side: int, levels: int, pad: float) -> jax.Array:
    """Nearest-neighbour egocentric resampling of one [X, Y, Z] volume to f32[levels, side, side].

    Row 0 is farthest ahead, columns grow to the right, level 0 is the lowest; the sample
    pattern is centred on the UAV's continuous grid position `origin_cells`.
    """
    half_side, half_levels = (side - 1) / 2.0, (levels - 1) / 2.0
    forward = half_side - jnp.arange(side, dtype=jnp.float32)[:, None]
    right = jnp.arange(side, dtype=jnp.float32)[None, :] - half_side
    cos, sin = jnp.cos(yaw), jnp.sin(yaw)
    x = origin_cells[0] + forward * cos + right * sin
    y = origin_cells[1] + forward * sin - right * cos
    z = origin_cells[2] + jnp.arange(levels, dtype=jnp.float32) - half_levels
    shape = volume.shape
    ix = jnp.floor(x).astype(jnp.int32)[None]
    iy = jnp.floor(y).astype(jnp.int32)[None]
    iz = jnp.floor(z).astype(jnp.int32)[:, None, None]
    inside = (ix >= 0) & (ix < shape[0]) & (iy >= 0) & (iy < shape[1]) & (iz >= 0) & (iz < shape[2])
    values = volume[
        jnp.clip(ix, 0, shape[0] - 1), jnp.clip(iy, 0, shape[1] - 1), jnp.clip(iz, 0, shape[2] - 1)
    ]
    return jnp.where(inside, values.astype(jnp.float32), pad)


def crop(state: MapState, pose: Pose, grid: GridSpec, spec: CropSpec = CropSpec()) -> Crops:
    """Egocentric crops of the maps for the policy, rotated to the heading (any yaw).

    The sample lattice is centred on the UAV position (continuous), so with APEX's map (centred
    on the start, whole-voxel moves, cardinal headings) samples fall on voxel centres and the
    crops are exact rotations of the map. Outside the grid: -1 (attr), -1 (expl), +1 (obst:
    outside counts as blocked). Shapes (defaults): (10, 20, 20), (10, 20, 20), (4, 8, 8).
    """
    return _crop_jit(Pose(*map(jnp.asarray, pose)), state, grid, spec)


@functools.partial(jax.jit, static_argnums=(2, 3))
def _crop_jit(pose: Pose, state: MapState, grid: GridSpec, spec: CropSpec) -> Crops:
    cells = geometry.world_to_grid(jnp.asarray(pose.position, jnp.float32), grid)
    cells = jnp.where(jnp.isfinite(cells), cells, -1e6)
    yaw = jnp.where(jnp.isfinite(pose.yaw), pose.yaw, 0.0)
    big = functools.partial(
        _crop_volume,
        origin_cells=cells,
        yaw=yaw,
        side=spec.attr_side,
        levels=spec.attr_levels,
        pad=-1.0,
    )
    small = functools.partial(
        _crop_volume,
        origin_cells=cells,
        yaw=yaw,
        side=spec.obst_side,
        levels=spec.obst_levels,
        pad=1.0,
    )
    return Crops(attr=big(state.attr), expl=big(state.expl), obst=small(state.obst))
