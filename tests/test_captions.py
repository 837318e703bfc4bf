"""Simulated CAP + SEG (`apex_jax.sim.perception.captions`): the relevance table, the noise-free
model against the loop-by-loop reference (`reference_perception.py`), each error model's effect
measured over many keys, seed determinism, jit / vmap and bad inputs."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_perception as ref
from hypothesis import given, settings
from hypothesis import strategies as st

from apex_jax.sim.perception import captions as rel
from apex_jax.sim.scenes import CLASSES, COLOURS, TARGETS, class_id

C = len(CLASSES)
RED, BLUE, GREEN = COLOURS.index("red"), COLOURS.index("blue"), COLOURS.index("green")
TENT, CAR, TREE, ROAD, GRASS = (class_id(n) for n in ("tent", "car", "tree", "road", "grass"))
KEY, IDENTITY = jax.random.PRNGKey(0), jax.random.PRNGKey(1)


def colour_table(entries: dict[tuple[int, int], int] | None = None) -> np.ndarray:
    table = np.zeros((C, 256), np.uint8)
    for (cls, inst), colour in (entries or {}).items():
        table[cls, inst] = colour
    return table


# Two tents (red #1, blue #2), a tree, grass, a road, a car of no recorded colour, air.
TABLE = colour_table({(TENT, 1): RED, (TENT, 2): BLUE})
_ROWS = [
    ["tree", "tree", "grass", "grass", None, "tent"],
    ["tree", "tent", "grass", "grass", None, "tent"],
    ["road", "road", "road", "grass", "grass", "grass"],
    ["road", "road", "road", "car", "grass", "grass"],
]
LABELS = np.asarray([[class_id(n) if n else 0 for n in r] for r in _ROWS], np.uint8)
INSTANCES = np.zeros_like(LABELS)
INSTANCES[1, 1] = 1  # the red tent
INSTANCES[0:2, 5] = 2  # the blue tent
INSTANCES[3, 3] = 1  # the car
DEPTH = np.full(LABELS.shape, 20.0, np.float32)


def test_table_is_well_formed():
    assert set(rel.RELEVANCE) == set(TARGETS)
    for target, row in rel.RELEVANCE.items():
        for context, value in row.items():
            assert context in CLASSES and context != "air" and context != target
            assert 0.1 <= value <= 1.0, (target, context)


def test_matrix():
    m = rel.relevance_matrix()
    assert m.shape == (C, C) and m.dtype == np.float32
    np.testing.assert_array_equal(np.diag(m), 1.0)
    assert np.all((m >= 0.1) & (m <= 1.0))
    assert m[TENT, TREE] == pytest.approx(0.6)
    assert m[TENT, GRASS] == pytest.approx(0.4)
    assert m[class_id("umbrella"), class_id("sand")] == pytest.approx(0.8)
    assert m[CAR, ROAD] == pytest.approx(0.7)
    assert m[TENT, ROAD] == pytest.approx(0.1)  # unrelated
    for i, target in enumerate(CLASSES):
        for j, context in enumerate(CLASSES):
            assert m[i, j] == pytest.approx(rel.relevance(target, context))
            assert m[i, j] == pytest.approx(rel.relevance(i, j))
    m[0, 0] = 5.0  # a copy: the module's table is untouched
    assert rel.relevance_matrix()[0, 0] == 1.0


def _perceive(
    labels=LABELS,
    instances=INSTANCES,
    depth=DEPTH,
    table=TABLE,
    goal=TENT,
    colour=RED,
    key=None,
    k=8,
    params=rel.DEFAULT_PERCEPTION,
    identity=None,
):
    masks, scores = rel.perceive(
        labels, instances, depth, table, goal, colour, key, k, params, identity
    )
    return np.asarray(masks), np.asarray(scores)


def test_noise_free_captions_masks_and_scores():
    masks, scores = _perceive()
    assert masks.shape == (8, 4, 6) and masks.dtype == bool and scores.dtype == np.float32
    # Red tent 1.0; tree 0.6 and the blue tent (another colour: distractor_score 0.6), tied,
    # so the larger first (3 px > 2 px); grass 0.4; road (6 px) and the car (1 px) 0.1.
    red = (LABELS == TENT) & (INSTANCES == 1)
    blue = (LABELS == TENT) & (INSTANCES == 2)
    expected = [red, LABELS == TREE, blue, LABELS == GRASS, LABELS == ROAD, LABELS == CAR]
    for k, want in enumerate(expected):
        np.testing.assert_array_equal(masks[k], want, err_msg=str(k))
    np.testing.assert_allclose(scores[:6], [1.0, 0.6, 0.6, 0.4, 0.1, 0.1], rtol=1e-6)
    assert not masks[6:].any() and np.allclose(scores[6:], 0.1)
    assert not (masks.any(axis=0) & (LABELS == 0)).any()  # air never gets a mask
    # No colour named: still two captions (two colours), both scored as the goal (the larger,
    # blue, first).
    masks, scores = _perceive(colour=0)
    np.testing.assert_array_equal(masks[0], blue)
    np.testing.assert_array_equal(masks[1], red)
    np.testing.assert_allclose(scores[:2], 1.0)
    # Truncation keeps the most relevant captions.
    masks, scores = _perceive(k=2, goal=CAR, colour=0)
    np.testing.assert_array_equal(masks[0], LABELS == CAR)
    np.testing.assert_array_equal(masks[1], LABELS == ROAD)
    np.testing.assert_allclose(scores, [1.0, 0.7])


def test_exact_params_ignore_keys():
    want = _perceive()
    got = _perceive(key=KEY, identity=IDENTITY, params=rel.PerceptionParams.exact())
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_allclose(got[1], want[1])


def test_colourless_instances_and_odd_values_behave():
    labels, instances = LABELS.copy(), INSTANCES.copy()
    labels[0, 4], labels[1, 4] = 250, 0  # outside the class table / air
    instances[0, 4] = 7
    table = TABLE.copy()
    table[TENT, 2] = 200  # a colour id outside COLOURS counts as "none": it fits any colour
    masks, scores = _perceive(labels=labels, instances=instances, table=table)
    assert not masks[:, :2, 4].any()
    blue = (LABELS == TENT) & (INSTANCES == 2)
    k = int(np.flatnonzero([np.array_equal(m, blue) for m in masks])[0])
    assert scores[k] == pytest.approx(1.0)
    # An instance value with no table entry (colour 0) is one caption with the stuff pixels.
    masks, _ = _perceive(table=colour_table(), colour=GREEN)
    np.testing.assert_array_equal(masks[0], LABELS == TENT)


def _random_frame(rng, h=6, w=7):
    labels = rng.integers(0, C, size=(h, w)).astype(np.uint8)
    labels[rng.random((h, w)) < 0.2] = 0
    instances = rng.integers(0, 4, size=(h, w)).astype(np.uint8)
    table = rng.integers(0, len(COLOURS), size=(C, 256)).astype(np.uint8)
    return labels, instances, table


@settings(max_examples=20)
@given(
    seed=st.integers(0, 2**31 - 1),
    k=st.sampled_from([1, 8, 12]),
    goal=st.sampled_from([class_id(t) for t in TARGETS] + [0, 40]),
    colour=st.integers(0, len(COLOURS)),
)
def test_noise_free_matches_reference(seed, k, goal, colour):
    labels, instances, table = _random_frame(np.random.default_rng(seed), 4, 6)
    masks, scores = _perceive(labels, instances, DEPTH, table, goal, colour, k=k)
    want_masks, want_scores, _ = ref.perceive(
        labels,
        instances,
        table,
        goal,
        colour,
        k,
        rel.relevance_matrix(),
        rel.DEFAULT_PERCEPTION.distractor_score,
        len(COLOURS),
    )
    np.testing.assert_array_equal(masks, want_masks)
    np.testing.assert_allclose(scores, want_scores, rtol=1e-6)


# -- score noise, measured over keys -------------------------------------------------------------

N_KEYS = 4000
# Noisy scores, exact masks: captions are told apart by probing one of their pixels.
SCORES_ONLY = dataclasses.replace(
    rel.DEFAULT_PERCEPTION,
    mask_size_max=0.0,
    mask_far_max=0.0,
    boundary_drop=0.0,
    boundary_bleed=0.0,
)
_IDS = jax.random.split(jax.random.PRNGKey(11), N_KEYS)
_FRAMES = jax.random.split(jax.random.PRNGKey(12), N_KEYS)


@jax.jit
def _scores_over_keys(keys, identities):
    """Scores by caption (red tent, blue tent, tree, road) for each (key, identity) pair."""

    def one(key, identity):
        masks, scores = rel.perceive(
            LABELS, INSTANCES, DEPTH, TABLE, TENT, RED, key, 8, SCORES_ONLY, identity
        )
        probes = jnp.array([[1, 1], [0, 5], [0, 0], [2, 0]])
        hit = masks[:, probes[:, 0], probes[:, 1]]  # [K, 4]
        return jnp.sum(jnp.where(hit, scores[:, None], 0.0), axis=0)

    return jax.vmap(one)(keys, identities)


def _caption_scores():
    return np.asarray(_scores_over_keys(_FRAMES, _IDS))


def test_goal_score_spread_below_one():
    goal = _caption_scores()[:, 0]
    params = rel.DEFAULT_PERCEPTION
    assert np.all((goal >= 0.1) & (goal <= 1.0))
    assert abs(goal.mean() - params.goal_mean) < 0.02
    assert 0.05 < goal.std() < 0.12
    assert np.mean(goal >= 0.999) < 0.15  # not all 1.0 (clipped tail only)


def test_spurious_high_scores_for_unrelated_classes():
    road = _caption_scores()[:, 3]
    params = rel.DEFAULT_PERCEPTION
    rate = np.mean(road > 0.5)  # centre 0.1, noise std ~0.08: only spurious scores get here
    expected = 1.0 - (1.0 - params.spurious_prob) * (1.0 - params.spurious_frame_prob)
    assert abs(rate - expected) < 0.012, (rate, expected)
    assert np.all(road[road > 0.5] >= params.spurious_min - 0.2)


def test_distractor_usually_below_goal_sometimes_as_high():
    scores = _caption_scores()
    goal, distractor = scores[:, 0], scores[:, 1]
    params = rel.DEFAULT_PERCEPTION
    assert abs(np.median(distractor) - params.distractor_score) < 0.03
    p_confused = 1.0 - (1.0 - params.confusion_prob) * (1.0 - params.confusion_frame_prob)
    sigma = math.hypot(params.identity_std, params.frame_std)

    def above(mean, x=0.8):  # P(N(mean, sigma) > x)
        return 0.5 * math.erfc((x - mean) / (sigma * math.sqrt(2.0)))

    expected = p_confused * above(params.goal_mean) + (1 - p_confused) * above(
        params.distractor_score
    )
    rate = np.mean(distractor > 0.8)
    assert abs(rate - expected) < 0.02, (rate, expected)
    assert np.mean(distractor < goal) > 0.75
    assert np.mean(distractor >= goal) > 0.05  # confusable: sometimes as high


def test_persistent_part_follows_identity_key():
    """Same identity, new frame keys: the persistent spurious / confusion draws repeat."""
    identities = jnp.repeat(_IDS[: N_KEYS // 2], 2, axis=0)
    frames = _FRAMES
    scores = np.asarray(_scores_over_keys(frames, identities)).reshape(N_KEYS // 2, 2, 4)
    road_high = scores[:, :, 3] > 0.5
    first = road_high[:, 0]
    assert first.sum() >= 5
    assert road_high[first, 1].mean() > 0.7  # persists, against a base rate of ~4 %
    # Without an identity key the persistent part is redrawn every frame: no persistence.
    free = np.asarray(_scores_over_keys(frames, _IDS)).reshape(N_KEYS // 2, 2, 4)[:, :, 3] > 0.5
    assert free[free[:, 0], 1].mean() < 0.3
    # Noise correlation: the same identity's tree scores agree more than different identities'.
    tree = scores[:, :, 2]
    ok = np.all(tree < 0.75, axis=1)
    assert np.corrcoef(tree[ok, 0], tree[ok, 1])[0, 1] > 0.4


def test_seed_determinism():
    a = _perceive(key=KEY, identity=IDENTITY)
    b = _perceive(key=KEY, identity=IDENTITY)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = _perceive(key=jax.random.PRNGKey(5), identity=IDENTITY)
    d = _perceive(key=KEY, identity=jax.random.PRNGKey(5))
    assert not np.array_equal(a[1], c[1]) and not np.array_equal(a[1], d[1])
    # Typed keys pass the checks as well as raw ones.
    rel.check_key("key", jax.random.key(0))
    rel.check_key("key", None)


# -- SEG: mask losses and boundaries -----------------------------------------------------------

H = W = 64
_BIG = (slice(4, 36), slice(4, 36))  # 1024 px = 25 % of the image
_SMALL = (slice(50, 52), slice(50, 52))  # 4 px = 0.1 %


def _objects_frame(small_depth):
    labels = np.full((H, W), GRASS, np.uint8)
    instances = np.zeros((H, W), np.uint8)
    depth = np.full((H, W), 30.0, np.float32)
    labels[_BIG], instances[_BIG], depth[_BIG] = CAR, 1, 15.0
    labels[_SMALL], instances[_SMALL], depth[_SMALL] = CAR, 2, small_depth
    labels[:2] = 0  # a strip of sky
    return labels, instances, depth


# No spurious scores: the car caption (~0.9) is always listed first, above grass (0.1).
MASKS_ONLY = dataclasses.replace(rel.DEFAULT_PERCEPTION, spurious_prob=0.0, spurious_frame_prob=0.0)


@jax.jit
def _car_masks(labels, instances, depth, keys):
    table = jnp.zeros((C, 256), jnp.uint8)

    def one(key):
        masks, _ = rel.perceive(
            labels, instances, depth, table, CAR, 0, key, 4, MASKS_ONLY, IDENTITY
        )
        return masks[0]

    return jax.vmap(one)(keys)


def test_small_far_instances_lost_more_than_large_near():
    keys = jax.random.split(jax.random.PRNGKey(3), 400)
    params = rel.DEFAULT_PERCEPTION
    rates = {}
    for small_depth in (15.0, 90.0):
        labels, instances, depth = _objects_frame(small_depth)
        masks = np.asarray(_car_masks(labels, instances, depth, keys))
        interior = masks[:, 10:30, 10:30]  # far from boundaries
        big_lost = np.mean(~interior.any(axis=(1, 2)))
        small_lost = np.mean(~masks[:, 50:52, 50:52].any(axis=(1, 2)))
        rates[small_depth] = small_lost
        want_big = float(rel.mask_drop_probability(1024 / (H * W), 15.0, params))
        want_small = float(rel.mask_drop_probability(4 / (H * W), small_depth, params))
        assert abs(big_lost - want_big) < 0.02, (big_lost, want_big)
        # 4 boundary pixels: each may also drop out alone, so "all lost" is at least p_drop.
        assert abs(small_lost - want_small) < 0.075, (small_lost, want_small)
    assert rates[90.0] > rates[15.0] + 0.1
    drop = rel.mask_drop_probability(jnp.array([1e-4, 1e-3, 1e-2, 1e-1]), 0.0, params)
    assert np.all(np.diff(np.asarray(drop)) < 0)
    far = rel.mask_drop_probability(0.05, jnp.array([10.0, 50.0, 100.0, 150.0]), params)
    assert np.all(np.diff(np.asarray(far)) >= 0) and float(far[2]) > float(far[0]) + 0.2


def test_boundary_drop_and_bleed():
    labels, instances, depth = _objects_frame(15.0)
    keys = jax.random.split(jax.random.PRNGKey(4), 400)
    masks = np.asarray(_car_masks(labels, instances, depth, keys))
    kept = masks[:, 10:30, 10:30].any(axis=(1, 2))  # frames where the big car was not lost
    masks = masks[kept]
    big = np.zeros((H, W), bool)
    big[_BIG] = True
    edge = np.asarray(rel.boundary_pixels(jnp.asarray(labels), jnp.asarray(instances))) & big
    ring = np.zeros((H, W), bool)  # 4-neighbours of the car, outside it
    ring[3, 4:36] = ring[36, 4:36] = ring[4:36, 3] = ring[4:36, 36] = True
    inner = big & ~edge
    params = rel.DEFAULT_PERCEPTION
    assert masks[:, inner].all()  # interior pixels stay
    assert abs(1.0 - masks[:, edge].mean() - params.boundary_drop) < 0.02
    assert abs(masks[:, ring].mean() - params.boundary_bleed) < 0.02
    assert not masks[:, :2].any()  # never bleeds into the sky (air)


def test_jit_and_vmap_equal_per_frame_calls():
    rng = np.random.default_rng(1)
    frames = [_random_frame(rng, 4, 6) for _ in range(5)]
    labels = np.stack([f[0] for f in frames])
    instances = np.stack([f[1] for f in frames])
    tables = np.stack([f[2] for f in frames])
    depth = rng.uniform(5.0, 90.0, (5, 4, 6)).astype(np.float32)
    goals = np.array([TENT, class_id("umbrella"), CAR, class_id("boat"), TENT], np.int32)
    colours = np.array([RED, 0, BLUE, 0, GREEN], np.int32)
    keys = jax.random.split(jax.random.PRNGKey(2), 5)
    ids = jax.random.split(jax.random.PRNGKey(3), 5)

    def one(lab, ins, dep, tab, goal, colour, key, identity):
        return rel.perceive(lab, ins, dep, tab, goal, colour, key, 8, identity_key=identity)

    masks, scores = jax.jit(jax.vmap(one))(
        labels, instances, depth, tables, goals, colours, keys, ids
    )
    assert masks.shape == (5, 8, 4, 6) and scores.shape == (5, 8)
    # Noisy masks (boundary bleed included) never cover air; scores stay in [0.1, 1].
    assert not np.asarray(masks).transpose(1, 0, 2, 3)[:, labels == 0].any()
    assert np.all((np.asarray(scores) >= 0.1) & (np.asarray(scores) <= 1.0))
    for b in range(5):
        m, s = one(
            labels[b],
            instances[b],
            depth[b],
            tables[b],
            int(goals[b]),
            int(colours[b]),
            keys[b],
            ids[b],
        )
        np.testing.assert_array_equal(masks[b], m)
        np.testing.assert_allclose(scores[b], s, rtol=1e-6)


@pytest.mark.parametrize(
    "change, match",
    [
        ({"labels": np.zeros((2, 3, 4), np.uint8)}, "labels must be"),
        ({"labels": np.zeros((4, 6), np.float32)}, "labels must be an integer"),
        ({"instances": np.zeros((4, 5), np.uint8)}, "instances must have shape"),
        ({"instances": np.zeros((4, 6), np.float32)}, "instances must be an integer"),
        ({"depth": np.zeros((4, 6), np.int32)}, "depth must be a floating"),
        ({"depth": np.zeros((3, 6), np.float32)}, "depth must have shape"),
        ({"table": np.zeros((C, 255), np.uint8)}, "colour_table must have shape"),
        ({"table": np.zeros((C, 256), np.float32)}, "colour_table must be an integer"),
        ({"goal": np.array([1, 2])}, "goal_class must have shape"),
        ({"goal": 1.0}, "goal_class must be an integer"),
        ({"colour": 0.5}, "goal_colour must be an integer"),
        ({"k": 0}, "num_masks"),
        ({"k": 2.0}, "num_masks"),
        ({"params": {"goal_mean": 0.9}}, "params must be a PerceptionParams"),
        ({"key": np.zeros(3, np.uint32)}, "key must be a PRNG key"),
        ({"key": 7}, "key must be a PRNG key"),
        ({"identity": jax.random.split(KEY, 2)}, "identity_key must be a PRNG key"),
    ],
)
def test_bad_arguments_raise(change, match):
    args = {
        "labels": LABELS,
        "instances": INSTANCES,
        "depth": DEPTH,
        "table": TABLE,
        "goal": TENT,
        "colour": RED,
        "key": None,
        "k": 3,
        "params": rel.DEFAULT_PERCEPTION,
        "identity": None,
    }
    args.update(change)
    with pytest.raises(ValueError, match=match):
        rel.perceive(
            args["labels"],
            args["instances"],
            args["depth"],
            args["table"],
            args["goal"],
            args["colour"],
            args["key"],
            args["k"],
            args["params"],
            args["identity"],
        )


@pytest.mark.parametrize(
    "kwargs",
    [
        {"goal_mean": 1.5},
        {"spurious_prob": -0.1},
        {"frame_std": -1.0},
        {"identity_std": float("nan")},
        {"mask_half_fraction": 0.0},
        {"mask_far_end": 500.0},
        {"boundary_bleed": 2.0},
    ],
)
def test_bad_params_raise(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        rel.PerceptionParams(**kwargs)
