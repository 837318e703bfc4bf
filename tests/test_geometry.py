"""Geometry (the paper's Reconstruction Projector, section 3.3) against hand values and the loop
reference in `reference.py`: intrinsics, back-projection, projection, world <-> voxel."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from hypothesis import given, settings
from hypothesis import strategies as st

from apex_jax.core.geometry import (
    Camera,
    GridSpec,
    backproject,
    intrinsics,
    make_pose,
    pixel_rays,
    project,
    valid_depth,
    voxel_center,
    voxel_centers,
    world_to_voxel,
)

# Non-square on purpose: swapping rows and columns, or width and height, must show.
CAM = Camera(width=12, height=8, fov_deg=90.0, max_depth=40.0)


def test_intrinsics_hand_values():
    fx, fy, cx, cy = intrinsics(Camera())
    assert (fx, fy, cx, cy) == pytest.approx((32.0, 32.0, 32.0, 32.0))
    fx, fy, cx, cy = intrinsics(Camera(width=16, height=8, fov_deg=60.0))
    assert fx == pytest.approx(16.0 / (2.0 * math.tan(math.radians(30.0))))
    assert fy == pytest.approx(fx)
    assert (cx, cy) == (8.0, 4.0)


def test_pixel_rays_hand_values():
    rays = np.asarray(pixel_rays(CAM))
    assert rays.shape == (8, 12, 3)
    f = 12.0 / 2.0  # fov 90: fx = W / 2
    # Pixel (v=0, u=0) is the top-left: left (+y) and up (+z) in the body frame.
    np.testing.assert_allclose(rays[0, 0], [1.0, (6.0 - 0.5) / f, (4.0 - 0.5) / f], rtol=1e-6)
    # Pixel (v=7, u=11) is the bottom-right.
    np.testing.assert_allclose(rays[7, 11], [1.0, -(11.5 - 6.0) / f, -(7.5 - 4.0) / f], rtol=1e-6)


def test_valid_depth_classes():
    cam = Camera(width=4, height=2, max_depth=10.0)
    depth = jnp.array([[1.0, 9.999, 10.0, 11.0], [0.0, -1.0, jnp.nan, jnp.inf]], jnp.float32)
    hit, no_return = valid_depth(depth, cam)
    np.testing.assert_array_equal(hit, [[True, True, False, False], [False] * 4])
    np.testing.assert_array_equal(no_return, [[False, False, True, True], [False] * 4])


def test_project_hand_values():
    """Known world points for simple poses: level, turned north, and looking straight down."""
    cam = Camera(width=16, height=16, fov_deg=90.0)  # fx = 8, centre (8, 8)
    level = make_pose([0.0, 0.0, 0.0], 0.0)
    uv, d = project(jnp.array([[10.0, 0.0, 0.0], [10.0, 10.0, 0.0], [10.0, 0.0, -5.0]]), level, cam)
    np.testing.assert_allclose(uv, [[8.0, 8.0], [0.0, 8.0], [8.0, 12.0]], atol=1e-5)
    np.testing.assert_allclose(d, [10.0, 10.0, 10.0], atol=1e-5)

    north = make_pose([1.0, 2.0, 3.0], math.pi / 2)
    uv, d = project(jnp.array([1.0, 12.0, 3.0]), north, cam)  # 10 m straight ahead
    np.testing.assert_allclose(uv, [8.0, 8.0], atol=1e-5)
    assert float(d) == pytest.approx(10.0, abs=1e-5)
    uv, _ = project(jnp.array([6.0, 12.0, 3.0]), north, cam)  # east = to the right
    np.testing.assert_allclose(uv, [12.0, 8.0], atol=1e-5)

    down = make_pose([0.0, 0.0, 20.0], 0.0, -math.pi / 2)
    uv, d = project(jnp.array([0.0, 0.0, 10.0]), down, cam)
    np.testing.assert_allclose(uv, [8.0, 8.0], atol=1e-4)
    assert float(d) == pytest.approx(10.0, abs=1e-4)
    # Looking down with yaw 0, the top of the image (smaller v) is towards +x.
    uv, _ = project(jnp.array([5.0, 0.0, 10.0]), down, cam)
    np.testing.assert_allclose(uv, [8.0, 4.0], atol=1e-4)


def _random_pose(rng):
    position = rng.uniform(-60.0, 60.0, 3)
    yaw = rng.uniform(-math.pi, math.pi)
    pitch = rng.uniform(-1.4, 1.4)
    return position, yaw, pitch


def _as_f32_pose(position, yaw, pitch):
    """The float32 pose the implementation sees, and its exact float64 values for the reference."""
    pose = make_pose(position, yaw, pitch)
    return pose, np.asarray(pose.position, np.float64), float(pose.yaw), float(pose.pitch)


@pytest.mark.parametrize("seed", range(4))
def test_backproject_matches_loop_reference(seed):
    rng = np.random.default_rng(seed)
    pose, pos, yaw, pitch = _as_f32_pose(*_random_pose(rng))
    depth = rng.uniform(0.5, 45.0, (CAM.height, CAM.width)).astype(np.float32)
    bad = rng.random(depth.shape) < 0.3
    depth[bad] = rng.choice([np.nan, np.inf, -np.inf, 0.0, -3.0, CAM.max_depth], bad.sum())
    points, valid = backproject(jnp.asarray(depth), pose, CAM)
    ref_points, ref_valid = ref.backproject(depth, pos, yaw, pitch, CAM)
    np.testing.assert_array_equal(np.asarray(valid), ref_valid)
    # Invalid pixels return the camera position (documented), so everything is comparable.
    np.testing.assert_allclose(np.asarray(points), ref_points, rtol=1e-5, atol=2e-4)


def test_backproject_nonfinite_pose_is_all_invalid():
    depth = jnp.full((CAM.height, CAM.width), 5.0)
    for position, yaw, pitch in [
        ([np.nan, 0, 0], 0.0, 0.0),
        ([0, 0, 0], np.inf, 0.0),
        ([0, 0, 0], 0.0, np.nan),
    ]:
        _, valid = backproject(depth, make_pose(position, yaw, pitch), CAM)
        assert not np.any(np.asarray(valid))


@settings(max_examples=40)
@given(
    seed=st.integers(0, 2**31 - 1),
    v=st.integers(0, CAM.height - 1),
    u=st.integers(0, CAM.width - 1),
    d=st.floats(0.5, 39.0),
)
def test_backproject_then_project_roundtrip(seed, v, u, d):
    """Pixel + depth -> world point -> pixel centre and the same planar depth."""
    pose, *_ = _as_f32_pose(*_random_pose(np.random.default_rng(seed)))
    depth = jnp.full((CAM.height, CAM.width), jnp.nan).at[v, u].set(d)
    points, valid = backproject(depth, pose, CAM)
    assert bool(valid[v, u]) and int(np.sum(np.asarray(valid))) == 1
    uv, planar = project(points[v, u], pose, CAM)
    np.testing.assert_allclose(np.asarray(uv), [u + 0.5, v + 0.5], atol=2e-3)
    assert float(planar) == pytest.approx(np.float32(d), rel=1e-5, abs=2e-4)


@settings(max_examples=30)
@given(
    seed=st.integers(0, 2**31 - 1),
    v=st.integers(0, CAM.height - 1),
    u=st.integers(0, CAM.width - 1),
    d=st.floats(0.5, 39.0),
)
def test_project_then_backproject_roundtrip(seed, v, u, d):
    """A world point built by the reference at pixel (v, u)'s centre projects there, and
    back-projecting the depth it reports returns the point."""
    pose, pos, yaw, pitch = _as_f32_pose(*_random_pose(np.random.default_rng(seed)))
    point = ref.pixel_point(v, u, d, pos, yaw, pitch, CAM)
    uv, planar = project(jnp.asarray(point, jnp.float32), pose, CAM)
    np.testing.assert_allclose(np.asarray(uv), [u + 0.5, v + 0.5], atol=2e-3)
    assert float(planar) == pytest.approx(d, rel=1e-5, abs=2e-4)
    depth = jnp.full((CAM.height, CAM.width), -1.0).at[v, u].set(planar)
    points, _ = backproject(depth, pose, CAM)
    np.testing.assert_allclose(np.asarray(points[v, u]), point, rtol=1e-5, atol=2e-4)


def test_world_to_voxel_hand_values():
    grid = GridSpec()  # 40 x 40 x 10 at 5 m from (-100, -100, -25)
    points = jnp.array(
        [
            [0.0, 0.0, 0.0],  # the episode start: corner, floors to (20, 20, 5)
            [-100.0, -100.0, -25.0],  # low corner of voxel 0
            [99.9, 99.9, 24.9],  # last voxel
            [-97.5, 12.4, 3.0],
            [100.0, 0.0, 0.0],  # upper face of the grid: outside (half-open)
            [-100.01, 0.0, 0.0],
            [0.0, 0.0, 25.0],
            [np.nan, 0.0, 0.0],
        ]
    )
    ijk, inside = world_to_voxel(points, grid)
    ijk = np.asarray(ijk)
    assert ijk.dtype == np.int32
    np.testing.assert_array_equal(ijk[:4], [[20, 20, 5], [0, 0, 0], [39, 39, 9], [0, 22, 5]])
    np.testing.assert_array_equal(inside, [True] * 4 + [False] * 4)
    np.testing.assert_array_equal(ijk[7], [0, 0, 0])  # documented: non-finite -> index 0


def test_world_to_voxel_matches_reference():
    grid = GridSpec(shape=(7, 5, 3), voxel_size=2.5, origin=(-3.0, 4.0, -1.0))
    rng = np.random.default_rng(0)
    points = rng.uniform(-8.0, 20.0, (500, 3)).astype(np.float32)
    ijk, inside = world_to_voxel(jnp.asarray(points), grid)
    for n, p in enumerate(points):
        expected = ref.point_voxel(p.astype(np.float64), grid)
        if ref.near_face(ref.grid_coords(p, grid)):
            continue  # float32 may round either way
        assert bool(inside[n]) == (expected is not None), p
        if expected is not None:
            assert tuple(int(c) for c in ijk[n]) == expected, p


def test_voxel_center_hand_values():
    grid = GridSpec()
    np.testing.assert_allclose(voxel_center(jnp.array([20, 20, 5]), grid), [2.5, 2.5, 2.5])
    np.testing.assert_allclose(voxel_center(jnp.array([0, 39, 9]), grid), [-97.5, 97.5, 22.5])
    centers = np.asarray(voxel_centers(grid))
    assert centers.shape == (40, 40, 10, 3)
    np.testing.assert_allclose(centers[0, 0, 0], [-97.5, -97.5, -22.5])
    np.testing.assert_allclose(centers[3, 7, 2], [-82.5, -62.5, -12.5])
    # Every centre maps back to its own voxel.
    ijk, inside = world_to_voxel(jnp.asarray(centers), grid)
    assert bool(np.all(np.asarray(inside)))
    np.testing.assert_array_equal(np.asarray(ijk)[3, 7, 2], [3, 7, 2])
    np.testing.assert_array_equal(np.asarray(ijk)[39, 0, 9], [39, 0, 9])
