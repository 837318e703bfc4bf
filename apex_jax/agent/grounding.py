"""Target Grounding Module in the simulator (the paper's section "Target Grounding Module").

The paper runs an open-vocabulary detector GD(O_t, D) on every RGB frame (eq. `groundingdino`),
accepts the target when the highest box confidence exceeds a threshold, and computes the target's
3D world position with the Reconstruction Projector RP. In the simulator the rendered label image
stands in for the RGB frame, so the detector is a model:

- candidate pixels: label == target class and a valid planar depth (`geometry.valid_depth` hit:
  finite, 0 < d < camera.max_depth). NaN, inf, zero, negative and no-return pixels never count.
- one box per image: the bounding box of all candidate pixels. Instances are *not* separated
  (two cars in view give one box spanning both, and `point` is the mean of both); with GD's
  highest-confidence rule the paper also acts on a single box per frame.
- the authors' filters: box threshold 0.3, boxes under 20 x 20 px of their 512 x 512 images
  dropped (scaled here to the image width).
- confidence = (1 - exp(-pixels / (area_scale * H * W))) * clip(1 - mean_depth / max_range, 0, 1):
  it rises with the target's apparent size and falls with its distance (`detection_confidence`).
- `point`: RP, the mean of the back-projected (`geometry.backproject`) candidate pixels, in the
  frame of the pose (the scene / world frame, metres).

Everything is a pure function of one environment's frame with static configuration: jittable and
vmappable (`jax.vmap(detect, ...)` over frames, classes and poses).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from apex_jax.checks import as_array, check_array
from apex_jax.geometry import Camera, Pose, backproject


@dataclasses.dataclass(frozen=True)
class DetectorParams:
    """Static configuration of the simulated detector (hashable: pass as a static argument).

    box_threshold: a detection needs confidence >= this (APEX's GroundingDINO box threshold 0.3).
    min_box_fraction: a box must be at least ceil(min_box_fraction * W) pixels tall and wide
        (W = image width). APEX drops boxes under 20 x 20 px of 512 x 512 images: 20 / 512, i.e.
        3 px at W = 64, 10 px at 256, 20 px at 512.
    area_scale: the pixel term of the confidence is 1 - exp(-pixels / (area_scale * H * W)), a
        fraction of the image area so that the model does not depend on the resolution. 0.005
        is 20.5 px of 64 x 64 (328 px of 256 x 256): 15 px at 40 m already pass the
        threshold, a few dozen pixels give a pixel term of 0.7-0.9.
    max_range: metres; the distance term 1 - mean_depth / max_range falls linearly to 0 here.
        100 m is the training camera's range (`EnvConfig`). With the 0.3 threshold no target
        beyond 70 m is accepted, however large, and a target 10-40 m away covering a few dozen
        pixels of a 64 x 64 frame is (e.g. 24 px at 40 m: 0.69 * 0.6 = 0.41), while a far tiny
        one is not (9 px at 60 m: 0.36 * 0.4 = 0.14). This mimics GroundingDINO losing small,
        distant objects on aerial views without modelling texture.
    """

    box_threshold: float = 0.3
    min_box_fraction: float = 20.0 / 512.0
    area_scale: float = 0.005
    max_range: float = 100.0

    def __post_init__(self):
        if not 0.0 <= self.box_threshold <= 1.0:
            raise ValueError(f"box_threshold must be in [0, 1], got {self.box_threshold!r}")
        if not 0.0 <= self.min_box_fraction <= 1.0:
            raise ValueError(f"min_box_fraction must be in [0, 1], got {self.min_box_fraction!r}")
        if not (math.isfinite(self.area_scale) and self.area_scale > 0.0):
            raise ValueError(f"area_scale must be finite and > 0, got {self.area_scale!r}")
        if not (math.isfinite(self.max_range) and self.max_range > 0.0):
            raise ValueError(f"max_range must be finite and > 0, got {self.max_range!r}")

    def min_box_side(self, width: int) -> int:
        """Smallest accepted box side in pixels for an image `width` pixels wide (at least 1)."""
        # The tolerance keeps exact products (20/512 * 64 = 2.5 -> 3; * 512 = 20 -> 20) from
        # rounding up one pixel when the float product lands a hair above an integer.
        return max(1, math.ceil(self.min_box_fraction * width - 1e-9))


# Named default: a call in the signature would trip ruff's B008 (pyproject lists immutable calls).
DEFAULT_DETECTOR = DetectorParams()


class Detection(NamedTuple):
    """One frame's grounding result (all fields finite).

    found: bool[], the target is grounded (confidence >= box_threshold and the box is big enough).
    confidence: f32[] in [0, 1], of the candidate box (0 when no candidate pixel).
    box: i32[4] (row_min, col_min, row_max, col_max), inclusive pixel bounds of the candidate
        pixels; zeros when there are none. Reported also for a rejected candidate.
    pixels: i32[], number of candidate pixels.
    point: f32[3], RP estimate of the target (world frame, metres) when found; otherwise the
        camera position (with non-finite coordinates of a bad pose replaced by 0).
    """

    found: jax.Array
    confidence: jax.Array
    box: jax.Array
    pixels: jax.Array
    point: jax.Array


def detection_confidence(
    pixels: jax.Array, mean_depth: jax.Array, image_pixels: int, params: DetectorParams
) -> jax.Array:
    """Simulated detector confidence f32[...] in [0, 1] (the conf_j of the paper's eq.
    `groundingdino`, one box): (1 - exp(-pixels / (area_scale * image_pixels))) *
    clip(1 - mean_depth / max_range, 0, 1).

    pixels: [...] candidate pixel count; mean_depth: f32[...] their mean planar depth (metres);
    image_pixels: H * W. Zero pixels give 0 whatever the depth.
    """
    pixels = jnp.asarray(pixels, jnp.float32)
    size_term = 1.0 - jnp.exp(-pixels / (params.area_scale * image_pixels))
    range_term = jnp.clip(1.0 - jnp.asarray(mean_depth, jnp.float32) / params.max_range, 0.0, 1.0)
    return jnp.where(pixels > 0, size_term * range_term, 0.0).astype(jnp.float32)


def _bounds(any_along: jax.Array) -> tuple[jax.Array, jax.Array]:
    """First and last True index of a bool[N] (0, 0 when none)."""
    n = any_along.shape[0]
    first = jnp.argmax(any_along)
    last = n - 1 - jnp.argmax(any_along[::-1])
    has = jnp.any(any_along)
    return jnp.where(has, first, 0), jnp.where(has, last, 0)


def _detect_impl(labels, depth, target_class, pose, camera, params):
    points, valid = backproject(depth, pose, camera)
    # Air (0) is never an object, whatever a synthetic frame labels it.
    mask = valid & (labels.astype(jnp.int32) == target_class) & (target_class > 0)
    count = jnp.sum(mask, dtype=jnp.int32)
    denom = jnp.maximum(count, 1).astype(jnp.float32)
    mean_depth = jnp.sum(jnp.where(mask, depth, 0.0)) / denom
    point = jnp.sum(jnp.where(mask[..., None], points, 0.0), axis=(0, 1)) / denom

    row_min, row_max = _bounds(jnp.any(mask, axis=1))
    col_min, col_max = _bounds(jnp.any(mask, axis=0))
    box = jnp.stack([row_min, col_min, row_max, col_max]).astype(jnp.int32)
    side = params.min_box_side(camera.width)
    big_enough = (row_max - row_min + 1 >= side) & (col_max - col_min + 1 >= side)

    confidence = detection_confidence(count, mean_depth, camera.height * camera.width, params)
    found = (count > 0) & big_enough & (confidence >= params.box_threshold)
    # A bad pose has no valid pixel (backproject), so found is False; zeroing its non-finite
    # coordinates keeps the returned point finite.
    camera_position = jnp.where(jnp.isfinite(pose.position), pose.position, 0.0)
    return Detection(
        found=found,
        confidence=confidence,
        box=box,
        pixels=count,
        point=jnp.where(found, point, camera_position).astype(jnp.float32),
    )


_detect_jit = jax.jit(_detect_impl, static_argnames=("camera", "params"))


def detect(
    labels: jax.Array,
    depth: jax.Array,
    target_class: jax.Array | int,
    pose: Pose,
    camera: Camera,
    params: DetectorParams = DEFAULT_DETECTOR,
) -> Detection:
    """Ground the target in one frame: GD (eq. `groundingdino`, simulated) + RP (module docstring).

    labels: integer [H, W] class ids (u8 from `sim.render`; 0 = air / no return). depth: f32[H, W]
    planar metres (invalid pixels ignored). target_class: integer [] class id (`scenes.class_id`);
    0 or an id no pixel carries finds nothing. pose: the camera's `geometry.Pose` (position [3],
    yaw [], pitch []) in the scene frame. H, W = camera.height, camera.width.
    Returns a `Detection`. Arguments are checked eagerly (ValueError naming the argument); the
    computation is jitted once per (camera, params) and works under `jax.vmap` and `jax.jit`.
    """
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a geometry.Camera, got {type(camera).__name__}")
    if not isinstance(params, DetectorParams):
        raise ValueError(f"params must be a DetectorParams, got {type(params).__name__}")
    if not isinstance(pose, Pose):
        raise ValueError(f"pose must be a geometry.Pose (see make_pose), got {type(pose).__name__}")
    image = (camera.height, camera.width)
    labels, depth = as_array(labels), as_array(depth)
    target_class = as_array(target_class)
    pose = Pose(*map(as_array, pose))
    check_array("labels", labels, image, "i")
    check_array("depth", depth, image, "f")
    check_array("target_class", target_class, (), "i")
    check_array("pose.position", pose.position, (3,), "f")
    check_array("pose.yaw", pose.yaw, (), "f")
    check_array("pose.pitch", pose.pitch, (), "f")
    return _detect_jit(
        jnp.asarray(labels),
        jnp.asarray(depth, jnp.float32),
        jnp.asarray(target_class, jnp.int32),
        Pose(*(jnp.asarray(x, jnp.float32) for x in pose)),
        camera=camera,
        params=params,
    )
