"""The stand-in for the paper's Target Grounding Module (sec. 3.4: GD + RP), one error model.

The paper runs GroundingDINO, GD(O_t, D), on every RGB frame with the goal description D,
accepts the best box whose confidence exceeds the box threshold (0.3; text threshold 0.7; boxes
under 20 x 20 px of the 512 x 512 frames dropped), and the Reconstruction Projector RP
back-projects it to a 3D world point. Here the rendered label, instance and depth images stand
in for the RGB frame and the detector is an error model (every effect a `DetectorParams`
field; `docs/perception.md` has the sources of the defaults):

- candidates: the objects (class, instance value >= 1) in view of the goal category and of its
  look-alike categories (`LOOKALIKES`), counted over valid-depth pixels only
  (`geometry.valid_depth` hits with a finite pose: NaN, inf, zero, negative and no-return pixels
  never count); the `max_candidates` largest by pixel count, one box each (two cars in view are
  two boxes). Per candidate: the inclusive pixel bounding box, pixel count, mean planar depth
  and RP point (mean of its back-projected pixels, world frame).
- box confidence = quality * range term, quality = size term * occlusion term (+ per-frame
  noise, clipped to [0, 1]): it rises with the candidate's share of the image, falls when fewer
  pixels are visible than the category's smallest silhouette would give at that depth
  (`silhouette_areas`, from the scene templates: an occlusion / truncation proxy), and falls
  linearly with distance to 0 at `max_range`; with quality <= 1 nothing beyond
  0.7 * max_range (70 m) reaches the 0.3 threshold.
- misses: a candidate is not reported with probability miss_floor + miss_scale
  (1 - c)^miss_power, c its noise-free confidence (small / far objects are missed more).
- text score from the relation to the description: the goal category with the description's
  colour (or none named) high, the same category in another colour low unless a persistent
  per-instance confusion draw (or a rare per-frame one) makes it look like the goal, look-alike
  categories lower still with rarer confusions.
- acceptance: reported, box confidence >= box_threshold, text >= text_threshold, both box sides
  >= `min_box_side(W)`; of the accepted ones the highest box confidence wins (ties: the larger
  candidate).

Keys: `key` seeds the per-frame effects (box noise, misses, text jitter, per-frame confusions),
`identity_key` (one per episode) the persistent per-instance ones (None: drawn from `key`, anew
each frame); both None: the noise-free detector (no misses, no noise, text scores at their
centres). Everything is a pure function of one frame with static configuration: jittable and
vmappable (`jax.vmap(detect, ...)` over frames, goals, poses and keys).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core.checks import as_array, check_array, check_fields, check_key, check_pose
from apex_jax.core.geometry import (
    Camera,
    Pose,
    body_to_world_rotation,
    pixel_rays,
    pose_is_finite,
    valid_depth,
)
from apex_jax.sim import scenes
from apex_jax.sim.perception.draws import box_muller, score_noise, uniform_blocks
from apex_jax.sim.perception.objects import (
    DISTRACTOR,
    GOAL,
    NUM_CLASSES,
    NUM_COLOURS,
    NUM_INSTANCE_VALUES,
    OTHER,
    colour_compatible,
    instance_colours,
)

LOOKALIKE = OTHER
"""Relation code of a candidate of a look-alike category (`objects.OTHER`)."""

_IDENTITY_TAG, _FRAME_TAG = 0x6D1, 0x6DF  # fold_in tags of this module's two keys

LOOKALIKES: dict[str, tuple[str, ...]] = {
    # Vehicles: from a UAV all are boxy, wheeled or hulled shapes on a flat surface; "car" and
    # "bus" share the vehicle concept, a small boat's hull reads as a car roof on water.
    "car": ("bus", "boat"),
    "bus": ("car",),
    "boat": ("car",),
    # Fabric canopies of similar size at recreation sites: a pitched tent and a beach umbrella.
    "tent": ("umbrella",),
    "umbrella": ("tent",),
    # Slatted outdoor seating of about 2 x 0.8 m.
    "bench": ("picnic table", "beach chair"),
    "picnic table": ("bench", "beach chair"),
    "beach chair": ("bench", "picnic table"),
    # Low rectangular basins and the play area they sit in.
    "sandbox": ("pool", "playground"),
    "pool": ("sandbox", "fountain"),
    "playground": ("sandbox",),
    "fountain": ("pool",),
    # Lamp posts and campfires have no look-alike among the scene classes.
    "lamp post": (),
    "campfire": (),
}
"""Goal category -> categories GD may take for it (candidates with the look-alike text score)."""

MAX_LOOKALIKES = max(len(v) for v in LOOKALIKES.values())


@functools.lru_cache(maxsize=1)
def _lookalike_ids() -> np.ndarray:
    table = np.zeros((NUM_CLASSES, MAX_LOOKALIKES), np.int32)  # 0 (air) pads: never an object
    for goal, others in LOOKALIKES.items():
        for j, other in enumerate(others):
            table[scenes.class_id(goal), j] = scenes.class_id(other)
    table.setflags(write=False)
    return table


def lookalike_ids() -> np.ndarray:
    """i32[C, MAX_LOOKALIKES]: row g lists the look-alike class ids of class g (0 pads)."""
    return _lookalike_ids().copy()


def _union_area(rects: list[tuple[float, float, float, float]]) -> float:
    """Exact area of a union of axis-aligned rectangles (a0, b0, a1, b1), by coordinate
    compression."""
    xs = sorted({r[0] for r in rects} | {r[2] for r in rects})
    ys = sorted({r[1] for r in rects} | {r[3] for r in rects})
    area = 0.0
    for x0, x1 in zip(xs[:-1], xs[1:], strict=True):
        for y0, y1 in zip(ys[:-1], ys[1:], strict=True):
            cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            if any(r[0] <= cx < r[2] and r[1] <= cy < r[3] for r in rects):
                area += (x1 - x0) * (y1 - y0)
    return area


@functools.lru_cache(maxsize=1)
def _silhouettes() -> np.ndarray:
    areas = np.zeros(NUM_CLASSES, np.float32)
    for name, parts in scenes.TEMPLATES.items():
        boxes = [p[1:] for p in parts]  # (u0, v0, z0, u1, v1, z1)
        views = []
        for a, b in ((1, 2), (0, 2), (0, 1)):  # seen along u (front), v (side), z (top)
            views.append(_union_area([(q[a], q[b], q[a + 3], q[b + 3]) for q in boxes]))
        areas[scenes.class_id(name)] = min(views)
    areas.setflags(write=False)
    return areas


def silhouette_areas() -> np.ndarray:
    """f32[C]: each category's smallest silhouette (m^2) over the front, side and top views of
    its `scenes.TEMPLATES` shape (car 3.0: 2 x 1.5 m front; tent 4.4; umbrella 2.25). 0 for
    classes without a template (no occlusion proxy: pools are painted into the ground)."""
    return _silhouettes().copy()


@dataclasses.dataclass(frozen=True)
class DetectorParams:
    """Static configuration of the simulated GD (hashable: a static argument). Sources of the
    defaults in `docs/perception.md`; "assumption" marks values no measurement pins down.

    box_threshold, text_threshold: APEX's GroundingDINO thresholds (0.3, 0.7; sec. 3.4).
    min_box_fraction: boxes need both sides >= ceil(min_box_fraction * W) px; APEX drops boxes
        under 20 x 20 px of 512 x 512 frames: 20 / 512 (3 px at W = 64, 10 at 256, 20 at 512).
    max_candidates: boxes considered per frame (static; the largest objects), 8.
    area_scale: size term 1 - exp(-f / area_scale), f = pixels / (H W) (resolution-independent);
        0.0008: an umbrella 20 m away (~0.26 % of the frame) gets 0.96, an 8 x 8 px blob of a
        256 x 256 frame (0.1 %) 0.71 (calibrated to the benchmark's 10-20 m requirement; COCO
        APs of GroundingDINO are far below its APl, so smaller objects are penalised hard).
    occlusion_full: occlusion term min(1, v / occlusion_full), v = pixels / expected pixels of
        the category's smallest silhouette at the candidate's mean depth (0.8: 20 % slack for
        pixel quantisation; assumption).
    max_range: metres; range term clip(1 - depth / max_range, 0, 1) (100 m, the camera range).
    box_noise: std of the per-frame noise added to quality (0.08, assumption).
    miss_floor, miss_scale, miss_power: miss probability
        miss_floor + miss_scale (1 - c)^miss_power, c the noise-free confidence (0.01, 0.99, 4:
        ~1 % of clear views, ~7 % at c = 0.5, ~25 % near the threshold; assumption shaped after
        GroundingDINO's AR_small 0.40 vs AR_medium 0.66 in a COCO re-evaluation).
    text_goal, text_distractor, text_lookalike: text-score centres of the goal category with a
        fitting colour, of the same category in another colour, of a look-alike category
        (0.88, 0.45, 0.30; assumptions).
    text_identity_std, text_frame_std: persistent per-instance and per-frame text noise (0.03,
        0.04).
    distractor_confusion_prob, distractor_frame_prob: chance that a distractor gets goal-like
        text persistently for the episode / in one frame (0.03, 0.005: the benchmark's "a few %
        of distractors consistently"; zero-shot GroundingDINO-T picks the right referent of
        RefCOCO+ only ~52 % of the time at rank 1, so real confusion is larger).
    lookalike_confusion_prob, lookalike_frame_prob: the same for look-alikes (0.005, 0.001).
    """

    box_threshold: float = 0.3
    text_threshold: float = 0.7
    min_box_fraction: float = 20.0 / 512.0
    max_candidates: int = 8
    area_scale: float = 0.0008
    occlusion_full: float = 0.8
    max_range: float = 100.0
    box_noise: float = 0.08
    miss_floor: float = 0.01
    miss_scale: float = 0.99
    miss_power: float = 4.0
    text_goal: float = 0.88
    text_distractor: float = 0.45
    text_lookalike: float = 0.30
    text_identity_std: float = 0.03
    text_frame_std: float = 0.04
    distractor_confusion_prob: float = 0.03
    distractor_frame_prob: float = 0.005
    lookalike_confusion_prob: float = 0.005
    lookalike_frame_prob: float = 0.001

    def __post_init__(self):
        check_fields(
            self,
            (
                "box_threshold",
                "text_threshold",
                "min_box_fraction",
                "miss_floor",
                "miss_scale",
                "text_goal",
                "text_distractor",
                "text_lookalike",
                "distractor_confusion_prob",
                "distractor_frame_prob",
                "lookalike_confusion_prob",
                "lookalike_frame_prob",
            ),
            high=1.0,
        )
        check_fields(self, ("area_scale", "occlusion_full", "max_range", "miss_power"), above=True)
        check_fields(self, ("box_noise", "text_identity_std", "text_frame_std"))
        if self.miss_floor + self.miss_scale > 1.0:
            raise ValueError(
                f"miss_floor + miss_scale must be <= 1, got {self.miss_floor!r} + "
                f"{self.miss_scale!r}"
            )
        if (
            not isinstance(self.max_candidates, int)
            or isinstance(self.max_candidates, bool)
            or self.max_candidates < 1
        ):
            raise ValueError(f"max_candidates must be a positive int, got {self.max_candidates!r}")

    @classmethod
    def exact(cls) -> DetectorParams:
        """Every random effect off (no misses, no noise, no confusions) whatever the keys."""
        return cls(
            box_noise=0.0,
            miss_floor=0.0,
            miss_scale=0.0,
            text_identity_std=0.0,
            text_frame_std=0.0,
            distractor_confusion_prob=0.0,
            distractor_frame_prob=0.0,
            lookalike_confusion_prob=0.0,
            lookalike_frame_prob=0.0,
        )

    def min_box_side(self, width: int) -> int:
        """Smallest accepted box side in pixels for an image `width` pixels wide (at least 1)."""
        # The tolerance keeps exact products (20/512 * 64 = 2.5 -> 3; * 512 = 20 -> 20) from
        # rounding up one pixel when the float product lands a hair above an integer.
        return max(1, math.ceil(self.min_box_fraction * width - 1e-9))


def suite_detector(params: DetectorParams, confirm_box: float) -> DetectorParams:
    """`params` for a task suite whose goals are confirmed only on boxes with both sides at least
    `confirm_box` of the frame's width (`sim.tasks.TaskConfig.confirm_box`; apex-v2: 30 px of
    512, where the paper's GD takes 20, sec. 3.4): `min_box_fraction` raised to it, `params`
    itself when it is not larger."""
    if confirm_box <= params.min_box_fraction:
        return params
    return dataclasses.replace(params, min_box_fraction=float(confirm_box))


# Named default: a call in the signature would trip ruff's B008 (pyproject lists immutable calls).
DEFAULT_DETECTOR = DetectorParams()


class Detection(NamedTuple):
    """One frame's grounding result (all fields finite).

    found: bool[], a candidate was accepted.
    confidence, text_score: f32[] in [0, 1], of the accepted candidate (0 when none).
    box: i32[4] (row_min, col_min, row_max, col_max), inclusive pixel bounds of its valid pixels
        (zeros when none). pixels: i32[], its valid pixel count (0 when none).
    point: f32[3], RP estimate (world frame, metres) when found; otherwise the camera position
        (non-finite coordinates of a bad pose replaced by 0).
    class_id, instance: i32[], the accepted object's class id and instance value (0 when none).
    """

    found: jax.Array
    confidence: jax.Array
    text_score: jax.Array
    box: jax.Array
    pixels: jax.Array
    point: jax.Array
    class_id: jax.Array
    instance: jax.Array


class Candidates(NamedTuple):
    """Every box GD considered in one frame, each field [M, ...] with M = max_candidates,
    ordered by pixel count (descending), then the goal category before its look-alikes (in
    `LOOKALIKES` order), then by instance value.

    valid: bool[M] (false for padding; its other fields are 0). class_id, instance, colour:
    i32[M]. relation: i32[M], `GOAL`, `DISTRACTOR` or `LOOKALIKE`. pixels: i32[M] valid pixels.
    box: i32[M, 4] as `Detection.box`. mean_depth: f32[M] metres. point: f32[M, 3] RP point
    (world frame). confidence, text_score: f32[M] in [0, 1] (noise included). reported: bool[M],
    not missed. big_enough: bool[M], both box sides >= min_box_side. accepted: bool[M].
    """

    valid: jax.Array
    class_id: jax.Array
    instance: jax.Array
    colour: jax.Array
    relation: jax.Array
    pixels: jax.Array
    box: jax.Array
    mean_depth: jax.Array
    point: jax.Array
    confidence: jax.Array
    text_score: jax.Array
    reported: jax.Array
    big_enough: jax.Array
    accepted: jax.Array


def size_term(pixels: jax.Array, image_pixels: int, params: DetectorParams) -> jax.Array:
    """f32[...]: 1 - exp(-(pixels / image_pixels) / area_scale); 0 for no pixels."""
    fraction = jnp.asarray(pixels, jnp.float32) / image_pixels
    return (1.0 - jnp.exp(-fraction / params.area_scale)).astype(jnp.float32)


def expected_pixels(class_id: jax.Array, mean_depth: jax.Array, camera: Camera) -> jax.Array:
    """f32[...]: pixels the category's smallest silhouette (`silhouette_areas`, m^2) covers at
    planar depth mean_depth (metres): area * (focal / depth)^2; 0 for classes without one."""
    area = jnp.asarray(_silhouettes())[jnp.clip(class_id, 0, NUM_CLASSES - 1)]
    depth = jnp.maximum(jnp.asarray(mean_depth, jnp.float32), 1e-3)
    return (area * (camera.focal / depth) ** 2).astype(jnp.float32)


def occlusion_term(pixels: jax.Array, expected: jax.Array, params: DetectorParams) -> jax.Array:
    """f32[...]: min(1, (pixels / expected) / occlusion_full); 1 where nothing is expected."""
    visible = jnp.asarray(pixels, jnp.float32) / jnp.maximum(expected, 1e-6)
    return jnp.where(expected > 0, jnp.minimum(1.0, visible / params.occlusion_full), 1.0)


def range_term(mean_depth: jax.Array, params: DetectorParams) -> jax.Array:
    """f32[...]: clip(1 - mean_depth / max_range, 0, 1)."""
    return jnp.clip(1.0 - jnp.asarray(mean_depth, jnp.float32) / params.max_range, 0.0, 1.0)


def detection_confidence(
    pixels: jax.Array,
    mean_depth: jax.Array,
    expected: jax.Array,
    image_pixels: int,
    params: DetectorParams,
) -> jax.Array:
    """Noise-free box confidence f32[...] in [0, 1] (the conf_j of the paper's GD, sec. 3.4):
    size_term * occlusion_term * range_term. pixels: valid pixel count; mean_depth: metres;
    expected: `expected_pixels`; image_pixels: H * W. Zero pixels give 0."""
    quality = size_term(pixels, image_pixels, params) * occlusion_term(pixels, expected, params)
    conf = quality * range_term(mean_depth, params)
    return jnp.where(jnp.asarray(pixels) > 0, conf, 0.0).astype(jnp.float32)


def miss_probability(confidence: jax.Array, params: DetectorParams) -> jax.Array:
    """f32[...]: chance GD does not report a box of noise-free confidence `confidence`."""
    c = jnp.clip(jnp.asarray(confidence, jnp.float32), 0.0, 1.0)
    return params.miss_floor + params.miss_scale * (1.0 - c) ** params.miss_power


def _bounds(any_along: jax.Array) -> tuple[jax.Array, jax.Array]:
    """First and last True index along the last axis of bool[..., N] (0, 0 when none)."""
    n = any_along.shape[-1]
    first = jnp.argmax(any_along, axis=-1)
    last = n - 1 - jnp.argmax(any_along[..., ::-1], axis=-1)
    has = jnp.any(any_along, axis=-1)
    return jnp.where(has, first, 0), jnp.where(has, last, 0)


def _text_scores(relation, persistent, frame, params: DetectorParams):
    """Text score f32[M] of candidates by relation. persistent: f32[3, M] uniforms of each
    candidate's object (a normal's pair, a confusion flag), frame: f32[3, M] per-frame ones; None
    turns that part off."""
    goal_like = relation == GOAL
    centre = jnp.where(relation == DISTRACTOR, params.text_distractor, params.text_lookalike)
    if persistent is None and frame is None:
        return jnp.where(goal_like, params.text_goal, centre).astype(jnp.float32)
    is_distractor = relation == DISTRACTOR
    offset, confused = score_noise(
        [
            (
                persistent,
                params.text_identity_std,
                jnp.where(
                    is_distractor,
                    params.distractor_confusion_prob,
                    params.lookalike_confusion_prob,
                ),
            ),
            (
                frame,
                params.text_frame_std,
                jnp.where(is_distractor, params.distractor_frame_prob, params.lookalike_frame_prob),
            ),
        ],
        flag_row=2,
    )
    base = jnp.where(goal_like | confused, params.text_goal, centre)
    return jnp.clip(base + offset, 0.0, 1.0).astype(jnp.float32)


def _candidates_impl(
    labels,
    instances,
    depth,
    colour_table,
    goal_class,
    goal_colour,
    pose,
    key,
    identity_key,
    camera: Camera,
    params: DetectorParams,
) -> Candidates:
    # Validity as in RP (`geometry.backproject`): a depth hit with a finite pose.
    hit = valid_depth(depth, camera)[0] & pose_is_finite(pose)
    lab, inst, _ = instance_colours(labels, instances, colour_table)
    goal_ok = (goal_class >= 1) & (goal_class < NUM_CLASSES)
    goal = jnp.where(goal_ok, goal_class, 0)
    # Candidate categories: slot 0 the goal's, slots 1.. its look-alikes (0 pads: air, never an
    # object). Objects are counted over slot * 256 + instance ids, (1 + MAX_LOOKALIKES) * 256
    # bins, by an integer scatter-add (no f32 atomics).
    slot_class = jnp.concatenate([goal[None], jnp.asarray(_lookalike_ids())[goal]])
    slot = jnp.full(lab.shape, -1, jnp.int32)
    for j in range(MAX_LOOKALIKES, -1, -1):
        slot = jnp.where((lab == slot_class[j]) & (lab > 0), j, slot)
    pixel_ok = hit & goal_ok & (slot >= 0) & (inst > 0)
    n_obj = (1 + MAX_LOOKALIKES) * NUM_INSTANCE_VALUES
    obj = jnp.where(pixel_ok, slot * NUM_INSTANCE_VALUES + inst, n_obj)
    counts = jnp.zeros(n_obj, jnp.int32).at[obj].add(1, mode="drop")
    m = params.max_candidates
    # top_k keeps the lower id first among equal counts: the goal category, then look-alikes
    # in table order, then by instance value.
    pixels, ids = jax.lax.top_k(counts, m)
    valid = pixels > 0
    masks = (obj[None] == ids[:, None, None]) & valid[:, None, None]
    denom = jnp.maximum(pixels, 1).astype(jnp.float32)
    # RP: the mean of the back-projected points is the back-projection of the mean body-frame
    # point d * (1, left(u), up(v)) (linear), so per candidate only the masked depth's row and
    # column sums are needed, not [M, H, W, 3] points.
    masked = jnp.where(masks, depth[None], 0.0)
    by_col, by_row = jnp.sum(masked, axis=1), jnp.sum(masked, axis=2)  # [M, W], [M, H]
    rays = pixel_rays(camera)
    depth_sum = jnp.sum(by_col, axis=-1)
    body = (
        jnp.stack(
            [
                depth_sum,
                jnp.sum(by_col * rays[0, :, 1], axis=-1),
                jnp.sum(by_row * rays[:, 0, 2], axis=-1),
            ],
            axis=-1,
        )
        / denom[:, None]
    )
    point = jnp.sum(body[:, None, :] * body_to_world_rotation(pose)[None], axis=-1)
    point = point + pose.position
    mean_depth = depth_sum / denom
    row_min, row_max = _bounds(jnp.any(masks, axis=2))
    col_min, col_max = _bounds(jnp.any(masks, axis=1))
    box = jnp.stack([row_min, col_min, row_max, col_max], axis=-1).astype(jnp.int32)
    side = params.min_box_side(camera.width)
    big_enough = valid & (row_max - row_min + 1 >= side) & (col_max - col_min + 1 >= side)

    class_id = jnp.where(valid, slot_class[ids // NUM_INSTANCE_VALUES], 0).astype(jnp.int32)
    instance = jnp.where(valid, ids % NUM_INSTANCE_VALUES, 0).astype(jnp.int32)
    colour = colour_table.astype(jnp.int32)[class_id, instance]
    colour = jnp.where(valid & (colour >= 0) & (colour < NUM_COLOURS), colour, 0)
    relation = jnp.where(
        class_id == goal,
        jnp.where(colour_compatible(colour, goal_colour), GOAL, DISTRACTOR),
        LOOKALIKE,
    )

    image_pixels = camera.height * camera.width
    expected = expected_pixels(class_id, mean_depth, camera)
    quality = size_term(pixels, image_pixels, params) * occlusion_term(pixels, expected, params)
    ranged = range_term(mean_depth, params)
    clean = jnp.where(valid, quality * ranged, 0.0)
    # Randomness: per-frame uniforms [6, M] (box noise, miss, text noise, text confusion) from
    # key; persistent uniforms [3, n_obj] indexed by object id (slot * 256 + instance: stable
    # for an episode, whose goal is fixed) from identity_key, or from key when it is None.
    persistent = frame = None
    if identity_key is not None:
        (table,) = uniform_blocks(identity_key, _IDENTITY_TAG, [(3, n_obj)])
        persistent = table[:, ids]
        if key is not None:
            (frame,) = uniform_blocks(key, _FRAME_TAG, [(6, m)])
    elif key is not None:
        table, frame = uniform_blocks(key, _FRAME_TAG, [(3, n_obj), (6, m)])
        persistent = table[:, ids]
    reported = valid
    if frame is not None:
        noise = params.box_noise * box_muller(frame[0], frame[1])
        quality = jnp.clip(quality + noise, 0.0, 1.0)
        reported = valid & (frame[2] >= miss_probability(clean, params))
    confidence = jnp.where(valid, quality * ranged, 0.0).astype(jnp.float32)
    text_frame = None if frame is None else frame[3:]
    text = jnp.where(valid, _text_scores(relation, persistent, text_frame, params), 0.0)
    accepted = (
        reported
        & big_enough
        & (confidence >= params.box_threshold)
        & (text >= params.text_threshold)
    )
    return Candidates(
        valid=valid,
        class_id=class_id,
        instance=instance,
        colour=colour,
        relation=jnp.where(valid, relation, 0).astype(jnp.int32),
        pixels=pixels,
        box=box,
        mean_depth=jnp.where(valid, mean_depth, 0.0).astype(jnp.float32),
        point=jnp.where(valid[:, None], point, 0.0).astype(jnp.float32),
        confidence=confidence,
        text_score=text,
        reported=reported,
        big_enough=big_enough,
        accepted=accepted,
    )


def _detect_impl(
    labels,
    instances,
    depth,
    colour_table,
    goal_class,
    goal_colour,
    pose,
    key,
    identity_key,
    camera: Camera,
    params: DetectorParams,
) -> Detection:
    cand = _candidates_impl(
        labels,
        instances,
        depth,
        colour_table,
        goal_class,
        goal_colour,
        pose,
        key,
        identity_key,
        camera,
        params,
    )
    # argmax returns the first maximum: among equal confidences the larger candidate wins.
    best = jnp.argmax(jnp.where(cand.accepted, cand.confidence, -1.0))
    found = cand.accepted[best]
    camera_position = jnp.where(jnp.isfinite(pose.position), pose.position, 0.0)

    def pick(x):
        return jnp.where(found, x[best], jnp.zeros_like(x[best]))

    return Detection(
        found=found,
        confidence=pick(cand.confidence),
        text_score=pick(cand.text_score),
        box=pick(cand.box),
        pixels=pick(cand.pixels),
        point=jnp.where(found, cand.point[best], camera_position).astype(jnp.float32),
        class_id=pick(cand.class_id),
        instance=pick(cand.instance),
    )


_candidates_jit = jax.jit(_candidates_impl, static_argnames=("camera", "params"))
_detect_jit = jax.jit(_detect_impl, static_argnames=("camera", "params"))


def _prepare(
    labels,
    instances,
    depth,
    colour_table,
    goal_class,
    goal_colour,
    pose,
    camera,
    key,
    params,
    identity_key,
):
    """Eager argument checks (ValueError naming the argument) and conversion to JAX arrays."""
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a geometry.Camera, got {type(camera).__name__}")
    if not isinstance(params, DetectorParams):
        raise ValueError(f"params must be a DetectorParams, got {type(params).__name__}")
    check_pose("pose", pose)
    image = (camera.height, camera.width)
    labels, instances, depth = as_array(labels), as_array(instances), as_array(depth)
    colour_table = as_array(colour_table)
    goal_class, goal_colour = as_array(goal_class), as_array(goal_colour)
    check_array("labels", labels, image, "i")
    check_array("instances", instances, image, "i")
    check_array("depth", depth, image, "f")
    check_array("colour_table", colour_table, (NUM_CLASSES, NUM_INSTANCE_VALUES), "i")
    check_array("goal_class", goal_class, (), "i")
    check_array("goal_colour", goal_colour, (), "i")
    check_key("key", key)
    check_key("identity_key", identity_key)
    return (
        jnp.asarray(labels),
        jnp.asarray(instances),
        jnp.asarray(depth, jnp.float32),
        jnp.asarray(colour_table),
        jnp.asarray(goal_class, jnp.int32),
        jnp.asarray(goal_colour, jnp.int32),
        Pose(*(jnp.asarray(x, jnp.float32) for x in pose)),
        key,
        identity_key,
    )


def candidates(
    labels: jax.Array,
    instances: jax.Array,
    depth: jax.Array,
    colour_table: jax.Array,
    goal_class: jax.typing.ArrayLike,
    goal_colour: jax.typing.ArrayLike,
    pose: Pose,
    camera: Camera,
    key: jax.Array | None,
    params: DetectorParams = DEFAULT_DETECTOR,
    identity_key: jax.Array | None = None,
) -> Candidates:
    """Every box the simulated GD considers in one frame (`Candidates`), before the pick of
    `detect`: for diagnostics and for measuring the error model. Arguments as `detect`."""
    args = _prepare(
        labels,
        instances,
        depth,
        colour_table,
        goal_class,
        goal_colour,
        pose,
        camera,
        key,
        params,
        identity_key,
    )
    return _candidates_jit(*args, camera=camera, params=params)


def detect(
    labels: jax.Array,
    instances: jax.Array,
    depth: jax.Array,
    colour_table: jax.Array,
    goal_class: jax.typing.ArrayLike,
    goal_colour: jax.typing.ArrayLike,
    pose: Pose,
    camera: Camera,
    key: jax.Array | None,
    params: DetectorParams = DEFAULT_DETECTOR,
    identity_key: jax.Array | None = None,
) -> Detection:
    """Ground the goal instance in one frame: GD + RP (paper sec. 3.4, simulated; module
    docstring).

    labels: integer [H, W] class ids (u8 from `sim.render`; 0 = air / no return). instances:
    integer [H, W], 1 + the object's index within its class (0 = no object). depth: float
    [H, W] planar metres (invalid pixels ignored). colour_table: integer [C, 256], colour id of
    (class, instance value). goal_class: integer [] class id (0 or an id no pixel carries finds
    nothing); goal_colour: integer [] colour id named by the description (0: none). pose: the
    camera's `geometry.Pose` (position [3], yaw [], pitch []) in the scene frame; H, W =
    camera.height, camera.width. key: per-frame PRNG key or None; identity_key: the episode's
    PRNG key for persistent per-instance effects (None: drawn from key); both None: noise-free.
    Returns a `Detection`. Arguments are checked eagerly (ValueError naming the argument); the
    computation is jitted once per (camera, params, which keys are given) and works under
    `jax.vmap` and `jax.jit`.
    """
    args = _prepare(
        labels,
        instances,
        depth,
        colour_table,
        goal_class,
        goal_colour,
        pose,
        camera,
        key,
        params,
        identity_key,
    )
    return _detect_jit(*args, camera=camera, params=params)


__all__ = [
    "Candidates",
    "DEFAULT_DETECTOR",
    "DISTRACTOR",
    "Detection",
    "DetectorParams",
    "GOAL",
    "LOOKALIKE",
    "LOOKALIKES",
    "MAX_LOOKALIKES",
    "candidates",
    "detect",
    "detection_confidence",
    "expected_pixels",
    "lookalike_ids",
    "miss_probability",
    "occlusion_term",
    "range_term",
    "silhouette_areas",
    "size_term",
    "suite_detector",
]
