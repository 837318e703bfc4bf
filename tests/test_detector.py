"""Simulated target grounding (`apex_jax.sim.perception.detector`): the noise-free detector
against the loop-by-loop reference (`reference_detector.py`), per-instance boxes, a rendered
scene, each error model's rates measured over many keys on synthetic frames (the benchmark's
calibration requirement among them), seed determinism, jit / vmap and bad inputs.

Integer outputs (pixels, boxes, ids) must match the reference exactly, confidences to float32
rounding and RP points to 1e-4 m per metre of depth; candidates whose confidence lies within
1e-5 of the box threshold are skipped for acceptance (float32 may decide either way).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_detector as ref

from apex_jax.core.geometry import Camera, GridSpec, body_to_world_rotation, make_pose
from apex_jax.sim.perception import detector as gd
from apex_jax.sim.perception.detector import (
    Detection,
    DetectorParams,
    candidates,
    detect,
    suite_detector,
)
from apex_jax.sim.render import build_accel, render
from apex_jax.sim.scenes import CLASSES, COLOURS, class_id

C = len(CLASSES)
CAR, BUS, BOAT, TENT, UMBRELLA = (class_id(n) for n in ("car", "bus", "boat", "tent", "umbrella"))
GRASS, BUILDING = class_id("grass"), class_id("building")
RED, BLUE = COLOURS.index("red"), COLOURS.index("blue")
CAM = Camera(width=64, height=64, fov_deg=90.0, max_depth=100.0)
CAM_SMALL = Camera(width=16, height=12, fov_deg=90.0, max_depth=60.0)  # non-square
CAM256 = Camera(width=256, height=256, fov_deg=90.0, max_depth=100.0)
# Rates over thousands of frames use 32 x 32 frames: the model is resolution-independent (sizes
# are fractions of the image), and the minimum box side is 2 px there.
CAM32 = Camera(width=32, height=32, fov_deg=90.0, max_depth=100.0)
# Noise-free, loose thresholds: confidences spread over [0, 1], both outcomes occur.
PARAMS_SMALL = DetectorParams(max_range=50.0, area_scale=0.02, text_threshold=0.4, max_candidates=4)
BAD_VALUES = (np.nan, np.inf, -np.inf, 0.0, -3.0)
POSE = make_pose([0.0, 0.0, 10.0], 0.3)
KEY, IDENTITY = jax.random.PRNGKey(0), jax.random.PRNGKey(1)


def colour_table(entries: dict[tuple[int, int], int]) -> np.ndarray:
    table = np.zeros((C, 256), np.uint8)
    for (cls, inst), colour in entries.items():
        table[cls, inst] = colour
    return table


TABLE = colour_table(
    {
        (CAR, 1): RED,
        (CAR, 2): BLUE,
        (CAR, 3): RED,
        (TENT, 1): RED,
        (TENT, 2): BLUE,
        (UMBRELLA, 1): RED,
        (BUS, 1): RED,
    }
)
LOOKALIKES = {int(g): tuple(int(x) for x in row if x) for g, row in enumerate(gd.lookalike_ids())}


def _np(result) -> dict:
    return {k: np.asarray(v) for k, v in result._asdict().items()}


def _blank(camera=CAM, distance=40.0):
    labels = np.full((camera.height, camera.width), GRASS, np.uint8)
    return labels, np.zeros_like(labels), np.full(labels.shape, distance, np.float32)


def _put(frame, cls, inst, rows, cols, distance):
    labels, instances, depth = frame
    labels[rows[0] : rows[1], cols[0] : cols[1]] = cls
    instances[rows[0] : rows[1], cols[0] : cols[1]] = inst
    depth[rows[0] : rows[1], cols[0] : cols[1]] = distance
    return frame


def test_tables():
    for goal, others in gd.LOOKALIKES.items():
        assert goal in CLASSES and goal not in others
        assert all(o in CLASSES for o in others) and len(others) <= gd.MAX_LOOKALIKES
    ids = gd.lookalike_ids()
    assert ids.shape == (C, gd.MAX_LOOKALIKES) and set(ids[TENT]) == {UMBRELLA, 0}
    areas = gd.silhouette_areas()
    assert areas[CAR] == pytest.approx(3.0)  # 2 m x 1.5 m front
    assert areas[TENT] == pytest.approx(4.4)  # 3 x 1.2 m body + 1 x 0.8 m ridge
    assert areas[UMBRELLA] == pytest.approx(2.25)  # 0.5 x 2 m pole + 2.5 x 0.5 m canopy
    assert areas[class_id("pool")] == 0.0 and areas[GRASS] == 0.0


def _random_frame(rng, camera):
    h, w = camera.height, camera.width
    labels = rng.choice(
        np.array([0, GRASS, BUILDING, TENT], np.uint8), (h, w), p=[0.3, 0.3, 0.3, 0.1]
    )
    instances = np.where(labels == TENT, rng.integers(0, 3, (h, w)), 0).astype(np.uint8)
    for _ in range(rng.integers(1, 5)):  # rectangles of cars, buses and boats
        r, c = rng.integers(0, h), rng.integers(0, w)
        rows, cols = (r, r + rng.integers(1, 6)), (c, c + rng.integers(1, 8))
        labels[rows[0] : rows[1], cols[0] : cols[1]] = rng.choice([CAR, CAR, BUS, BOAT])
        instances[rows[0] : rows[1], cols[0] : cols[1]] = rng.integers(0, 4)
    depth = rng.uniform(1.0, 70.0, (h, w))
    depth[rng.random((h, w)) < 0.1] = camera.max_depth * rng.choice([1.0, 2.0])
    bad = rng.random((h, w)) < 0.1
    depth[bad] = rng.choice(BAD_VALUES, bad.sum())
    return labels, instances, depth.astype(np.float32)


def _compare(frame, goal, colour, position, yaw, pitch, camera, params, table=TABLE):
    labels, instances, depth = frame
    pose = make_pose(position, yaw, pitch)
    got_c = _np(
        candidates(labels, instances, depth, table, goal, colour, pose, camera, None, params)
    )
    got = _np(detect(labels, instances, depth, table, goal, colour, pose, camera, None, params))
    want = ref.detect(
        labels,
        instances,
        depth,
        table,
        goal,
        colour,
        position,
        yaw,
        pitch,
        camera,
        params,
        LOOKALIKES,
        gd.silhouette_areas(),
        len(COLOURS),
    )
    cands = want["candidates"]
    assert int(got_c["valid"].sum()) == len(cands)
    tol = 1e-4 * camera.max_depth
    for i, c in enumerate(cands):
        for name in ("class_id", "instance", "colour", "relation", "pixels"):
            assert int(got_c[name][i]) == c[name], (name, i)
        assert got_c["box"][i].tolist() == c["box"]
        np.testing.assert_allclose(got_c["mean_depth"][i], c["mean_depth"], rtol=1e-5)
        np.testing.assert_allclose(got_c["confidence"][i], c["confidence"], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(got_c["text_score"][i], c["text_score"], rtol=1e-6)
        np.testing.assert_allclose(got_c["point"][i], c["point"], atol=tol)
        assert bool(got_c["big_enough"][i]) == c["big_enough"]
        if c["margin"] > 1e-5:
            assert bool(got_c["accepted"][i]) == c["accepted"]
    if all(c["margin"] > 1e-5 for c in cands):
        assert bool(got["found"]) == want["found"]
        for name in ("pixels", "class_id", "instance"):
            assert int(got[name]) == want[name], name
        assert got["box"].tolist() == want["box"]
        np.testing.assert_allclose(got["point"], want["point"], atol=tol)
    assert all(np.all(np.isfinite(v)) for v in got.values())
    return want


@pytest.mark.parametrize("camera, params", [(CAM_SMALL, PARAMS_SMALL), (CAM, DetectorParams())])
def test_noise_free_matches_reference_random_frames(camera, params):
    rng = np.random.default_rng(0 if camera is CAM else 1)
    found = multiple = 0
    for i in range(8):
        frame = _random_frame(rng, camera)
        position = rng.uniform(-50.0, 50.0, 3)
        yaw, pitch = rng.uniform(-math.pi, math.pi), rng.choice([0.0, -math.pi / 2, -0.6])
        goal, colour = [(CAR, RED), (CAR, 0), (BUS, BLUE), (TENT, RED)][i % 4]
        want = _compare(frame, goal, colour, position, yaw, pitch, camera, params)
        found += want["found"]
        multiple += len(want["candidates"]) > 1
    assert 0 < found < 8 and multiple > 2  # both outcomes and several boxes are exercised


def test_two_instances_are_two_boxes():
    frame = _blank()
    _put(frame, CAR, 1, (28, 36), (8, 22), 12.0)  # red car, left, near
    _put(frame, CAR, 2, (30, 35), (44, 52), 18.0)  # blue car, right, farther
    got = _np(candidates(*frame, TABLE, CAR, 0, POSE, CAM, None))
    assert got["valid"].tolist()[:3] == [True, True, False]
    assert got["instance"][:2].tolist() == [1, 2] and got["pixels"][:2].tolist() == [112, 40]
    assert got["box"][:2].tolist() == [[28, 8, 35, 21], [30, 44, 34, 51]]
    # Each point lies on its own car's face: forward distance = its depth.
    rotation = np.asarray(body_to_world_rotation(POSE))
    body = (got["point"][:2] - np.asarray(POSE.position)) @ rotation
    np.testing.assert_allclose(body[:, 0], [12.0, 18.0], rtol=1e-5)
    assert body[0, 1] > 0 > body[1, 1]  # left (+y body) and right
    det = _np(detect(*frame, TABLE, CAR, 0, POSE, CAM, None))
    assert det["found"] and det["instance"] == 1 and det["class_id"] == CAR
    np.testing.assert_allclose(det["point"], got["point"][0])
    # Asking for the blue car: the red one is a distractor, the blue one is found.
    det = _np(detect(*frame, TABLE, CAR, BLUE, POSE, CAM, None))
    assert det["found"] and det["instance"] == 2 and det["box"].tolist() == [30, 44, 34, 51]


def test_flat_face_at_known_depth_is_grounded_exactly():
    position, yaw, distance = np.array([3.0, -7.0, 12.0]), 0.7, 25.0
    frame = _put(_blank(distance=distance), CAR, 1, (20, 36), (24, 40), distance)
    got = _np(detect(*frame, TABLE, CAR, RED, make_pose(position, yaw), CAM, None))
    # Rows 20..35 centre on v = 28 (4 px above the image centre), columns 24..39 on u = 32.
    up = distance * 4.0 / CAM.focal
    forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    centre = position + distance * forward + np.array([0.0, 0.0, up])
    assert got["found"] and got["pixels"] == 256 and got["box"].tolist() == [20, 24, 35, 39]
    np.testing.assert_allclose(got["point"], centre, atol=1e-3)


GRID = GridSpec(shape=(40, 32, 20), voxel_size=1.0, origin=(0.0, 0.0, 0.0))


def test_rendered_cars_give_one_box_each():
    labels = np.zeros(GRID.shape, np.uint8)
    instances = np.zeros(GRID.shape, np.uint8)
    labels[20:25, 6:8, 0:2], instances[20:25, 6:8, 0:2] = CAR, 1  # 5 x 2 x 2 m cars
    labels[20:25, 24:26, 0:2], instances[20:25, 24:26, 0:2] = CAR, 2
    labels[36:, :, :] = BUILDING
    pose = make_pose([8.0, 16.0, 9.0], 0.0, -0.5)
    depth, image, image_instances = render(
        labels, build_accel(labels), pose, CAM, GRID, instances=instances
    )
    frame = (np.asarray(image), np.asarray(image_instances), np.asarray(depth))
    got = _np(candidates(*frame, TABLE, CAR, 0, pose, CAM, None))
    assert got["valid"][:2].all() and not got["valid"][2]
    assert sorted(got["instance"][:2].tolist()) == [1, 2]
    for i in range(2):  # each RP point lies on its own car's surface, within a voxel
        lo = np.array([20.0, 6.0 if got["instance"][i] == 1 else 24.0, 0.0])
        assert np.all(got["point"][i] >= lo - 1.0) and np.all(
            got["point"][i] <= lo + [5, 2, 2] + 1.0
        )
    _compare(frame, CAR, 0, np.array([8.0, 16.0, 9.0]), 0.0, -0.5, CAM, DetectorParams())


def test_small_boxes_dropped():
    assert DetectorParams().min_box_side(64) == 3  # 20/512 * 64 = 2.5 -> 3
    assert DetectorParams().min_box_side(256) == 10
    assert DetectorParams().min_box_side(512) == 20
    assert DetectorParams(min_box_fraction=0.0).min_box_side(64) == 1
    thin = _put(_blank(), CAR, 1, (30, 32), (10, 50), 10.0)  # 2 x 40 px at 10 m: confident
    got = _np(candidates(*thin, TABLE, CAR, 0, POSE, CAM, None))
    assert got["confidence"][0] > 0.5 and not got["big_enough"][0]
    assert not bool(detect(*thin, TABLE, CAR, 0, POSE, CAM, None).found)
    ok = _put(_blank(), CAR, 1, (30, 33), (10, 50), 10.0)  # 3 rows: accepted
    assert bool(detect(*ok, TABLE, CAR, 0, POSE, CAM, None).found)


def test_a_suite_box_rule_raises_the_smallest_box():
    paper = DetectorParams()
    assert suite_detector(paper, 0.0) is paper
    assert suite_detector(paper, 10.0 / 512.0) is paper  # below the paper's 20 / 512: no change
    v2 = suite_detector(paper, 30.0 / 512.0)
    assert v2.min_box_side(512) == 30 and v2.min_box_side(64) == 4  # 3.75 -> 4
    assert dataclasses.replace(v2, min_box_fraction=paper.min_box_fraction) == paper
    ok = _put(_blank(), CAR, 1, (30, 33), (10, 50), 10.0)  # 3 rows of a 64 px frame
    assert bool(detect(*ok, TABLE, CAR, 0, POSE, CAM, None, paper).found)
    assert not bool(detect(*ok, TABLE, CAR, 0, POSE, CAM, None, v2).found)
    four = _put(_blank(), CAR, 1, (30, 34), (10, 50), 10.0)
    assert bool(detect(*four, TABLE, CAR, 0, POSE, CAM, None, v2).found)


@jax.jit
def _terms():
    params = DetectorParams()
    return (
        gd.size_term(jnp.array([0, 1, 2, 4, 8]), 4096, params),
        gd.range_term(jnp.array([0.5, 10.0, 50.0, 99.0, 100.0, 300.0]), params),
        gd.expected_pixels(jnp.array([CAR, CAR, GRASS]), jnp.array([10.0, 20.0, 5.0]), CAM),
        gd.occlusion_term(
            jnp.array([0.0, 10.0, 50.0, 5.0]), jnp.array([40.0, 40.0, 40.0, 0.0]), params
        ),
        gd.detection_confidence(
            jnp.array([0, 400]), jnp.array([20.0, 20.0]), jnp.array([10.0, 10.0]), 4096, params
        ),
        gd.miss_probability(jnp.array([0.0, 0.3, 0.5, 0.9, 1.0]), params),
    )


def test_confidence_terms():
    params = DetectorParams()
    size, ranged, expected, occ, conf, miss = (np.asarray(x) for x in _terms())
    assert size[0] == 0.0 and np.all(np.diff(size) > 0) and size[-1] <= 1.0
    assert np.all(np.diff(ranged[:5]) < 0) and ranged[4] == 0.0 and ranged[5] == 0.0
    np.testing.assert_allclose(expected, [3.0 * 3.2**2, 3.0 * 1.6**2, 0.0], rtol=1e-5)
    np.testing.assert_allclose(occ, [0.0, 10 / 32, 1.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(conf, [0.0, 0.8 * (1 - math.exp(-400 / 4096 / 0.0008))], rtol=1e-5)
    assert np.all(np.diff(miss) < 0) and miss[-1] == pytest.approx(params.miss_floor)
    assert miss[0] == pytest.approx(1.0)


# -- rates over keys ---------------------------------------------------------------------------


def _batched(camera):
    """jit(vmap(detect)) with the default parameters over frames, goals and both keys."""

    def one(labels, instances, depth, goal, colour, key, identity):
        return detect(
            labels, instances, depth, TABLE, goal, colour, POSE, camera, key, identity_key=identity
        )

    return jax.jit(jax.vmap(one))


_DETECT64 = _batched(CAM)
_DETECT32 = _batched(CAM32)


def _silhouette_frame(name, distance, azimuth, elevation, camera=CAM256):
    """The projected silhouette of an unoccluded car, tent or umbrella at the frame's centre,
    seen from `elevation` above the horizon at `azimuth` (its published sizes: car
    4.5 x 2 x 1.5 m, tent 3 x 3 x 2 m, umbrella a 2.5 m canopy, 0.5 m thick, on a 2 m pole)."""
    frame = _blank(camera, distance + 15.0)
    f, cx = camera.focal, camera.width // 2
    cls = class_id(name)

    def block(width, height, top):
        w, h = max(1, round(f * width / distance)), max(1, round(f * height / distance))
        _put(frame, cls, 1, (top, top + h), (cx - w // 2, cx - w // 2 + w), distance)
        return h

    ce, se = math.cos(elevation), math.sin(elevation)
    if name == "umbrella":
        canopy, pole = 0.5 * ce + 2.5 * se, 2.0 * ce
        top = round(cx - f * (canopy + pole) / distance / 2)
        block(0.5, pole, top + block(2.5, canopy, top))
    else:
        length, width, height = {"car": (4.5, 2.0, 1.5), "tent": (3.0, 3.0, 2.0)}[name]
        ca, sa = abs(math.cos(azimuth)), abs(math.sin(azimuth))
        extent = height * ce + (length * ca + width * sa) * se
        block(length * sa + width * ca, extent, round(cx - f * extent / distance / 2))
    return frame


def test_calibration_goal_detected_10_to_20_m():
    """The benchmark's requirement: an unoccluded goal 10-20 m away at the centre of a 256 x 256
    frame is detected in well over 95 % of frames across keys (default parameters)."""
    rng = np.random.default_rng(5)
    fn = _batched(CAM256)
    n = 64
    rates = {}
    for i, name in enumerate(("car", "tent", "umbrella")):
        frames = [
            _silhouette_frame(
                name,
                rng.uniform(10.0, 20.0),
                rng.uniform(0, 2 * math.pi),
                math.radians(rng.uniform(15.0, 60.0)),
            )
            for _ in range(n)
        ]
        labels, instances, depth = (np.stack(x) for x in zip(*frames, strict=True))
        keys = jax.random.split(jax.random.PRNGKey(100 + i), n)
        ids = jax.random.split(jax.random.PRNGKey(200 + i), n)
        det = fn(labels, instances, depth, jnp.full(n, class_id(name)), jnp.full(n, RED), keys, ids)
        rates[name] = float(np.mean(det.found))
        assert np.all(np.asarray(det.class_id)[np.asarray(det.found)] == class_id(name))
        # Without noise every one of these views passes all thresholds, with a margin.
        want = [
            ref.detect(
                *f,
                TABLE,
                class_id(name),
                RED,
                np.asarray(POSE.position),
                0.3,
                0.0,
                CAM256,
                gd.DEFAULT_DETECTOR,
                LOOKALIKES,
                gd.silhouette_areas(),
                len(COLOURS),
            )
            for f in frames[:1]
        ]
        assert all(w["found"] and w["confidence"] > 0.6 for w in want)
    # Misses (~1.1 % at these confidences) are what remains; 64 frames per category.
    assert min(rates.values()) >= 0.93, rates
    assert np.mean(list(rates.values())) >= 0.96, rates


N_EPISODES, N_FRAMES = 400, 4


def _episode_rates(frame, goal, colour):
    """found bool[N_EPISODES, N_FRAMES]: one identity key per episode, a key per frame."""
    n = N_EPISODES * N_FRAMES
    stack = [np.broadcast_to(x, (n, *x.shape)) for x in frame]
    ids = jnp.repeat(jax.random.split(jax.random.PRNGKey(7), N_EPISODES), N_FRAMES, axis=0)
    keys = jax.random.split(jax.random.PRNGKey(8), n)
    det = _DETECT32(*stack, jnp.full(n, goal), jnp.full(n, colour), keys, ids)
    return np.asarray(det.found).reshape(N_EPISODES, N_FRAMES)


def test_distractors_and_lookalikes_rarely_accepted():
    params = gd.DEFAULT_DETECTOR
    tent = _put(_blank(CAM32), TENT, 1, (13, 19), (13, 20), 15.0)  # a red tent, 15 m away
    goal = _episode_rates(tent, TENT, RED)
    assert goal.mean() > 0.97
    # The same tent when a blue tent is asked for: a distractor.
    distractor = _episode_rates(tent, TENT, BLUE)
    consistent = distractor.mean(axis=1) >= 0.75  # accepted in (nearly) every frame
    assert 0.01 <= consistent.mean() <= 0.06, consistent.mean()  # ~distractor_confusion_prob
    sporadic = distractor[~consistent].mean()  # the per-frame confusion alone
    assert sporadic < 0.02, sporadic
    # Persistence: per episode, acceptance is nearly all or nothing.
    per_episode = distractor.mean(axis=1)
    assert np.mean((per_episode > 0) & (per_episode < 0.75)) < 0.05
    # An umbrella when a tent is asked for: a look-alike, rarer still.
    umbrella = _put(_blank(CAM32), UMBRELLA, 1, (13, 19), (13, 20), 15.0)
    lookalike = _episode_rates(umbrella, TENT, RED)
    assert lookalike.mean() < distractor.mean() and lookalike.mean() < 0.015
    expected = params.lookalike_confusion_prob + params.lookalike_frame_prob
    assert lookalike.mean() <= 3 * expected + 0.002


def test_misses_more_often_for_small_far_goals():
    near = _put(_blank(CAM32), CAR, 1, (12, 20), (10, 22), 12.0)  # 96 px at 12 m
    far = _put(_blank(CAM32, 80.0), CAR, 1, (15, 17), (15, 17), 62.0)  # 4 px at 62 m
    found_near = _episode_rates(near, CAR, RED)
    found_far = _episode_rates(far, CAR, RED)
    assert found_near.mean() > 0.97
    assert found_far.mean() < found_near.mean() - 0.1
    # Misses, not thresholds: the noise-free far car is accepted.
    assert ref.detect(
        *far,
        TABLE,
        CAR,
        RED,
        np.asarray(POSE.position),
        0.3,
        0.0,
        CAM32,
        gd.DEFAULT_DETECTOR,
        LOOKALIKES,
        gd.silhouette_areas(),
        len(COLOURS),
    )["found"]


def test_nothing_beyond_70_m():
    huge = _put(_blank(CAM32, 99.0), CAR, 1, (2, 30), (2, 30), 71.0)
    assert not _episode_rates(huge, CAR, RED).any()
    closer = _put(_blank(CAM32, 99.0), CAR, 1, (2, 30), (2, 30), 60.0)
    assert _episode_rates(closer, CAR, RED).mean() > 0.5


def test_seed_determinism():
    frame = _blank()
    _put(frame, CAR, 1, (28, 36), (8, 22), 12.0)
    _put(frame, CAR, 2, (30, 35), (44, 52), 18.0)
    _put(frame, BUS, 1, (10, 16), (20, 40), 25.0)
    _put(frame, CAR, 3, (50, 52), (30, 35), 12.0)  # partly hidden (10 of ~21 px): quality < 1

    def run(key, identity):
        return _np(candidates(*frame, TABLE, CAR, RED, POSE, CAM, key, identity_key=identity))

    a, b = run(KEY, IDENTITY), run(KEY, IDENTITY)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    c, d = run(jax.random.PRNGKey(9), IDENTITY), run(KEY, jax.random.PRNGKey(9))
    assert not np.array_equal(a["confidence"], c["confidence"])
    assert not np.array_equal(a["text_score"], d["text_score"])
    np.testing.assert_array_equal(a["confidence"], d["confidence"])  # box noise is per frame


def test_exact_params_ignore_keys():
    frame = _random_frame(np.random.default_rng(3), CAM)
    want = _np(candidates(*frame, TABLE, CAR, RED, POSE, CAM, None))
    got = _np(candidates(*frame, TABLE, CAR, RED, POSE, CAM, KEY, DetectorParams.exact(), IDENTITY))
    for name in want:
        np.testing.assert_allclose(got[name], want[name], rtol=1e-6, err_msg=name)


def test_colour_entries_and_goal_ids():
    frame = _put(_blank(), CAR, 5, (24, 40), (20, 44), 12.0)  # instance 5: no colour entry
    for colour in (0, RED, BLUE):  # uncoloured objects contradict no description
        det = detect(*frame, TABLE, CAR, colour, POSE, CAM, None)
        assert bool(det.found) and float(det.text_score) == pytest.approx(0.88)
    table = TABLE.copy()
    table[CAR, 5] = 200  # an out-of-range colour id reads as "none"
    assert bool(detect(*frame, table, CAR, BLUE, POSE, CAM, None).found)
    for goal in (0, -1, 200, BUS):  # air, out of table, a class not in view (bus: car is a
        det = _np(detect(*frame, TABLE, goal, 0, POSE, CAM, None))  # look-alike: text 0.3)
        assert not det["found"] and det["class_id"] == 0 and det["pixels"] == 0
        np.testing.assert_array_equal(det["point"], np.asarray(POSE.position))


def test_bad_depth_pixels_ignored():
    position, yaw = np.array([0.0, 0.0, 10.0]), -0.4
    frame = _put(_blank(distance=15.0), CAR, 1, (20, 40), (20, 40), 15.0)
    rng = np.random.default_rng(5)
    bad = rng.random(frame[2].shape) < 0.3
    frame[2][bad] = rng.choice(BAD_VALUES + (CAM.max_depth, 1e9), bad.sum())
    want = _compare(frame, CAR, RED, position, yaw, 0.0, CAM, DetectorParams())
    assert want["found"] and want["pixels"] == int((~bad[20:40, 20:40]).sum())
    frame[2][frame[0] == CAR] = np.nan  # every car pixel invalid: nothing, no NaN
    got = _np(
        detect(*frame, TABLE, CAR, RED, make_pose(position, yaw), CAM, KEY, identity_key=IDENTITY)
    )
    assert not got["found"] and got["pixels"] == 0
    np.testing.assert_array_equal(got["point"], position.astype(np.float32))


def test_non_finite_pose_finds_nothing_and_stays_finite():
    frame = _put(_blank(distance=15.0), CAR, 1, (20, 40), (20, 40), 15.0)
    for position, yaw in (([np.nan, 1.0, 2.0], 0.0), ([0.0, 1.0, 2.0], np.inf)):
        got = _np(
            detect(
                *frame, TABLE, CAR, RED, make_pose(position, yaw), CAM, KEY, identity_key=IDENTITY
            )
        )
        assert not got["found"] and got["pixels"] == 0
        assert all(np.all(np.isfinite(v)) for v in got.values())


def test_vmap_and_jit_equal_a_loop():
    rng = np.random.default_rng(7)
    frames = [_random_frame(rng, CAM) for _ in range(4)]
    labels, instances, depth = (np.stack(x) for x in zip(*frames, strict=True))
    goals = np.array([CAR, CAR, TENT, BUS], np.int32)
    colours = np.array([RED, 0, BLUE, RED], np.int32)
    keys = jax.random.split(KEY, 4)
    ids = jax.random.split(IDENTITY, 4)
    batched = _DETECT64(labels, instances, depth, goals, colours, keys, ids)
    for i in range(4):
        single = detect(
            labels[i],
            instances[i],
            depth[i],
            TABLE,
            int(goals[i]),
            int(colours[i]),
            POSE,
            CAM,
            keys[i],
            identity_key=ids[i],
        )
        for name, value in single._asdict().items():
            np.testing.assert_allclose(
                np.asarray(getattr(batched, name))[i],
                np.asarray(value),
                rtol=1e-6,
                atol=1e-5,
                err_msg=name,
            )


def _args(**change):
    args = {
        "labels": np.zeros((64, 64), np.uint8),
        "instances": np.zeros((64, 64), np.uint8),
        "depth": np.ones((64, 64), np.float32),
        "colour_table": TABLE,
        "goal_class": CAR,
        "goal_colour": RED,
        "pose": make_pose([0.0, 0.0, 0.0], 0.0),
        "camera": CAM,
        "key": None,
        "params": DetectorParams(),
        "identity_key": None,
    }
    args.update(change)
    return args


@pytest.mark.parametrize(
    "change, match",
    [
        ({"labels": np.zeros((64, 63), np.uint8)}, "labels must have shape"),
        ({"labels": np.zeros((64, 64), np.float32)}, "labels must be an integer"),
        ({"instances": np.zeros((63, 64), np.uint8)}, "instances must have shape"),
        ({"instances": np.zeros((64, 64), bool)}, "instances must be an integer"),
        ({"depth": np.zeros((63, 64), np.float32)}, "depth must have shape"),
        ({"depth": np.zeros((64, 64), np.int32)}, "depth must be a floating"),
        ({"depth": [1.0, 2.0]}, "depth must have shape"),
        ({"colour_table": np.zeros((C, 8), np.uint8)}, "colour_table must have shape"),
        ({"colour_table": np.zeros((C, 256), np.float32)}, "colour_table must be an integer"),
        ({"goal_class": np.array([15, 16])}, "goal_class must have shape"),
        ({"goal_class": 15.0}, "goal_class must be an integer"),
        ({"goal_colour": np.array([1])}, "goal_colour must have shape"),
        ({"pose": make_pose([0.0, 0.0], 0.0)}, r"pose.position must have shape \(3,\)"),
        ({"pose": ([0.0, 0.0, 0.0], 0.0, 0.0)}, "pose must be a geometry.Pose"),
        ({"camera": (64, 64)}, "camera must be a geometry.Camera"),
        ({"params": {"box_threshold": 0.3}}, "params must be a DetectorParams"),
        ({"key": np.zeros(4, np.uint32)}, "key must be a PRNG key"),
        ({"identity_key": "seed"}, "identity_key must be a PRNG key"),
    ],
)
def test_bad_arguments_raise(change, match):
    with pytest.raises(ValueError, match=match):
        detect(**_args(**change))
    with pytest.raises(ValueError, match=match):
        candidates(**_args(**change))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"box_threshold": 1.5},
        {"text_threshold": -0.1},
        {"min_box_fraction": -0.1},
        {"area_scale": 0.0},
        {"max_range": math.inf},
        {"max_range": -1.0},
        {"max_candidates": 0},
        {"box_noise": -0.1},
        {"distractor_confusion_prob": 2.0},
    ],
)
def test_bad_params_raise(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        DetectorParams(**kwargs)


def test_detection_fields():
    assert Detection._fields == (
        "found",
        "confidence",
        "text_score",
        "box",
        "pixels",
        "point",
        "class_id",
        "instance",
    )
    assert dataclasses.is_dataclass(DetectorParams)
