"""Simulated target grounding (`apex_jax.agent.grounding`) against the loop-by-loop reference
(`reference_grounding.py`), analytic frames, rendered scenes, and bad inputs.

Integer outputs (found, box, pixels) must match exactly; the confidence to float32 rounding and
the RP point to 1e-4 m per metre of depth. Random cases whose confidence lies within 1e-5 of the
threshold are skipped for `found` (float32 may decide either way); they are rare by construction.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_grounding as ref

from apex_jax.agent.grounding import (
    Detection,
    DetectorParams,
    detect,
    detection_confidence,
)
from apex_jax.geometry import Camera, GridSpec, make_pose
from apex_jax.sim.render import build_accel, render
from apex_jax.sim.scenes import class_id

CAR = class_id("car")
TENT = class_id("tent")
CAM = Camera(width=64, height=64, fov_deg=90.0, max_depth=100.0)
CAM_SMALL = Camera(width=16, height=12, fov_deg=90.0, max_depth=60.0)  # non-square
PARAMS_SMALL = DetectorParams(max_range=50.0, area_scale=0.02)  # confidences spread over [0, 1]
BAD_VALUES = (np.nan, np.inf, -np.inf, 0.0, -3.0)


def _np(detection: Detection) -> dict:
    return {k: np.asarray(v) for k, v in detection._asdict().items()}


def _compare(labels, depth, target, position, yaw, pitch, camera, params):
    got = _np(detect(labels, depth, target, make_pose(position, yaw, pitch), camera, params))
    want = ref.detect(labels, depth, target, position, yaw, pitch, camera, params)
    assert got["pixels"] == want["pixels"]
    assert got["box"].tolist() == want["box"]
    np.testing.assert_allclose(got["confidence"], want["confidence"], rtol=1e-5, atol=1e-6)
    if want["margin"] > 1e-5:
        assert bool(got["found"]) == want["found"]
        np.testing.assert_allclose(got["point"], want["point"], atol=1e-4 * camera.max_depth)
    assert np.all(np.isfinite(got["point"]))
    return want


def _random_frame(rng, camera):
    h, w = camera.height, camera.width
    labels = rng.choice(np.array([0, 9, 14, TENT], np.uint8), (h, w), p=[0.3, 0.3, 0.3, 0.1])
    for _ in range(rng.integers(0, 3)):  # rectangles of the target (one box spans them all)
        r, c = rng.integers(0, h), rng.integers(0, w)
        labels[r : r + rng.integers(1, 6), c : c + rng.integers(1, 8)] = CAR
    if rng.random() < 0.5:
        labels[rng.random((h, w)) < 0.03] = CAR
    depth = rng.uniform(1.0, 70.0, (h, w))
    depth[rng.random((h, w)) < 0.1] = camera.max_depth * rng.choice([1.0, 2.0])
    bad = rng.random((h, w)) < 0.1
    depth[bad] = rng.choice(BAD_VALUES, bad.sum())
    return labels, depth.astype(np.float32)


@pytest.mark.parametrize("camera, params", [(CAM_SMALL, PARAMS_SMALL), (CAM, DetectorParams())])
def test_matches_reference_random_frames(camera, params):
    rng = np.random.default_rng(0 if camera is CAM else 1)
    found = 0
    for _ in range(12):
        labels, depth = _random_frame(rng, camera)
        position = rng.uniform(-50.0, 50.0, 3)
        yaw, pitch = rng.uniform(-math.pi, math.pi), rng.choice([0.0, -math.pi / 2, -0.6])
        found += _compare(labels, depth, CAR, position, yaw, pitch, camera, params)["found"]
    assert 0 < found < 12  # both outcomes are exercised


def _flat_target(distance, rows, cols, camera=CAM):
    """Frame where a flat target face perpendicular to the optical axis fills rows x cols."""
    depth = np.full((camera.height, camera.width), distance, np.float32)
    labels = np.zeros((camera.height, camera.width), np.uint8)
    labels[:] = 1  # grass behind (same depth: only the label separates it)
    labels[rows[0] : rows[1], cols[0] : cols[1]] = CAR
    return labels, depth


def test_flat_face_at_known_depth_is_grounded_within_a_voxel():
    position, yaw, distance = np.array([3.0, -7.0, 12.0]), 0.7, 25.0
    labels, depth = _flat_target(distance, (20, 36), (24, 40))
    got = _np(detect(labels, depth, CAR, make_pose(position, yaw), CAM))
    # Rows 20..35 centre on v = 28 (4 px above the image centre), columns 24..39 on u = 32.
    up = distance * 4.0 / CAM.focal
    forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    centre = position + distance * forward + np.array([0.0, 0.0, up])
    assert got["found"] and got["pixels"] == 256
    assert got["box"].tolist() == [20, 24, 35, 39]
    assert np.linalg.norm(got["point"] - centre) < 1.0  # within a 1 m scene voxel
    np.testing.assert_allclose(got["point"], centre, atol=1e-3)  # and in fact exact


GRID = GridSpec(shape=(40, 32, 20), voxel_size=1.0, origin=(0.0, 0.0, 0.0))
BOX_LO, BOX_HI = np.array([20.0, 14.0, 0.0]), np.array([25.0, 19.0, 4.0])  # metres, a car block


def _box_scene():
    labels = np.zeros(GRID.shape, np.uint8)
    lo, hi = BOX_LO.astype(int), BOX_HI.astype(int)
    labels[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = CAR
    labels[30:, :, :] = 9  # a building wall behind it
    return labels


def _render_detect(position, yaw, pitch):
    labels = _box_scene()
    pose = make_pose(position, yaw, pitch)
    image_depth, image_labels = render(labels, build_accel(labels), pose, CAM, GRID)
    got = _np(detect(image_labels, image_depth, CAR, pose, CAM))
    want = _compare(np.asarray(image_labels), np.asarray(image_depth), CAR, position, yaw,
                    pitch, CAM, DetectorParams())
    return got, want


def test_rendered_box_front_face():
    got, _ = _render_detect(np.array([5.0, 16.5, 2.0]), 0.0, 0.0)
    face_centre = np.array([20.0, 16.5, 2.0])  # the visible face is the plane x = 20 m
    assert got["found"]
    assert np.linalg.norm(got["point"] - face_centre) < 1.0


def test_rendered_box_seen_from_above():
    got, _ = _render_detect(np.array([10.0, 16.5, 14.0]), 0.0, -math.pi / 4)
    assert got["found"] and got["pixels"] > 50
    # Top and front faces are visible: the estimate lies on the block's surface, within 1 m.
    assert np.all(got["point"] >= BOX_LO - 1.0) and np.all(got["point"] <= BOX_HI + 1.0)


def test_no_target_pixels_not_found():
    position = np.array([1.0, 2.0, 30.0])
    labels, depth = _flat_target(20.0, (0, 0), (0, 0))
    for target in (CAR, 0):  # no car anywhere; air (0) is never a target, even where "seen"
        labels_ = labels if target else np.zeros_like(labels)
        got = _np(detect(labels_, depth, target, make_pose(position, 0.0), CAM))
        assert not got["found"] and got["pixels"] == 0 and got["confidence"] == 0.0
        assert got["box"].tolist() == [0, 0, 0, 0]
        np.testing.assert_array_equal(got["point"], position.astype(np.float32))


def test_small_boxes_dropped():
    assert DetectorParams().min_box_side(64) == 3  # 20/512 * 64 = 2.5 -> 3
    assert DetectorParams().min_box_side(256) == 10
    assert DetectorParams().min_box_side(512) == 20
    assert DetectorParams(min_box_fraction=0.0).min_box_side(64) == 1
    # A confident but thin box: 2 x 40 px at 10 m (confidence ~0.87) is dropped.
    labels, depth = _flat_target(10.0, (30, 32), (10, 50))
    thin = _np(detect(labels, depth, CAR, make_pose([0.0, 0.0, 5.0], 0.0), CAM))
    assert thin["confidence"] > 0.8 and thin["box"].tolist() == [30, 10, 31, 49]
    assert not thin["found"]
    labels, depth = _flat_target(10.0, (30, 33), (10, 50))  # 3 rows: accepted
    assert bool(detect(labels, depth, CAR, make_pose([0.0, 0.0, 5.0], 0.0), CAM).found)


def test_far_or_tiny_target_not_found_near_one_found():
    pose = make_pose([0.0, 0.0, 20.0], 1.0)
    labels, depth = _flat_target(60.0, (30, 33), (30, 33))  # 9 px at 60 m
    far = _np(detect(labels, depth, CAR, pose, CAM))
    assert not far["found"] and 0.0 < far["confidence"] < 0.3
    for distance in (10.0, 25.0, 40.0):  # 6 x 6 = 36 px (a few dozen) at 10-40 m
        labels, depth = _flat_target(distance, (30, 36), (30, 36))
        assert bool(detect(labels, depth, CAR, pose, CAM).found), distance
    labels, depth = _flat_target(75.0, (0, 64), (0, 64))  # anything beyond 70 m is rejected
    assert not bool(detect(labels, depth, CAR, pose, CAM).found)


def test_confidence_model_shape():
    params = DetectorParams()
    pixels = jnp.array([0, 5, 20, 80, 400])
    conf = np.asarray(detection_confidence(pixels, jnp.full(5, 20.0), 4096, params))
    assert conf[0] == 0.0 and np.all(np.diff(conf) > 0) and conf[-1] <= 0.8 + 1e-6
    depths = jnp.array([0.5, 10.0, 50.0, 99.0, 100.0, 300.0])
    conf = np.asarray(detection_confidence(jnp.full(6, 30), depths, 4096, params))
    assert np.all(np.diff(conf[:5]) < 0) and conf[4] == 0.0 and conf[5] == 0.0


def test_bad_depth_pixels_ignored():
    position, yaw = np.array([0.0, 0.0, 10.0]), -0.4
    labels, depth = _flat_target(15.0, (20, 40), (20, 40))
    rng = np.random.default_rng(5)
    bad = rng.random(depth.shape) < 0.3
    depth[bad] = rng.choice(BAD_VALUES + (CAM.max_depth, 1e9), bad.sum())
    want = _compare(labels, depth, CAR, position, yaw, 0.0, CAM, DetectorParams())
    assert want["found"] and want["pixels"] < 400
    # Every target pixel invalid: nothing found, point is the camera, no NaN anywhere.
    depth[labels == CAR] = np.nan
    got = _np(detect(labels, depth, CAR, make_pose(position, yaw), CAM))
    assert not got["found"] and got["pixels"] == 0
    np.testing.assert_array_equal(got["point"], position.astype(np.float32))


def test_non_finite_pose_finds_nothing_and_stays_finite():
    labels, depth = _flat_target(15.0, (20, 40), (20, 40))
    for position, yaw in (([np.nan, 1.0, 2.0], 0.0), ([0.0, 1.0, 2.0], np.inf)):
        got = _np(detect(labels, depth, CAR, make_pose(position, yaw), CAM))
        assert not got["found"] and got["pixels"] == 0
        assert np.all(np.isfinite(got["point"])) and np.isfinite(got["confidence"])


def test_vmap_and_jit_equal_a_loop():
    rng = np.random.default_rng(7)
    frames = [_random_frame(rng, CAM_SMALL) for _ in range(4)]
    labels = np.stack([f[0] for f in frames])
    depth = np.stack([f[1] for f in frames])
    targets = np.array([CAR, CAR, TENT, 9], np.int32)
    positions = rng.uniform(-20.0, 20.0, (4, 3)).astype(np.float32)
    yaws = rng.uniform(-3.0, 3.0, 4).astype(np.float32)

    def one(lab, dep, target, position, yaw):
        return detect(lab, dep, target, make_pose(position, yaw), CAM_SMALL, PARAMS_SMALL)

    batched = jax.jit(jax.vmap(one))(labels, depth, targets, positions, yaws)
    for i in range(4):
        single = one(labels[i], depth[i], int(targets[i]), positions[i], yaws[i])
        for name, value in single._asdict().items():
            np.testing.assert_allclose(np.asarray(getattr(batched, name))[i], np.asarray(value),
                                       rtol=1e-6, atol=1e-5, err_msg=name)


@pytest.mark.parametrize(
    "change, match",
    [
        ({"labels": np.zeros((64, 63), np.uint8)}, "labels must have shape"),
        ({"labels": np.zeros((64, 64), np.float32)}, "labels must be an integer"),
        ({"depth": np.zeros((63, 64), np.float32)}, "depth must have shape"),
        ({"depth": np.zeros((64, 64), np.int32)}, "depth must be a floating"),
        ({"depth": [1.0, 2.0]}, "depth must have shape"),
        ({"target_class": np.array([15, 16])}, "target_class must have shape"),
        ({"target_class": 15.0}, "target_class must be an integer"),
        ({"pose": make_pose([0.0, 0.0], 0.0)}, r"pose.position must have shape \(3,\)"),
        ({"pose": ([0.0, 0.0, 0.0], 0.0, 0.0)}, "pose must be a geometry.Pose"),
        ({"camera": (64, 64)}, "camera must be a geometry.Camera"),
        ({"params": {"box_threshold": 0.3}}, "params must be a DetectorParams"),
    ],
)
def test_bad_arguments_raise(change, match):
    args = {
        "labels": np.zeros((64, 64), np.uint8),
        "depth": np.ones((64, 64), np.float32),
        "target_class": CAR,
        "pose": make_pose([0.0, 0.0, 0.0], 0.0),
        "camera": CAM,
        "params": DetectorParams(),
    }
    args.update(change)
    with pytest.raises(ValueError, match=match):
        detect(**args)


@pytest.mark.parametrize(
    "kwargs",
    [{"box_threshold": 1.5}, {"min_box_fraction": -0.1}, {"area_scale": 0.0},
     {"max_range": math.inf}, {"max_range": -1.0}],
)
def test_bad_params_raise(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        DetectorParams(**kwargs)
