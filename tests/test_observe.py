"""The fused frame (`sim.observe.render_and_mark`, one Warp pass over the rays) is held to its
reference, the JAX render followed by `maps.mark`: depth, labels, instances, each pixel's
depth-point voxel and the marked sets bit for bit, closest depths exactly."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_render as ref

from apex_jax.core import maps
from apex_jax.core.geometry import Camera, GridSpec, make_pose
from apex_jax.sim.observe import render_and_mark
from apex_jax.sim.render import RenderParams, build_accel

pytest.importorskip("warp")

SCENE = GridSpec(shape=(48, 40, 16), voxel_size=1.0, origin=(0.0, 0.0, 0.0))
MAP = GridSpec(shape=(8, 8, 4), voxel_size=5.0, origin=(-20.0, -20.0, -10.0))
CAM = Camera(width=12, height=10, fov_deg=90.0, max_depth=40.0)
SHORT = maps.MapParams(max_range=25.0)  # shorter than max_depth: the clip is exercised


def _stack(seed, scenes=2):
    rng = np.random.default_rng(seed)
    labels = np.stack([ref.random_boxes(rng, SCENE.shape, n_boxes=10) for _ in range(scenes)])
    labels[1:, :, :, 0] = 3  # a ground plane in the later scenes
    instances = (labels * 7 + np.arange(SCENE.shape[2], dtype=np.uint8)) % 250
    accel = np.stack([build_accel(x) for x in labels])
    return jnp.asarray(labels), jnp.asarray(accel), jnp.asarray(instances.astype(np.uint8))


def _poses(rng, n, grid_aligned):
    """Camera poses in the scene: free (any yaw, pitch) or the env's (voxel centres, cardinal
    yaws, level), where rays pass exactly through edges and the tie rule decides."""
    if grid_aligned:
        position = rng.integers(2, 30, (n, 3)).astype(np.float32) + 0.5
        position[:, 2] = rng.integers(1, 12, n) + 0.5
        return make_pose(position, rng.integers(0, 4, n) * (math.pi / 2), np.zeros(n))
    position = rng.uniform((-4, -4, 0.5), (52, 44, 15), (n, 3))
    return make_pose(position, rng.uniform(-math.pi, math.pi, n), rng.uniform(-1.2, 0.3, n))


def _both(stack, index, pose, offset, params):
    labels, accel, instances = stack
    out = {}
    for backend in ("jax", "warp"):
        render_params = RenderParams(backend=backend)
        map_params = dataclasses.replace(params, backend=backend)

        def one(i, p, o, render_params=render_params, map_params=map_params):
            return render_and_mark(
                labels, accel, instances, i, p, o, CAM, SCENE, MAP, render_params, map_params
            )

        out[backend] = jax.jit(jax.vmap(one))(index, pose, offset)
    return out


def _assert_same(out):
    (frame_a, marks_a), (frame_b, marks_b) = out["jax"], out["warp"]
    for a, b in zip(frame_a, frame_b, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for field in maps.FrameMarks._fields:
        a, b = np.asarray(getattr(marks_a, field)), np.asarray(getattr(marks_b, field))
        np.testing.assert_array_equal(a, b, err_msg=field)


@pytest.mark.parametrize("grid_aligned", [False, True], ids=["free", "grid-aligned"])
@pytest.mark.parametrize("params", [maps.MapParams(), SHORT], ids=["50m", "25m"])
def test_fused_frame_equals_render_then_mark(grid_aligned, params):
    rng = np.random.default_rng(int(grid_aligned) + 2 * int(params.max_range))
    n = 6
    pose = _poses(rng, n, grid_aligned)
    offset = jnp.asarray(rng.uniform(5, 30, (n, 3)), jnp.float32)
    index = jnp.asarray(rng.integers(0, 2, n), jnp.int32)
    out = _both(_stack(3), index, pose, offset, params)
    marks = out["jax"][1]
    assert int(marks.visible.sum()) > 0 and int(marks.hit.sum()) > 0
    assert bool((np.asarray(out["jax"][0][1]) > 0).any())  # some rays hit
    _assert_same(out)


def test_fused_frame_bad_poses_mark_nothing():
    """A non-finite pose renders no returns and marks nothing in either form; a camera far
    outside the map grid marks only what its rays pass through."""
    rng = np.random.default_rng(11)
    pose = _poses(rng, 3, False)
    position = np.asarray(pose.position).copy()
    position[0, 1] = np.nan
    position[1] = (200.0, -150.0, 8.0)
    pose = make_pose(position, np.asarray(pose.yaw), np.asarray(pose.pitch))
    offset = jnp.zeros((3, 3), jnp.float32)
    out = _both(_stack(5), jnp.zeros(3, jnp.int32), pose, offset, maps.MapParams())
    _assert_same(out)
    marks = out["warp"][1]
    assert not bool(marks.visible[0].any()) and not bool(marks.hit[0].any())
    assert bool((np.asarray(out["warp"][0][0][0]) == CAM.max_depth).all())
