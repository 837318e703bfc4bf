"""The stand-in for the paper's CAP (VLM relevance scores) and SEG (masks), one error model.

At evaluation, APEX asks a VLM (Qwen2.5-VL) which objects in view relate to the goal description
and how much (scores in [0.1, 1.0]), then Grounded-SAM gives one mask per listed caption, and the
attraction map takes per voxel the score of the mask with most pixels there (paper sec. 3.2).
In the simulator the renderer's label and instance images say exactly what each pixel shows; this
module turns them into the captions, scores and masks such models would produce, errors included
(every effect a `PerceptionParams` field; `docs/perception.md` has the numbers behind the
defaults):

- captions: one per (class, colour) group in view ("red tent" and "blue tent" are two captions,
  grass is one); air / no-return (label 0) and labels outside `CLASSES` never get one.
- scores: centred on the commonsense table `RELEVANCE` below (1.0 for the goal category itself,
  `DEFAULT_RELEVANCE` = 0.1, the VLM's floor, for unrelated classes); with noise on, captions that
  match the description are centred at `goal_mean` < 1, every score gets a persistent per-group
  offset (a VLM mis-scores the same object consistently) and a per-frame jitter, unrelated
  captions are sometimes scored high (spurious), and same-category captions whose colour
  contradicts the description sit at `distractor_score` but are sometimes confused with the goal.
- masks: per instance, all of its pixels vanish from its caption's mask with a probability that
  rises as its share of the image falls and its distance grows; boundary pixels drop out or the
  mask bleeds into 4-neighbours with small probabilities.

`perceive` is pure JAX (jit / vmap over frames, goals and keys; K = num_masks static). Keys:
`key` seeds the per-frame effects, `identity_key` (one per episode) the persistent ones; with both
None the model is noise-free (exact table, exact masks).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core.checks import as_array, check_array, check_fields, check_key
from apex_jax.sim.perception.draws import hashed_uniform, score_noise, uniform_blocks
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
from apex_jax.sim.scenes import CLASSES, class_id

DEFAULT_RELEVANCE = 0.1
"""Score of a class that the table does not relate to the target (the VLM's lowest score)."""

RELEVANCE: dict[str, dict[str, float]] = {
    # Vehicles live on roads and driveways, next to sidewalks, lamp posts and buildings.
    "car": {
        "road": 0.7,
        "driveway": 0.7,
        "bus": 0.5,
        "sidewalk": 0.4,
        "lamp post": 0.3,
        "house": 0.4,
        "building": 0.3,
        "roof": 0.3,
        "plaza": 0.2,
    },
    "bus": {
        "road": 0.8,
        "car": 0.6,
        "sidewalk": 0.4,
        "lamp post": 0.4,
        "building": 0.4,
        "bench": 0.3,
        "plaza": 0.2,
    },
    # Camping: tents are pitched under trees on grass, by a campfire and picnic tables.
    "tent": {
        "tree": 0.6,
        "campfire": 0.7,
        "picnic table": 0.5,
        "grass": 0.4,
        "dirt": 0.4,
        "bench": 0.2,
    },
    # The beach: umbrellas and beach chairs on sand by the water.
    "umbrella": {"sand": 0.8, "beach chair": 0.7, "water": 0.4, "boat": 0.3, "pier": 0.3},
    "beach chair": {"sand": 0.8, "umbrella": 0.8, "water": 0.4, "pier": 0.2, "boat": 0.2},
    # Children's play: playgrounds and sandboxes together, on sand or grass, near benches/homes.
    "playground": {
        "sandbox": 0.8,
        "sand": 0.5,
        "bench": 0.5,
        "grass": 0.4,
        "tree": 0.3,
        "picnic table": 0.3,
        "house": 0.2,
    },
    "sandbox": {
        "playground": 0.8,
        "sand": 0.5,
        "grass": 0.4,
        "bench": 0.4,
        "house": 0.3,
        "pool": 0.3,
        "fence": 0.3,
        "tree": 0.2,
    },
    # Street and park furniture.
    "bench": {
        "lamp post": 0.6,
        "sidewalk": 0.5,
        "plaza": 0.5,
        "fountain": 0.5,
        "tree": 0.4,
        "dirt": 0.4,
        "playground": 0.4,
        "picnic table": 0.4,
        "grass": 0.3,
        "water": 0.2,
    },
    "lamp post": {
        "sidewalk": 0.7,
        "road": 0.6,
        "plaza": 0.5,
        "bench": 0.4,
        "car": 0.3,
        "dirt": 0.3,
    },
    "fountain": {
        "plaza": 0.8,
        "bench": 0.6,
        "lamp post": 0.4,
        "tree": 0.3,
        "sidewalk": 0.3,
        "building": 0.3,
    },
    # On the water.
    "boat": {"water": 0.8, "pier": 0.7, "sand": 0.3, "umbrella": 0.2},
    # Gardens.
    "pool": {
        "house": 0.6,
        "roof": 0.5,
        "fence": 0.5,
        "grass": 0.4,
        "sandbox": 0.3,
        "driveway": 0.2,
        "tree": 0.2,
    },
    "picnic table": {
        "campfire": 0.6,
        "grass": 0.5,
        "tree": 0.5,
        "bench": 0.5,
        "tent": 0.5,
        "playground": 0.3,
        "dirt": 0.3,
    },
    "campfire": {"tent": 0.8, "picnic table": 0.6, "dirt": 0.5, "tree": 0.5, "grass": 0.3},
}
"""relevance[target][context class] in [0.1, 1.0]; unlisted classes score DEFAULT_RELEVANCE."""


NUM_GROUPS = NUM_CLASSES * NUM_COLOURS
"""Caption groups: group id = class id * NUM_COLOURS + colour id."""

_IDENTITY_TAG, _FRAME_TAG = 0x1D, 0xF4  # fold_in tags of this module's two keys


def relevance(target: str | int, context: str | int) -> float:
    """Score of seeing class `context` when looking for class `target` (names or ids)."""
    t = CLASSES[target] if isinstance(target, int | np.integer) else CLASSES[class_id(target)]
    c = CLASSES[context] if isinstance(context, int | np.integer) else CLASSES[class_id(context)]
    if t == c:
        return 1.0
    return float(RELEVANCE.get(t, {}).get(c, DEFAULT_RELEVANCE))


@functools.lru_cache(maxsize=1)
def _matrix() -> np.ndarray:
    m = np.full((NUM_CLASSES, NUM_CLASSES), DEFAULT_RELEVANCE, np.float32)
    np.fill_diagonal(m, 1.0)
    for target, row in RELEVANCE.items():
        for context, value in row.items():
            m[class_id(target), class_id(context)] = value
    m.setflags(write=False)
    return m


def relevance_matrix() -> np.ndarray:
    """f32[C, C] scores indexed [target_id, class_id], C = len(CLASSES).

    Row t: 1.0 at t, the table's values for t's contextual classes, 0.1 elsewhere (rows of
    classes that are not targets are 0.1 except their own 1.0). Column 0 (air) is never used:
    air gets no mask. A fresh writable copy.
    """
    return _matrix().copy()


@dataclasses.dataclass(frozen=True)
class PerceptionParams:
    """Error model of the simulated CAP + SEG (hashable: a static argument). Defaults and their
    sources: `docs/perception.md`; "assumption" marks values no measurement pins down.

    Scores (CAP). With noise on (any key given), a caption's score is
    clip(centre + identity offset + frame jitter, 0.1, 1), then raised to a spurious value if a
    spurious draw fires; centre is the table value, `goal_mean` for captions matching the
    description, `distractor_score` for same-category captions of a contradicting colour (or
    `goal_mean` when a confusion draw fires).
    goal_mean: centre of a matching caption's score (0.9, assumption: VLMs rarely give the exact
        target the maximum every time; the noise-free model gives 1.0).
    identity_std: std of the persistent per-(class, colour) offset, drawn once per identity_key
        (0.06, assumption: POPE (Li et al., 2023) finds hallucinations tied to image content and
        co-occurrence, i.e. repeatable, not white noise).
    frame_std: std of the per-frame jitter (0.05, assumption).
    spurious_prob, spurious_frame_prob: chance that a caption of another category than the
        goal's is scored high, persistently for the episode / in one frame (0.03 / 0.01,
        assumption; POPE finds LVLMs answer "yes" to absent objects, more for ones that
        co-occur with what is shown).
    spurious_min: a spurious score is uniform in [spurious_min, 1] (0.6).
    distractor_score: centre score of a same-category caption whose colour contradicts the
        description (0.6: a blue tent is strong context for a red tent but not the target;
        also the noise-free value).
    confusion_prob, confusion_frame_prob: chance that such a distractor is scored like the goal,
        persistently / in one frame (0.15 / 0.05; H-POPE (Pham & Schott, 2024) finds attribute
        hallucinations more frequent than existence ones; the values are assumptions).

    Masks (SEG), per instance (class, instance value >= 1) and per frame: the instance's pixels
    are dropped with probability 1 - (1 - p_size)(1 - p_far),
    p_size = mask_size_max / (1 + (f / mask_half_fraction) ** mask_size_slope) with f its pixel
    count / (H W) (resolution-independent), and
    p_far = mask_far_max * clip((d - mask_far_start) / (mask_far_end - mask_far_start), 0, 1)
    with d its mean depth (metres; invalid depth pixels count as mask_far_end).
    mask_size_max: 1.0. mask_half_fraction: 0.001 of the image (65 px of 256 x 256: COCO's
        "small" objects are < 32^2 px of ~640 x 480, 0.33 %, and a re-evaluation of
        GroundingDINO-T reports AR_small 0.40 vs AR_medium 0.66). mask_size_slope: 1.5
        (assumption). mask_far_start, mask_far_end, mask_far_max: 40 m, 120 m, 0.5 (assumption:
        haze and texture loss beyond what the pixel count captures).
    boundary_drop: a mask pixel with a 4-neighbour of another (label, instance) is dropped with
        this probability (0.15); boundary_bleed: a non-air pixel 4-adjacent to a mask joins it
        with this probability (0.10). HQ-SAM (Ke et al., 2023) reports SAM's coarse boundaries;
        the rates are assumptions.
    """

    goal_mean: float = 0.9
    identity_std: float = 0.06
    frame_std: float = 0.05
    spurious_prob: float = 0.03
    spurious_frame_prob: float = 0.01
    spurious_min: float = 0.6
    distractor_score: float = 0.6
    confusion_prob: float = 0.15
    confusion_frame_prob: float = 0.05
    mask_size_max: float = 1.0
    mask_half_fraction: float = 0.001
    mask_size_slope: float = 1.5
    mask_far_start: float = 40.0
    mask_far_end: float = 120.0
    mask_far_max: float = 0.5
    boundary_drop: float = 0.15
    boundary_bleed: float = 0.10

    def __post_init__(self):
        check_fields(
            self,
            (
                "goal_mean",
                "spurious_prob",
                "spurious_frame_prob",
                "spurious_min",
                "distractor_score",
                "confusion_prob",
                "confusion_frame_prob",
                "mask_size_max",
                "mask_far_max",
                "boundary_drop",
                "boundary_bleed",
            ),
            high=1.0,
        )
        check_fields(self, ("identity_std", "frame_std"))
        check_fields(self, ("mask_half_fraction", "mask_size_slope"), above=True)
        # Depth sums are integer decimetres; the far clip bounds them (2000 dm * 1M px < 2^31).
        if not (0.0 <= self.mask_far_start < self.mask_far_end <= 200.0):
            raise ValueError(
                "PerceptionParams needs 0 <= mask_far_start < mask_far_end <= 200 m, got "
                f"{self.mask_far_start!r}, {self.mask_far_end!r}"
            )

    @classmethod
    def exact(cls) -> PerceptionParams:
        """Every random effect off: the noise-free model whatever the keys (the table's scores,
        `distractor_score` for contradicting colours, exact masks)."""
        return cls(
            goal_mean=1.0,
            identity_std=0.0,
            frame_std=0.0,
            spurious_prob=0.0,
            spurious_frame_prob=0.0,
            confusion_prob=0.0,
            confusion_frame_prob=0.0,
            mask_size_max=0.0,
            mask_far_max=0.0,
            boundary_drop=0.0,
            boundary_bleed=0.0,
        )


# Named default: a call in the signature would trip ruff's B008 (pyproject lists immutable calls).
DEFAULT_PERCEPTION = PerceptionParams()


def _runtime_one(counts: jax.Array) -> jax.Array:
    """i32[] equal to 1 that XLA cannot constant-fold: 2 - (counts[0] >= 0) for non-negative
    pixel counts (the output of a scatter)."""
    return 2 - (counts[0] >= 0).astype(jnp.int32)


def _materialise(x: jax.Array, one: jax.Array) -> jax.Array:
    """Integer x divided by `_runtime_one` (= x). XLA's fusion treats division as expensive and
    does not duplicate it into consumers, so x is computed once instead of being re-derived
    inside every element of a K-fold consumer: on this project's CPU the noisy masks of a
    256 x 256 frame took ~40 ms without it, ~3 ms with it (K = 8)."""
    return jax.lax.div(x, one)


def _groups_relation(goal_class, goal_colour):
    """Relation to the description and table centre of every caption group, [NUM_GROUPS]."""
    g = jnp.arange(NUM_GROUPS, dtype=jnp.int32)
    cls, col = g // NUM_COLOURS, g % NUM_COLOURS
    same = cls == goal_class
    relation = jnp.where(
        same, jnp.where(colour_compatible(col, goal_colour), GOAL, DISTRACTOR), OTHER
    )
    # An out-of-table goal relates to nothing: row 0 (air) is 0.1 for every class.
    row = jnp.where((goal_class >= 0) & (goal_class < NUM_CLASSES), goal_class, 0)
    centre = jnp.asarray(_matrix())[row][cls]
    return relation, centre


_SCORE_DRAWS = 5  # per group: 2 for a normal, spurious flag, spurious value, confusion flag


def _scores(goal_class, goal_colour, persistent, frame, params: PerceptionParams):
    """Relevance score f32[NUM_GROUPS] of every caption group (module docstring). persistent,
    frame: f32[_SCORE_DRAWS, NUM_GROUPS] uniforms or None (that part off); the persistent ones
    are indexed by group id, so the same (class, colour) gets the same draws all episode."""
    relation, centre = _groups_relation(goal_class, goal_colour)
    if persistent is None and frame is None:
        return jnp.where(relation == DISTRACTOR, params.distractor_score, centre)
    parts = (
        (persistent, params.identity_std, params.spurious_prob, params.confusion_prob),
        (frame, params.frame_std, params.spurious_frame_prob, params.confusion_frame_prob),
    )
    offset, confused = score_noise([(u, std, p) for u, std, _, p in parts], flag_row=4)
    spurious = jnp.zeros(NUM_GROUPS, bool)
    spurious_value = jnp.zeros(NUM_GROUPS)
    for u, _, p_spurious, _ in parts:
        if u is None:
            continue
        fires = u[2] < p_spurious
        value = params.spurious_min + (1.0 - params.spurious_min) * u[3]
        spurious_value = jnp.where(fires, jnp.maximum(spurious_value, value), spurious_value)
        spurious = spurious | fires
    goal_like = (relation == GOAL) | ((relation == DISTRACTOR) & confused)
    base = jnp.where(
        goal_like,
        params.goal_mean,
        jnp.where(relation == DISTRACTOR, params.distractor_score, centre),
    )
    score = base + offset
    score = jnp.where(spurious & (relation == OTHER), jnp.maximum(score, spurious_value), score)
    return jnp.clip(score, DEFAULT_RELEVANCE, 1.0)


def mask_drop_probability(
    fraction: jax.Array, mean_depth: jax.Array, params: PerceptionParams
) -> jax.Array:
    """SEG's chance f32[...] of losing a whole instance: 1 - (1 - p_size)(1 - p_far) with
    p_size from the instance's share `fraction` of the image (pixels / (H W)) and p_far from its
    mean depth in metres (`PerceptionParams`). Zero-pixel instances get p_size = mask_size_max.
    """
    ratio = jnp.asarray(fraction, jnp.float32) / params.mask_half_fraction
    p_size = params.mask_size_max / (1.0 + ratio**params.mask_size_slope)
    span = params.mask_far_end - params.mask_far_start
    far = jnp.clip((jnp.asarray(mean_depth, jnp.float32) - params.mask_far_start) / span, 0, 1)
    p_far = params.mask_far_max * far
    return 1.0 - (1.0 - p_size) * (1.0 - p_far)


def _shift(x, dr: int, dc: int, fill):
    """x shifted so that out[r, c] = x[r + dr, c + dc] (fill outside the image)."""
    h, w = x.shape[-2:]
    pad = [(0, 0)] * (x.ndim - 2) + [(max(-dr, 0), max(dr, 0)), (max(-dc, 0), max(dc, 0))]
    padded = jnp.pad(x, pad, constant_values=fill)
    r0, c0 = max(dr, 0), max(dc, 0)
    return padded[..., r0 : r0 + h, c0 : c0 + w]


_NEIGHBOURS = ((-1, 0), (1, 0), (0, -1), (0, 1))


def boundary_pixels(labels: jax.Array, instances: jax.Array) -> jax.Array:
    """bool[H, W]: pixels with a 4-neighbour inside the image of another (label, instance).

    labels, instances: non-negative integer [H, W] (as `instance_colours` returns them).
    """
    ident = labels.astype(jnp.int32) * NUM_INSTANCE_VALUES + instances.astype(jnp.int32)
    out = jnp.zeros(ident.shape, bool)
    for dr, dc in _NEIGHBOURS:
        # -1 marks neighbours outside the image: the image border is no boundary.
        shifted = _shift(ident, dr, dc, -1)
        out = out | ((shifted != ident) & (shifted >= 0))
    return out


def _perceive_impl(
    labels,
    instances,
    depth,
    colour_table,
    goal_class,
    goal_colour,
    key,
    identity_key,
    num_masks: int,
    params: PerceptionParams,
):
    h, w = labels.shape
    lab, inst, colour = instance_colours(labels, instances, colour_table)
    known = lab > 0
    group = jnp.where(known, lab * NUM_COLOURS + colour, NUM_GROUPS)  # out of range: dropped
    counts = jnp.zeros(NUM_GROUPS, jnp.int32).at[group].add(1, mode="drop")
    n_inst = NUM_CLASSES * NUM_INSTANCE_VALUES
    score_shape = (_SCORE_DRAWS, NUM_GROUPS)
    # Per frame: score draws and two hash seeds (instances; pixels), so that per-instance and
    # per-pixel draws cost integer hashing instead of threefry over [C * 256] or [H, W].
    frame_shapes = [score_shape, (2, 2)] if key is not None else []
    persistent = frame = None
    if identity_key is not None:
        (persistent,) = uniform_blocks(identity_key, _IDENTITY_TAG, [score_shape])
        if key is not None:
            frame, seeds = uniform_blocks(key, _FRAME_TAG, frame_shapes)
    elif key is not None:  # the persistent draws come from the frame key: anew each frame
        persistent, frame, seeds = uniform_blocks(key, _FRAME_TAG, [score_shape, *frame_shapes])
    scores = _scores(goal_class, goal_colour, persistent, frame, params)
    # The VLM lists the captions it scores highest; ties by pixel count, then by group id
    # (top_k keeps the lower index first among equal keys).
    level = jnp.round(scores * 100.0).astype(jnp.int32)
    order_key = jnp.where(counts > 0, level * (h * w + 1) + counts, -1)
    k = min(num_masks, NUM_GROUPS)
    _, ids = jax.lax.top_k(order_key, k)
    valid = counts[ids] > 0
    if num_masks > k:
        ids = jnp.concatenate([ids, jnp.zeros(num_masks - k, ids.dtype)])
        valid = jnp.concatenate([valid, jnp.zeros(num_masks - k, bool)])
    out_scores = jnp.where(valid, scores[ids], DEFAULT_RELEVANCE).astype(jnp.float32)
    # Per pixel, the slot of its caption (-1: none); masks are slot == k.
    slot = jnp.full((h, w), -1, jnp.int32)
    for j in range(num_masks - 1, -1, -1):
        slot = jnp.where(valid[j] & (group == ids[j]), j, slot)
    slots = jnp.arange(num_masks, dtype=jnp.int32)[:, None, None]
    if key is None:
        return slot[None] == slots, out_scores

    # Per-instance statistics by integer scatter-add (no f32 atomics): pixel count and the sum
    # of depths in decimetres (invalid or far depths count as mask_far_end).
    obj = jnp.where(inst > 0, lab * NUM_INSTANCE_VALUES + inst, n_inst)
    good = jnp.isfinite(depth) & (depth > 0)
    far = params.mask_far_end
    decimetres = jnp.round(jnp.where(good, jnp.minimum(depth, far), far) * 10.0)
    inst_count = jnp.zeros(n_inst, jnp.int32).at[obj].add(1, mode="drop")
    inst_depth = jnp.zeros(n_inst, jnp.int32).at[obj].add(decimetres.astype(jnp.int32), mode="drop")
    mean_depth = inst_depth / (10.0 * jnp.maximum(inst_count, 1))
    p_drop = mask_drop_probability(inst_count / (h * w), mean_depth, params)
    # One draw per instance and frame, evaluated per pixel from a hash of the instance id; the
    # per-pixel boundary draws from a hash of the pixel index.
    pixel_obj = jnp.minimum(obj, n_inst - 1)
    lost = (inst > 0) & (hashed_uniform(seeds[0], pixel_obj) < p_drop[pixel_obj])
    core = jnp.where(lost, -1, slot)
    pixel = jnp.arange(h * w, dtype=jnp.int32).reshape(h, w)
    edge = boundary_pixels(lab, inst) & (hashed_uniform(seeds[1], 2 * pixel) < params.boundary_drop)
    bleed = known & (hashed_uniform(seeds[1], 2 * pixel + 1) < params.boundary_bleed)
    # The [H, W] inputs of the [K, H, W] masks, computed once (see `_materialise`).
    one = _runtime_one(counts)
    core, slot = _materialise(core, one), _materialise(slot, one)
    flags = _materialise(2 * edge.astype(jnp.int32) + bleed.astype(jnp.int32), one)
    edge, bleed = flags >= 2, (flags & 1) > 0
    inside = core[None] == slots
    near = functools.reduce(
        jnp.logical_or, [_shift(core, dr, dc, -1)[None] == slots for dr, dc in _NEIGHBOURS]
    )
    # A pixel keeps its caption unless it is a dropped boundary pixel, and joins a caption a
    # kept 4-neighbour belongs to when its bleed draw fires (not its own caption).
    masks = (inside & ~edge[None]) | (near & bleed[None] & (slot[None] != slots))
    return masks, out_scores


_perceive_jit = jax.jit(_perceive_impl, static_argnames=("num_masks", "params"))


def perceive(
    labels: jax.typing.ArrayLike,
    instances: jax.typing.ArrayLike,
    depth: jax.typing.ArrayLike,
    colour_table: jax.typing.ArrayLike,
    goal_class: jax.Array | int,
    goal_colour: jax.Array | int,
    key: jax.Array | None,
    num_masks: int,
    params: PerceptionParams = DEFAULT_PERCEPTION,
    identity_key: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Simulated CAP + SEG (paper sec. 3.2) on one rendered frame.

    labels: integer [H, W] class ids (u8 from `sim.render`; 0 = air / no return). instances:
    integer [H, W], 1 + the object's index within its class (0 = no object). depth: float [H, W]
    planar metres (only the mask-loss model reads it; invalid pixels count as far).
    colour_table: integer [C, 256], colour id of (class, instance value) (`scenes.COLOURS`).
    goal_class, goal_colour: integer [] ids of the description (goal_colour 0: no colour named).
    key: per-frame PRNG key (score jitter, per-frame spurious / confusion draws, mask losses,
    boundary noise) or None. num_masks: K, static. params: `PerceptionParams`. identity_key:
    the episode's PRNG key for the persistent draws (None: they are drawn from `key`, i.e. anew
    each frame). key and identity_key both None: the noise-free model.

    Returns masks bool[K, H, W] (mask k: the pixels of the k-th listed caption after SEG's
    errors; empty for padding; never an air pixel) and scores f32[K] in [0.1, 1.0] (0.1 for
    padding). Captions are ordered by score, then pixel count, then group id. Arguments are
    checked eagerly (ValueError naming the argument); the work is jitted once per (shapes,
    num_masks, params, which keys are given) and works under jax.vmap / jax.jit.
    """
    if not isinstance(num_masks, int | np.integer) or isinstance(num_masks, bool) or num_masks < 1:
        raise ValueError(f"num_masks must be a positive int (static), got {num_masks!r}")
    if not isinstance(params, PerceptionParams):
        raise ValueError(f"params must be a PerceptionParams, got {type(params).__name__}")
    labels, instances, depth = as_array(labels), as_array(instances), as_array(depth)
    colour_table = as_array(colour_table)
    goal_class, goal_colour = as_array(goal_class), as_array(goal_colour)
    if len(np.shape(labels)) != 2:
        raise ValueError(
            f"labels must be [H, W] integer labels (vmap for batches), "
            f"got shape {tuple(np.shape(labels))}"
        )
    image = tuple(labels.shape)
    check_array("labels", labels, image, "i")
    check_array("instances", instances, image, "i")
    check_array("depth", depth, image, "f")
    check_array("colour_table", colour_table, (NUM_CLASSES, NUM_INSTANCE_VALUES), "i")
    check_array("goal_class", goal_class, (), "i")
    check_array("goal_colour", goal_colour, (), "i")
    check_key("key", key)
    check_key("identity_key", identity_key)
    return _perceive_jit(
        jnp.asarray(labels),
        jnp.asarray(instances),
        jnp.asarray(depth, jnp.float32),
        jnp.asarray(colour_table),
        jnp.asarray(goal_class, jnp.int32),
        jnp.asarray(goal_colour, jnp.int32),
        key,
        identity_key,
        num_masks=int(num_masks),
        params=params,
    )


__all__ = [
    "DEFAULT_PERCEPTION",
    "DEFAULT_RELEVANCE",
    "NUM_GROUPS",
    "PerceptionParams",
    "RELEVANCE",
    "boundary_pixels",
    "mask_drop_probability",
    "perceive",
    "relevance",
    "relevance_matrix",
]
