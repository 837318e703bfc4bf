"""Simulated perception: the stand-in for the paper's CAP (VLM relevance scores) and SEG (masks).

At evaluation, APEX asks a VLM which objects in view are related to the target and how much
(scores in [0.1, 1.0]), then a detector + segmenter give one mask per listed object (paper
section 3.2; the facts file, "Attraction update"). In the simulator the renderer's label image
already says which class each pixel shows, so perception reduces to:
- masks: one per object class present in the image (label 0, air / no return, never gets one);
- scores: `RELEVANCE[target][class]`, a hand-written commonsense table below: 1.0 for the target
  class itself, the listed value for its contextual classes, `DEFAULT_RELEVANCE` (0.1, the VLM's
  floor) for everything else; optionally with Gaussian noise, clipped to [0.1, 1.0].

`perceive` is pure JAX (jit / vmap; the number of masks K is static).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.sim.scenes import CLASSES, TARGETS, class_id

DEFAULT_RELEVANCE = 0.1
"""Score of a class that the table does not relate to the target (the VLM's lowest score)."""

RELEVANCE: dict[str, dict[str, float]] = {
    # Vehicles live on roads and driveways, next to sidewalks, lamp posts and buildings.
    "car": {"road": 0.7, "driveway": 0.7, "bus": 0.5, "sidewalk": 0.4, "lamp post": 0.3,
            "house": 0.4, "building": 0.3, "roof": 0.3, "plaza": 0.2},
    "bus": {"road": 0.8, "car": 0.6, "sidewalk": 0.4, "lamp post": 0.4, "building": 0.4,
            "bench": 0.3, "plaza": 0.2},
    # Camping: tents are pitched under trees on grass, by a campfire and picnic tables.
    "tent": {"tree": 0.6, "campfire": 0.7, "picnic table": 0.5, "grass": 0.4, "dirt": 0.4,
             "bench": 0.2},
    # The beach: umbrellas and beach chairs on sand by the water.
    "umbrella": {"sand": 0.8, "beach chair": 0.7, "water": 0.4, "boat": 0.3, "pier": 0.3},
    "beach chair": {"sand": 0.8, "umbrella": 0.8, "water": 0.4, "pier": 0.2, "boat": 0.2},
    # Children's play: playgrounds and sandboxes together, on sand or grass, near benches/homes.
    "playground": {"sandbox": 0.8, "sand": 0.5, "bench": 0.5, "grass": 0.4, "tree": 0.3,
                   "picnic table": 0.3, "house": 0.2},
    "sandbox": {"playground": 0.8, "sand": 0.5, "grass": 0.4, "bench": 0.4, "house": 0.3,
                "pool": 0.3, "fence": 0.3, "tree": 0.2},
    # Street and park furniture.
    "bench": {"lamp post": 0.6, "sidewalk": 0.5, "plaza": 0.5, "fountain": 0.5, "tree": 0.4,
              "dirt": 0.4, "playground": 0.4, "picnic table": 0.4, "grass": 0.3, "water": 0.2},
    "lamp post": {"sidewalk": 0.7, "road": 0.6, "plaza": 0.5, "bench": 0.4, "car": 0.3,
                  "dirt": 0.3},
    "fountain": {"plaza": 0.8, "bench": 0.6, "lamp post": 0.4, "tree": 0.3, "sidewalk": 0.3,
                 "building": 0.3},
    # On the water.
    "boat": {"water": 0.8, "pier": 0.7, "sand": 0.3, "umbrella": 0.2},
    # Gardens.
    "pool": {"house": 0.6, "roof": 0.5, "fence": 0.5, "grass": 0.4, "sandbox": 0.3,
             "driveway": 0.2, "tree": 0.2},
    "picnic table": {"campfire": 0.6, "grass": 0.5, "tree": 0.5, "bench": 0.5, "tent": 0.5,
                     "playground": 0.3, "dirt": 0.3},
    "campfire": {"tent": 0.8, "picnic table": 0.6, "dirt": 0.5, "tree": 0.5, "grass": 0.3},
}
"""relevance[target][context class] in [0.1, 1.0]; unlisted classes score DEFAULT_RELEVANCE."""


def relevance(target: str | int, context: str | int) -> float:
    """Score of seeing class `context` when looking for class `target` (names or ids)."""
    t = CLASSES[target] if isinstance(target, int | np.integer) else CLASSES[class_id(target)]
    c = CLASSES[context] if isinstance(context, int | np.integer) else CLASSES[class_id(context)]
    if t == c:
        return 1.0
    return float(RELEVANCE.get(t, {}).get(c, DEFAULT_RELEVANCE))


@functools.lru_cache(maxsize=1)
def _matrix() -> np.ndarray:
    n = len(CLASSES)
    m = np.full((n, n), DEFAULT_RELEVANCE, np.float32)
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


def _check(label_image, num_masks, rank):
    shape = np.shape(label_image)
    if len(shape) != 2:
        raise ValueError(
            f"label_image must be [H, W] integer labels (vmap for batches), got shape {shape}"
        )
    dtype = label_image.dtype if hasattr(label_image, "dtype") else np.asarray(label_image).dtype
    if not jnp.issubdtype(dtype, jnp.integer):
        raise ValueError(f"label_image must have an integer dtype, got {dtype}")
    if not isinstance(num_masks, int | np.integer) or num_masks < 1:
        raise ValueError(f"num_masks must be a positive int (static), got {num_masks!r}")
    if rank not in ("relevance", "pixels"):
        raise ValueError(f"rank must be 'relevance' or 'pixels', got {rank!r}")


def select_classes(label_image: jax.Array, target_id, num_masks: int,
                   rank: str = "relevance") -> tuple[jax.Array, jax.Array]:
    """The classes that get masks: i32[num_masks] class ids and bool[num_masks] validity.

    Candidates are the classes present in the label image (ids 1..C-1; air and out-of-table
    labels never count). With rank="relevance" (default, like a VLM asked for the objects related
    to the target) they are ordered by relevance to the target, then by pixel count, then by id;
    with rank="pixels" by pixel count, then by id. The first num_masks are kept; missing slots
    are invalid with class id 0.
    """
    _check(label_image, num_masks, rank)
    n = len(CLASSES)
    labels = jnp.asarray(label_image).astype(jnp.int32)
    counts = jnp.sum(labels[..., None] == jnp.arange(n, dtype=jnp.int32), axis=(0, 1))
    counts = counts.astype(jnp.int32).at[0].set(0)
    present = counts > 0
    if rank == "relevance":
        rel = jnp.asarray(_matrix())[jnp.asarray(target_id, jnp.int32)]
        level = jnp.round(rel * 100.0).astype(jnp.int32)
        key = level * (labels.size + 1) + counts
    else:
        key = counts
    key = jnp.where(present, key, -1)
    order = jnp.argsort(-key, stable=True)
    k = min(num_masks, n)
    ids = order[:k].astype(jnp.int32)
    valid = present[ids]
    if num_masks > k:
        ids = jnp.concatenate([ids, jnp.zeros(num_masks - k, jnp.int32)])
        valid = jnp.concatenate([valid, jnp.zeros(num_masks - k, bool)])
    return jnp.where(valid, ids, 0), valid


def perceive(label_image: jax.Array, target_id, num_masks: int, key: jax.Array | None = None,
             noise: float = 0.0, rank: str = "relevance") -> tuple[jax.Array, jax.Array]:
    """Simulated CAP + SEG on a rendered label image.

    label_image: int[H, W] class ids (0 = air / no return). target_id: int scalar (may be
    traced). num_masks: K, static. key: PRNG key for score noise (None: no noise). noise:
    standard deviation of Gaussian noise added to the scores of real masks, before clipping to
    [0.1, 1.0]. rank: which classes are kept when more than K are present (`select_classes`).

    Returns masks bool[K, H, W] (mask k = the pixels of the k-th selected class; empty for
    padding) and scores f32[K] (relevance_matrix()[target_id, class]; 0.1 for padding).
    Jittable with num_masks (and rank) static; vmap over images, targets and keys.
    """
    ids, valid = select_classes(label_image, target_id, num_masks, rank)
    labels = jnp.asarray(label_image).astype(jnp.int32)
    masks = (labels[None] == ids[:, None, None]) & valid[:, None, None]
    rel = jnp.asarray(_matrix())[jnp.asarray(target_id, jnp.int32)]
    scores = jnp.where(valid, rel[ids], DEFAULT_RELEVANCE)
    if key is not None:
        jitter = jnp.asarray(noise, jnp.float32) * jax.random.normal(key, (num_masks,))
        scores = jnp.where(valid, jnp.clip(scores + jitter, DEFAULT_RELEVANCE, 1.0), scores)
    elif isinstance(noise, int | float) and noise != 0.0:
        raise ValueError("perceive: noise > 0 needs a PRNG key")
    return masks, scores.astype(jnp.float32)


__all__ = [
    "DEFAULT_RELEVANCE", "RELEVANCE", "TARGETS", "perceive", "relevance", "relevance_matrix",
    "select_classes",
]
