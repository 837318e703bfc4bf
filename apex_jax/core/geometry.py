"""Camera, pose and voxel-grid geometry: the paper's Reconstruction Projector (RP, section 3.3).

Conventions (docs/architecture.md): world frame right-handed, metres, x east, y north, z up. The
body frame is x forward, y left, z up; the camera's optical axis is the body's +x. Image pixel (v,
u) is row v (down) and column u (right); pixel centres sit at (u + 0.5, v + 0.5). Depth is planar
(along the optical axis), as AirSim's DepthPlanar.

Everything here is a pure function of arrays that works for one camera; batch with `jax.vmap`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "DETECTOR_CAMERA",
    "EVAL_CAMERA",
    "MAP_GRID",
    "TRAIN_CAMERA",
    "backproject",
    "body_to_world_rotation",
    "Camera",
    "grid_box_interval",
    "GridSpec",
    "intrinsics",
    "make_pose",
    "pixel_rays",
    "Pose",
    "pose_is_finite",
    "project",
    "ravel_voxel",
    "segment_in_grid",
    "valid_depth",
    "voxel_center",
    "voxel_centers",
    "world_to_grid",
    "world_to_voxel",
]


class Pose(NamedTuple):
    """Camera pose in the world (or map) frame.

    position: f32[3] metres; yaw: f32[] radians, counter-clockwise from +x; pitch: f32[] radians,
    positive nose-up (a downward camera has pitch -pi/2). Build with `make_pose` to get arrays.
    """

    position: jax.Array
    yaw: jax.Array
    pitch: jax.Array


def make_pose(position, yaw, pitch=0.0) -> Pose:
    """Pose from array-likes; `pitch` broadcasts to `yaw`'s shape (batched poses vmap cleanly)."""
    yaw = jnp.asarray(yaw, jnp.float32)
    return Pose(
        jnp.asarray(position, jnp.float32),
        yaw,
        jnp.broadcast_to(jnp.asarray(pitch, jnp.float32), yaw.shape),
    )


@dataclasses.dataclass(frozen=True)
class Camera:
    """Pinhole depth camera (hashable: pass it as a static argument).

    width, height: image size in pixels (APEX trains on 64 x 64, evaluates on 256 x 256).
    fov_deg: horizontal field of view (APEX: 90). fx = fy = width / (2 tan(fov / 2)).
    max_depth: metres; a finite depth >= max_depth means "no return" (APEX ignores >= 250 m).
    """

    width: int = 64
    height: int = 64
    fov_deg: float = 90.0
    max_depth: float = 250.0

    @property
    def focal(self) -> float:
        return self.width / (2.0 * math.tan(math.radians(self.fov_deg) / 2.0))

    @property
    def principal_point(self) -> tuple[float, float]:
        """(cx, cy): the image centre, in pixels."""
        return self.width / 2.0, self.height / 2.0


TRAIN_CAMERA = Camera(width=64, height=64, fov_deg=90.0, max_depth=100.0)
"""APEX's training depth camera: 64 x 64, FOV 90; beyond 100 m no return (UAV-ON's clip)."""
EVAL_CAMERA = dataclasses.replace(TRAIN_CAMERA, width=256, height=256)
"""APEX's evaluation depth camera (the training one at 256 x 256)."""
DETECTOR_CAMERA = dataclasses.replace(TRAIN_CAMERA, width=512, height=512)
"""APEX's grounding frame: GroundingDINO reads 512 x 512 RGB (the authors' code)."""


@dataclasses.dataclass(frozen=True)
class GridSpec:
    """Axis-aligned voxel grid (hashable: pass it as a static argument).

    shape: (X, Y, Z) voxels. voxel_size: metres. origin: position of voxel (0, 0, 0)'s low corner.
    Voxel (i, j, k) covers [origin + i s, origin + (i + 1) s) on each axis. The default is APEX's
    200 x 200 x 50 m map at 5 m (40 x 40 x 10) centred on the episode start at the frame's origin,
    so the start lies on the corner shared by voxels 19..20, 19..20, 4..5 and floors to (20, 20, 5).
    Per-episode maps are expressed in this static frame: the caller subtracts the episode's start.
    """

    shape: tuple[int, int, int] = (40, 40, 10)
    voxel_size: float = 5.0
    origin: tuple[float, float, float] = (-100.0, -100.0, -25.0)

    @property
    def num_voxels(self) -> int:
        return self.shape[0] * self.shape[1] * self.shape[2]

    @property
    def extent(self) -> tuple[float, float, float]:
        """Size of the grid in metres along each axis."""
        x, y, z = self.shape
        return (x * self.voxel_size, y * self.voxel_size, z * self.voxel_size)


MAP_GRID = GridSpec()
"""APEX's episode map (the `GridSpec` default): the grid the env's maps, the task rules' map
region and the offline coverage flights all default to, one object."""


def intrinsics(camera: Camera) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) in pixels for the pinhole model of docs/architecture.md."""
    cx, cy = camera.principal_point
    return camera.focal, camera.focal, cx, cy


def pixel_rays(camera: Camera) -> jax.Array:
    """Body-frame ray per pixel, f32[H, W, 3], scaled so that its forward (x) component is 1.

    Planar depth d at pixel (v, u) back-projects to d * pixel_rays(camera)[v, u] (body frame).
    """
    fx, fy, cx, cy = intrinsics(camera)
    u = jnp.arange(camera.width, dtype=jnp.float32) + 0.5
    v = jnp.arange(camera.height, dtype=jnp.float32) + 0.5
    left = jnp.broadcast_to(-(u[None, :] - cx) / fx, (camera.height, camera.width))
    up = jnp.broadcast_to(-(v[:, None] - cy) / fy, (camera.height, camera.width))
    return jnp.stack([jnp.ones_like(left), left, up], axis=-1)


def body_to_world_rotation(pose: Pose) -> jax.Array:
    """Rotation f32[3, 3] taking body-frame vectors to the world: R = Rz(yaw) @ Ry(-pitch)."""
    cy, sy = jnp.cos(pose.yaw), jnp.sin(pose.yaw)
    cp, sp = jnp.cos(pose.pitch), jnp.sin(pose.pitch)
    zero, one = jnp.zeros_like(cy), jnp.ones_like(cy)
    yaw_rot = jnp.array([[cy, -sy, zero], [sy, cy, zero], [zero, zero, one]])
    pitch_rot = jnp.array([[cp, zero, -sp], [zero, one, zero], [sp, zero, cp]])
    return yaw_rot @ pitch_rot


def valid_depth(depth: jax.Array, camera: Camera) -> tuple[jax.Array, jax.Array]:
    """Classify planar depth pixels: (hit, no_return), both bool[H, W].

    hit: finite and 0 < depth < max_depth (a surface was seen). no_return: finite and
    depth >= max_depth (free space up to the sensor's range). NaN, inf, zero or negative: neither.
    """
    finite = jnp.isfinite(depth)
    return finite & (depth > 0) & (depth < camera.max_depth), finite & (depth >= camera.max_depth)


def backproject(depth: jax.Array, pose: Pose, camera: Camera) -> tuple[jax.Array, jax.Array]:
    """RP: planar depth f32[H, W] -> world points f32[H, W, 3] and validity bool[H, W].

    Valid pixels are `valid_depth`'s hits with a finite pose; invalid pixels return the camera
    position (finite when the pose is) so that nothing downstream sees NaN.
    """
    hit, _ = valid_depth(depth, camera)
    hit = hit & pose_is_finite(pose)
    rotation = body_to_world_rotation(pose)
    safe_depth = jnp.where(hit, depth, 0.0)
    body = safe_depth[..., None] * pixel_rays(camera)
    points = body @ rotation.T + pose.position
    return jnp.where(hit[..., None], points, pose.position), hit


def project(points: jax.Array, pose: Pose, camera: Camera) -> tuple[jax.Array, jax.Array]:
    """Inverse of RP: world points f32[..., 3] -> pixel coordinates f32[..., 2] as (u, v) in
    continuous pixel units (pixel (v, u)'s centre is (u + 0.5, v + 0.5)) and planar depth f32[...].

    Points behind the camera get depth <= 0; their pixel coordinates are meaningless.
    """
    fx, fy, cx, cy = intrinsics(camera)
    body = (points - pose.position) @ body_to_world_rotation(pose)
    forward = body[..., 0]
    safe = jnp.where(jnp.abs(forward) > 1e-12, forward, 1e-12)
    u = cx - fx * body[..., 1] / safe
    v = cy - fy * body[..., 2] / safe
    return jnp.stack([u, v], axis=-1), forward


def pose_is_finite(pose: Pose) -> jax.Array:
    """bool[]: every field of the pose is finite."""
    return jnp.all(jnp.isfinite(pose.position)) & jnp.isfinite(pose.yaw) & jnp.isfinite(pose.pitch)


def world_to_grid(points: jax.Array, grid: GridSpec) -> jax.Array:
    """Continuous grid coordinates f32[..., 3]: voxel (i, j, k) spans [i, i + 1) on each axis."""
    return (points - jnp.asarray(grid.origin, jnp.float32)) / grid.voxel_size


def world_to_voxel(points: jax.Array, grid: GridSpec) -> tuple[jax.Array, jax.Array]:
    """Voxel index i32[..., 3] containing each point, and whether it lies inside the grid bool[...].

    Non-finite points are outside; their index is 0.
    """
    coords = world_to_grid(points, grid)
    finite = jnp.all(jnp.isfinite(coords), axis=-1)
    ijk = jnp.floor(jnp.where(finite[..., None], coords, 0.0))
    inside = finite & jnp.all((ijk >= 0) & (ijk < jnp.asarray(grid.shape)), axis=-1)
    return jnp.clip(ijk, -1, jnp.asarray(grid.shape)).astype(jnp.int32), inside


def voxel_center(ijk: jax.Array, grid: GridSpec) -> jax.Array:
    """World position f32[..., 3] of the centre of voxel ijk i32[..., 3]."""
    return jnp.asarray(grid.origin, jnp.float32) + (ijk.astype(jnp.float32) + 0.5) * grid.voxel_size


def voxel_centers(grid: GridSpec) -> jax.Array:
    """World positions f32[X, Y, Z, 3] of every voxel centre."""
    ijk = jnp.stack(jnp.meshgrid(*(jnp.arange(n) for n in grid.shape), indexing="ij"), axis=-1)
    return voxel_center(ijk, grid)


def ravel_voxel(ijk: jax.Array, grid: GridSpec) -> jax.Array:
    """Flat index i32[...] of voxel ijk i32[..., 3] in a C-ordered [X, Y, Z] array."""
    _, ny, nz = grid.shape
    return (ijk[..., 0] * ny + ijk[..., 1]) * nz + ijk[..., 2]


def segment_in_grid(origins: jax.Array, ends: jax.Array, grid: GridSpec):
    """(start, direction) of segments in continuous grid coordinates, f32[..., 3] each.

    The direction is scaled from the world difference, not taken as a difference of converted
    points: compilers may fuse the two conversions differently (FMA contraction), which would
    give an axis-aligned segment a tiny spurious slope.
    """
    return world_to_grid(origins, grid), (ends - origins) / grid.voxel_size


def grid_box_interval(p0: jax.Array, d: jax.Array, grid: GridSpec) -> tuple[jax.Array, jax.Array]:
    """Slab test: the parameters (t_lo, t_hi) f32[...] between which p0 + t d (grid coordinates,
    f32[..., 3]) lies inside the grid box [0, shape]; empty when t_lo > t_hi. An axis the ray
    does not move along admits every t (p0 inside that slab) or none."""
    size = jnp.asarray(grid.shape, jnp.float32)
    moving = d != 0
    safe_d = jnp.where(moving, d, 1.0)
    t_a = (0.0 - p0) / safe_d
    t_b = (size - p0) / safe_d
    in_slab = (p0 >= 0) & (p0 <= size)
    t_lo = jnp.where(moving, jnp.minimum(t_a, t_b), jnp.where(in_slab, -jnp.inf, jnp.inf))
    t_hi = jnp.where(moving, jnp.maximum(t_a, t_b), jnp.where(in_slab, jnp.inf, -jnp.inf))
    return jnp.max(t_lo, axis=-1), jnp.min(t_hi, axis=-1)
