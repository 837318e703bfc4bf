"""The task builder's visibility checks (`apex_jax.sim.visibility`): pixels rendered alone
(`render.render_batch`'s pixels) are the full frame's, the windows a box bounds hold every
pixel whose ray meets the box (a float64 loop reference), and counts from windows are the
whole frames'.
Small scenes (tests/tiny.py)."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax.numpy as jnp
import numpy as np
import pytest
import reference_render as ref
from hypothesis import given, settings
from hypothesis import strategies as st
from tiny import SPEC, TASKS

from apex_jax.core.geometry import Camera, make_pose
from apex_jax.core.raycast import BACKENDS
from apex_jax.sim import render, visibility
from apex_jax.sim.scenes import build_scene, grid
from apex_jax.sim.tasks import sample_tasks, scene_stack

GRID = grid(SPEC)


@functools.cache
def _scene(seed: int = 4, style: str = "park"):
    scene = build_scene(seed, style, SPEC)
    labels = jnp.asarray(scene.labels[None])
    accel = jnp.asarray(render.build_accel(scene.labels[None]))
    return scene, labels, accel, jnp.asarray(scene.instance_ids[None])


def _poses(rng, n, centre=None, spread=40.0):
    centre = np.array(SPEC.extent) / 2 if centre is None else centre
    positions = centre + rng.uniform(-spread, spread, (n, 3)) * [1.0, 1.0, 0.25]
    positions[:, 2] = np.clip(positions[:, 2], 3.0, SPEC.extent[2] - 3.0)
    yaws = rng.uniform(-math.pi, math.pi, n)
    yaws[: min(n, 4)] = np.arange(min(n, 4)) * math.pi / 2  # the builder's cardinal headings
    return positions, yaws


@pytest.mark.parametrize("backend", BACKENDS)
def test_pixels_rendered_alone_are_the_full_frames(backend):
    _, labels, accel, instances = _scene()
    rng = np.random.default_rng(0)
    params = render.RenderParams(backend=backend)
    camera = Camera(width=48, height=40, fov_deg=90.0, max_depth=60.0)
    positions, yaws = _poses(rng, 6)
    index = jnp.zeros(6, jnp.int32)
    full = render.render_batch(
        labels, accel, index, make_pose(positions, yaws), camera, GRID, params, instances
    )
    pixels = rng.integers(0, camera.width * camera.height, (6, 100)).astype(np.int32)
    alone = render.render_batch(
        labels, accel, index, make_pose(positions, yaws), camera, GRID, params, instances, pixels
    )
    for whole, part in zip(full, alone, strict=True):
        whole = np.asarray(whole).reshape(6, -1)
        np.testing.assert_array_equal(np.take_along_axis(whole, pixels, axis=1), part)


def test_render_batch_rejects_bad_pixels():
    _, labels, accel, _ = _scene()
    camera = Camera(width=8, height=8)
    poses = make_pose(np.zeros((2, 3)) + 20.0, np.zeros(2))
    index = jnp.zeros(2, jnp.int32)
    for bad, match in (
        (np.zeros((3, 4), np.int32), "pixels must have shape"),
        (np.zeros(4, np.int32), "pixels must have shape"),
        (np.zeros((2, 4), np.float32), "pixels must be"),
        (np.full((2, 4), 64, np.int32), r"pixels must lie in \[0, 64\)"),
        (np.full((2, 4), -1, np.int32), r"pixels must lie in \[0, 64\)"),
    ):
        with pytest.raises(ValueError, match=match):
            render.render_batch(labels, accel, index, poses, camera, GRID, pixels=bad)


def test_instance_boxes_are_the_boxes_of_their_voxels():
    scene, *_ = _scene()
    boxes = visibility.instance_boxes(scene.labels, scene.instance_ids, GRID)
    expected: dict = {}
    for i, j, k in np.argwhere(scene.instance_ids > 0):
        key = (int(scene.labels[i, j, k]), int(scene.instance_ids[i, j, k]))
        lo, hi = expected.get(key, ([i, j, k], [i, j, k]))
        expected[key] = (
            [min(a, b) for a, b in zip(lo, (i, j, k), strict=True)],
            [max(a, b) for a, b in zip(hi, (i, j, k), strict=True)],
        )
    assert set(boxes) == set(expected) and len(boxes) > 20
    size = GRID.voxel_size
    for key, (lo, hi) in expected.items():
        np.testing.assert_array_equal(boxes[key][0], np.array(lo) * size)
        np.testing.assert_array_equal(boxes[key][1], (np.array(hi) + 1) * size)


_coord = st.floats(-30.0, 30.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    lo=st.tuples(_coord, _coord, _coord),
    size=st.tuples(*[st.floats(0.2, 12.0)] * 3),
    yaw=st.floats(-math.pi, math.pi),
    width=st.integers(4, 24),
    height=st.integers(4, 24),
    fov=st.floats(40.0, 120.0),
    max_depth=st.floats(5.0, 60.0),
)
def test_windows_hold_every_pixel_whose_ray_meets_the_box(
    lo, size, yaw, width, height, fov, max_depth
):
    camera = Camera(width=width, height=height, fov_deg=fov, max_depth=max_depth)
    lo = np.array(lo)
    hi = lo + np.array(size)
    position = np.zeros(3)
    (r0, r1, c0, c1), *_ = visibility.pixel_windows((lo, hi), position[None], [yaw], camera)
    assert 0 <= r0 <= r1 <= height and 0 <= c0 <= c1 <= width
    seen = ref.box_pixels(width, height, fov, position, yaw, lo, hi, max_depth)
    outside = {(v, u) for v, u in seen if not (r0 <= v < r1 and c0 <= u < c1)}
    assert not outside, f"window {(r0, r1, c0, c1)} misses pixels {sorted(outside)[:5]}"


def test_windows_of_boxes_out_of_view_are_empty_and_no_box_is_the_whole_frame():
    camera = Camera(width=32, height=32, fov_deg=90.0, max_depth=50.0)
    lo, hi = np.array([-12.0, -1.0, -1.0]), np.array([-10.0, 1.0, 1.0])  # behind (yaw 0)
    far = (lo + 80.0 * np.array([1, 0, 0]) + [22.0, 0, 0], hi + [102.0, 0, 0])  # past 50 m
    beside = (np.array([-2.0, 30.0, -1.0]), np.array([2.0, 32.0, 1.0]))  # across the plane
    windows = visibility.pixel_windows(
        [(lo, hi), far, beside, None], np.zeros((4, 3)), np.zeros(4), camera
    )
    areas = (windows[:, 1] - windows[:, 0]) * (windows[:, 3] - windows[:, 2])
    np.testing.assert_array_equal(areas, [0, 0, 0, 32 * 32])
    around = (np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]))  # holds the camera
    np.testing.assert_array_equal(
        visibility.pixel_windows(around, np.zeros((1, 3)), [0.3], camera), [[0, 32, 0, 32]]
    )
    with pytest.raises(ValueError, match="one Box, or one"):
        visibility.pixel_windows([around] * 3, np.zeros((2, 3)), np.zeros(2), camera)


@pytest.mark.parametrize("backend", BACKENDS)
def test_counts_from_windows_are_the_whole_frames(backend):
    scene, labels, accel, instances = _scene(7, "waterfront")
    boxes = visibility.instance_boxes(scene.labels, scene.instance_ids, GRID)
    params = render.RenderParams(backend=backend)
    rng = np.random.default_rng(1)
    keys = sorted(boxes)
    camera = Camera(width=40, height=40, fov_deg=90.0, max_depth=100.0)
    seen = 0
    for trial in range(12):
        key = keys[rng.integers(len(keys))]
        centre = (boxes[key][0] + boxes[key][1]) / 2
        positions, yaws = _poses(rng, 8, centre, spread=8.0 if trial % 2 else 40.0)
        args = (labels, accel, instances, 0, positions, yaws, *key, camera, GRID, params)
        whole = visibility.instance_view(*args)
        windowed = visibility.instance_view(*args, box=boxes[key])
        for a, b in zip(whole, windowed, strict=True):
            np.testing.assert_array_equal(a, b)
        seen += int(np.any(whole[0]))
    assert seen >= 4  # the check saw the instance, not only empty frames
    # per-frame instances and boxes, some frames without a box
    pick = [keys[i] for i in rng.integers(len(keys), size=8)]
    positions, yaws = _poses(rng, 8, spread=30.0)
    targets, values = np.array(pick).T
    args = (labels, accel, instances, 0, positions, yaws, targets, values, camera, GRID, params)
    per_frame = [boxes[k] if i % 3 else None for i, k in enumerate(pick)]
    for a, b in zip(
        visibility.instance_view(*args), visibility.instance_view(*args, box=per_frame), strict=True
    ):
        np.testing.assert_array_equal(a, b)


def test_sampling_with_boxes_equals_sampling_on_whole_frames():
    """The builder renders only the windows its boxes bound; without boxes it renders whole
    frames. The tasks drawn, and the reasons candidates were refused, are the same."""
    scene = build_scene(5, "waterfront", SPEC)
    config = dataclasses.replace(TASKS, context_pixels=4, context_radius=15.0)
    stack = scene_stack(scene)
    drawn = []
    for boxes in (stack.boxes, {}):
        refused: dict[str, int] = {}
        got = sample_tasks(
            scene,
            3,
            [0, 9],
            config=config,
            stack=stack._replace(boxes=boxes),
            rejections=refused,
            max_tries=3000,
            at_least=0,
        )
        drawn.append(([t.to_json() for t in got], refused))
    assert drawn[0] == drawn[1]
    assert len(drawn[0][0]) >= 2 and "goal visible at the start" in drawn[0][1]
