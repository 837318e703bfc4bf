"""The three maps (`apex_jax.core.maps`, paper eq. 1-4 and 8) and the egocentric crops, against the
loop references in `reference.py`, hand-built cases, and invariants over successive updates.

Comparisons tolerate only what float32 rounding can change: voxels whose obstacle/attraction
outcome hinges on a depth point within 1e-4 voxel of a face (`ambiguous`), and voxels a ray only
grazes (visible_may but not visible_must). Everything else must match exactly or to float32
precision. Fixed-seed comparisons also check that such tolerated voxels are rare.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from hypothesis import given, settings
from hypothesis import strategies as st

from apex_jax.core import maps
from apex_jax.core.geometry import Camera, GridSpec, Pose, make_pose
from apex_jax.core.maps import CropSpec, MapParams, MapState, crop, init, update, update_batch

# 50 x 50 x 25 m at 5 m; the camera's max_depth (30 m) is below max_range (35 m) so that
# no-return rays end at max_depth inside the range on the image centre, while far hits towards
# the image corners (Euclidean length up to 1.8 x planar depth) are cut at max_range.
GRID = GridSpec(shape=(10, 10, 5), voxel_size=5.0, origin=(-25.0, -25.0, -5.0))
CAM = Camera(width=16, height=12, fov_deg=90.0, max_depth=30.0)
PARAMS = MapParams(decay=0.06, gain=0.7, max_range=35.0, backend="jax")
K = 4
BAD_VALUES = (np.nan, np.inf, -np.inf, 0.0, -0.0, -2.0)


# ------------------------------------------------------------------------------------------
# Inputs
# ------------------------------------------------------------------------------------------


def random_state(rng, grid=GRID) -> MapState:
    """A non-trivial prior state: some voxels already seen at some depth, explored, occupied."""
    shape = grid.shape
    seen = rng.random(shape) < 0.4
    return MapState(
        attr=jnp.asarray(np.where(seen, rng.uniform(0.1, 1.0, shape), 0.0), jnp.float32),
        attr_depth=jnp.asarray(np.where(seen, rng.uniform(1.0, 30.0, shape), np.inf), jnp.float32),
        expl=jnp.asarray(rng.uniform(0.0, 2.0, shape) * (rng.random(shape) < 0.5), jnp.float32),
        obst=jnp.asarray(rng.random(shape) < 0.1),
    )


def random_depth(rng, camera=CAM, bad_fraction=0.15, no_return_fraction=0.1) -> np.ndarray:
    """Planar depth: a tilted plane plus noise (many pixels share voxels, so majorities and
    minima matter) or independent pixels, with bad and no-return pixels sprinkled in."""
    h, w = camera.height, camera.width
    if rng.random() < 0.6:
        vv, uu = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
        base = rng.uniform(3.0, 25.0) + rng.uniform(-0.6, 0.6) * uu + rng.uniform(-0.6, 0.6) * vv
        depth = base + rng.normal(0.0, 0.7, (h, w))
    else:
        depth = rng.uniform(0.3, camera.max_depth * 1.2, (h, w))
    depth = np.clip(depth, 0.2, None)
    no_return = rng.random((h, w)) < no_return_fraction
    depth[no_return] = camera.max_depth * rng.choice([1.0, 1.5, 40.0], no_return.sum())
    bad = rng.random((h, w)) < bad_fraction
    depth[bad] = rng.choice(BAD_VALUES, bad.sum())
    return depth.astype(np.float32)


def random_pose(rng, outside=False):
    """A pose inside the grid (or, with `outside`, up to 20 m beyond it), random yaw and pitch."""
    lo, hi = np.asarray(GRID.origin), np.asarray(GRID.origin) + np.asarray(GRID.extent)
    margin = 20.0 if outside else -0.5
    position = rng.uniform(lo - margin, hi + margin)
    pitch = rng.choice([rng.uniform(-0.7, 0.7), -math.pi / 2, 0.0])
    return make_pose(position, rng.uniform(-math.pi, math.pi), pitch)


def random_masks(rng, camera=CAM, k=K, nan_score=False):
    """K overlapping masks (random blobs and rectangles) and scores in [0.1, 1]."""
    h, w = camera.height, camera.width
    masks = np.zeros((k, h, w), bool)
    for i in range(k):
        if rng.random() < 0.5:
            masks[i] = rng.random((h, w)) < rng.uniform(0.2, 0.6)
        else:
            v0, u0 = rng.integers(0, h - 2), rng.integers(0, w - 2)
            masks[i, v0 : v0 + rng.integers(2, h), u0 : u0 + rng.integers(2, w)] = True
    scores = rng.uniform(0.1, 1.0, k).astype(np.float32)
    if nan_score:
        scores[rng.integers(k)] = rng.choice([np.nan, np.inf, -np.inf])
    return jnp.asarray(masks), jnp.asarray(scores)


def random_offline(rng, grid=GRID):
    offline = rng.uniform(0.0, 1.0, grid.shape).astype(np.float32)
    bad = rng.random(grid.shape) < 0.1
    offline[bad] = rng.choice([np.nan, np.inf, -np.inf], bad.sum())
    return jnp.asarray(offline)


def np_state(state: MapState) -> dict:
    return {f: np.asarray(getattr(state, f)) for f in MapState._fields}


def pose_values(pose: Pose):
    """The exact float32 pose values, as float64, for the reference."""
    return np.asarray(pose.position, np.float64), float(pose.yaw), float(pose.pitch)


# ------------------------------------------------------------------------------------------
# Comparison with the reference
# ------------------------------------------------------------------------------------------


def reference_update(state, depth, pose, camera=CAM, grid=GRID, params=PARAMS, **attraction):
    position, yaw, pitch = pose_values(pose)
    np_attraction = {k: None if v is None else np.asarray(v) for k, v in attraction.items()}
    return ref.map_update(
        np_state(state),
        np.asarray(depth),
        position,
        yaw,
        pitch,
        camera,
        grid,
        params,
        **np_attraction,
    )


def assert_matches(before: MapState, after: MapState, info, expected: dict, guard=True):
    """Compare one update's outputs with the reference outputs `expected`.

    With `guard`, also insist that the loosely compared voxels are few, so that a fixed test
    case really checks something (hypothesis finds corner-aligned cameras where they are not).
    """
    ok = ~expected["ambiguous"]
    assert not guard or expected["ambiguous"].mean() < 0.05, "inputs too close to voxel faces"
    for field in ("attr", "attr_depth", "expl", "obst"):
        assert getattr(after, field).shape == expected["attr"].shape, field
    assert after.attr.dtype == jnp.float32 and after.attr_depth.dtype == jnp.float32
    assert after.expl.dtype == jnp.float32
    obst, hit = np.asarray(after.obst).astype(bool), np.asarray(info.hit)
    np.testing.assert_array_equal(obst[ok], expected["obst"][ok], err_msg="obstacle map")
    np.testing.assert_array_equal(hit[ok], expected["hit"][ok], err_msg="info.hit")
    np.testing.assert_array_equal(
        np.asarray(after.attr)[ok], expected["attr"][ok].astype(np.float32), err_msg="attr"
    )
    np.testing.assert_array_equal(
        np.asarray(after.attr_depth)[ok],
        expected["attr_depth"][ok].astype(np.float32),
        err_msg="attr_depth",
    )

    visible = np.asarray(info.visible)
    must, may = expected["visible_must"], expected["visible_may"]
    missing = np.argwhere(must & ~visible)
    assert missing.size == 0, f"voxels crossed by a ray but not visible: {missing[:10].tolist()}"
    extra = np.argwhere(visible & ~may)
    assert extra.size == 0, f"voxels visible but touched by no ray: {extra[:10].tolist()}"
    assert not guard or (may & ~must).sum() <= max(3, 0.05 * must.sum()), "too many grazed"

    expl_before, expl = np.asarray(before.expl, np.float64), np.asarray(after.expl, np.float64)
    gain = expected["gain"]
    # Exploration gains gain * exp(-decay d) exactly on the visible voxels, once.
    np.testing.assert_allclose(
        expl, expl_before + np.where(visible, gain, 0.0), rtol=1e-5, atol=1e-6, err_msg="expl"
    )
    np.testing.assert_array_equal(expl[~may], expl_before[~may])
    distance = np.asarray(info.distance)
    np.testing.assert_allclose(distance, expected["distance"], rtol=1e-5, atol=1e-4)


def check_update(state, depth, pose, camera=CAM, grid=GRID, params=PARAMS, **attraction):
    """Run update and the reference on the same inputs; compare; return the new state."""
    after, info = update(state, jnp.asarray(depth), pose, camera, grid, params, **attraction)
    expected = reference_update(state, depth, pose, camera, grid, params, **attraction)
    assert_matches(state, after, info, expected)
    return after, info, expected


# ------------------------------------------------------------------------------------------
# Rules against the reference
# ------------------------------------------------------------------------------------------


def test_init():
    state = init(GRID)
    assert isinstance(state, MapState)
    for field in MapState._fields:
        assert getattr(state, field).shape == GRID.shape
    np.testing.assert_array_equal(state.attr, 0.0)
    assert np.all(np.isposinf(np.asarray(state.attr_depth)))
    np.testing.assert_array_equal(state.expl, 0.0)
    assert not np.any(np.asarray(state.obst))
    assert state.attr.dtype == state.attr_depth.dtype == state.expl.dtype == jnp.float32


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 5, 6])
def test_online_update_matches_reference(seed):
    """Random state, pose (incl. downward), depth with bad / no-return pixels, overlapping
    masks; half the cases with a non-finite score."""
    rng = np.random.default_rng(seed)
    state = random_state(rng)
    masks, scores = random_masks(rng, nan_score=seed % 2 == 1)
    depth, pose = random_depth(rng), random_pose(rng)
    state, _, expected = check_update(state, depth, pose, masks=masks, scores=scores)
    assert expected["visible_must"].sum() > 5 and expected["hit"].sum() > 0
    # The same frame again with new masks and scores: a voxel owned both times now sees
    # d_new >= attr_depth (often equal), which must change nothing; newly owned voxels may.
    masks, scores = random_masks(rng)
    check_update(state, depth, pose, masks=masks, scores=scores)


def test_online_update_from_empty_maps_matches_reference():
    """From init() every owned voxel takes its owner's score (attr_depth is +inf)."""
    rng = np.random.default_rng(10)
    masks, scores = random_masks(rng)
    pose = make_pose([1.0, -2.0, 7.0], rng.uniform(-math.pi, math.pi), -0.3)  # sees the grid
    after, _, expected = check_update(
        init(GRID), random_depth(rng, bad_fraction=0.05), pose, masks=masks, scores=scores
    )
    assert np.isfinite(np.asarray(after.attr_depth)).sum() > 0


@pytest.mark.parametrize("seed", range(3))
def test_offline_update_matches_reference(seed):
    rng = np.random.default_rng(100 + seed)
    state = random_state(rng)
    offline = random_offline(rng)
    depth, pose = random_depth(rng), random_pose(rng)
    state, _, _ = check_update(state, depth, pose, offline_attr=offline)
    # The same frame with another offline map: every hit voxel now has attr_depth <= d_new
    # (equal where this frame set it), so the attraction map must not change at all.
    again, _, _ = check_update(state, depth, pose, offline_attr=random_offline(rng))
    np.testing.assert_array_equal(again.attr, state.attr)
    np.testing.assert_array_equal(again.attr_depth, state.attr_depth)


def test_update_without_attraction_inputs_keeps_attraction():
    rng = np.random.default_rng(200)
    state = random_state(rng)
    after, _, _ = check_update(state, random_depth(rng), random_pose(rng))
    np.testing.assert_array_equal(after.attr, state.attr)
    np.testing.assert_array_equal(after.attr_depth, state.attr_depth)


@pytest.mark.parametrize("seed", range(3))
def test_camera_outside_grid_updates_what_it_sees(seed):
    """A camera outside the grid, turned towards it: only voxels its rays reach inside change."""
    rng = np.random.default_rng(300 + seed)
    state = random_state(rng)
    position = np.array([-40.0, rng.uniform(-20, 20), rng.uniform(0, 15)])
    pose = make_pose(position, rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3))
    masks, scores = random_masks(rng)
    depth = rng.uniform(5.0, 29.0, (CAM.height, CAM.width)).astype(np.float32)
    after, info, expected = check_update(state, depth, pose, masks=masks, scores=scores)
    assert expected["visible_must"].sum() > 0  # the rays really enter the grid
    changed = np.asarray(after.expl) != np.asarray(state.expl)
    assert changed.any() and not (changed & ~expected["visible_may"]).any()


def test_hits_outside_grid_write_nothing():
    """Depth points beyond the grid mark no obstacle and own no voxel; their rays still
    explore up to the grid boundary."""
    state = init(GRID)
    pose = make_pose([21.0, 1.0, 6.0], 0.0)  # 4 m from the +x face, looking at it
    depth = np.full((CAM.height, CAM.width), 12.0, np.float32)
    masks = jnp.ones((1, CAM.height, CAM.width), bool)
    after, info, _ = check_update(state, depth, pose, masks=masks, scores=jnp.array([0.9]))
    assert not np.asarray(info.hit).any() and not np.asarray(after.obst).any()
    np.testing.assert_array_equal(after.attr, 0.0)
    assert np.asarray(info.visible)[9].any()  # the last x layer was seen


def test_obstacle_has_no_range_limit():
    """A hit farther than max_range marks its voxel occupied; its ray stops at max_range, so
    that voxel is not visible (and gains no exploration)."""
    params = MapParams(decay=0.06, gain=0.7, max_range=12.0, backend="jax")
    pose = make_pose([-22.5, 2.5, 7.5], 0.0)  # centre of voxel (0, 5, 2)
    depth = np.full((CAM.height, CAM.width), np.nan, np.float32)
    depth[5:7, 7:9] = 21.0  # four central pixels -> voxel (4, 5, 2), 21 m ahead
    after, info, _ = check_update(init(GRID), depth, pose, params=params)
    assert bool(after.obst[4, 5, 2]) and bool(info.hit[4, 5, 2])
    assert int(np.asarray(after.obst).sum()) == 1
    visible = np.asarray(info.visible)
    assert not visible[4, 5, 2] and not visible[3, 5, 2]  # 21 m and 16 m: beyond 12 m
    np.testing.assert_array_equal(np.argwhere(visible), [[0, 5, 2], [1, 5, 2], [2, 5, 2]])
    assert float(after.expl[4, 5, 2]) == 0.0


def test_no_return_clears_ray_but_marks_nothing():
    params = MapParams(decay=0.1, gain=2.0, max_range=35.0, backend="jax")
    pose = make_pose([-22.5, 2.5, 7.5], 0.0)
    depth = np.full((CAM.height, CAM.width), -1.0, np.float32)
    depth[5:7, 7:9] = CAM.max_depth  # exactly max_depth: no return (30 m < max_range)
    state = random_state(np.random.default_rng(5))
    after, info, _ = check_update(state, depth, pose, params=params)
    np.testing.assert_array_equal(after.obst, state.obst)
    assert not np.asarray(info.hit).any()
    # 30 m from x = -22.5 reaches x = 7.5: voxels 0..6 along x in row (., 5, 2).
    np.testing.assert_array_equal(np.argwhere(np.asarray(info.visible))[:, 0], np.arange(7))
    np.testing.assert_allclose(
        after.expl[:7, 5, 2] - state.expl[:7, 5, 2],
        2.0 * np.exp(-0.1 * 5.0 * np.arange(7)),
        rtol=1e-5,
    )


def test_exploration_gain_once_per_update():
    """All 192 rays start in the camera's voxel, and many pass the same voxels: each visible
    voxel still gains gain * exp(-decay d) once per update, and again on the next update."""
    pose = make_pose([2.5, 2.5, 7.5], 0.3)  # voxel centre: distance 0 for voxel (5, 5, 2)
    depth = np.full((CAM.height, CAM.width), 14.0, np.float32)
    state = init(GRID)
    state, info, _ = check_update(state, depth, pose)
    assert float(state.expl[5, 5, 2]) == pytest.approx(PARAMS.gain, rel=1e-6)
    state, _, _ = check_update(state, depth, pose)
    assert float(state.expl[5, 5, 2]) == pytest.approx(2 * PARAMS.gain, rel=1e-6)
    assert np.asarray(info.visible).sum() > 5
    assert float(np.asarray(state.expl).max()) == pytest.approx(2 * PARAMS.gain, rel=1e-6)


def test_default_configuration_matches_reference():
    """APEX's real setting once: 40 x 40 x 10 grid at 5 m, 64 x 64 camera, default MapParams
    (50 m rays, so the traversal's step bound is exercised), UAV at the episode start (a voxel
    corner: every ray starts on 8 voxels) with a cardinal heading."""
    grid, camera, params = GridSpec(), Camera(), MapParams(backend="jax")
    rng = np.random.default_rng(11)
    state = random_state(rng, grid)
    masks, scores = random_masks(rng, camera)
    pose = make_pose([0.0, 0.0, 0.0], math.pi / 2)
    depth = random_depth(rng, camera, bad_fraction=0.1)
    depth[rng.random(depth.shape) < 0.3] = rng.uniform(40.0, 249.0)  # far hits: cut at 50 m
    after, info = update(
        state, jnp.asarray(depth), pose, camera, grid, params, masks=masks, scores=scores
    )
    expected = reference_update(
        state, depth, pose, camera, grid, params, masks=masks, scores=scores
    )
    assert_matches(state, after, info, expected, guard=False)
    assert expected["visible_must"].sum() > 50 and expected["hit"].sum() > 10


def test_zero_masks_leave_attraction_unchanged():
    """K = 0 (no object listed this frame): every count is 0, so no voxel has an owner."""
    rng = np.random.default_rng(12)
    state = random_state(rng)
    masks = jnp.zeros((0, CAM.height, CAM.width), bool)
    after, _, _ = check_update(
        state, random_depth(rng), random_pose(rng), masks=masks, scores=jnp.zeros((0,), jnp.float32)
    )
    np.testing.assert_array_equal(after.attr, state.attr)
    np.testing.assert_array_equal(after.attr_depth, state.attr_depth)


def test_update_inside_a_user_jit_and_vmap_of_crop():
    """`update` is callable inside a user's jit (validation works on tracers) with the same
    result, and `crop` vmaps over poses."""
    rng = np.random.default_rng(13)
    state, depth, pose = random_state(rng), jnp.asarray(random_depth(rng)), random_pose(rng)
    masks, scores = random_masks(rng)
    jitted = jax.jit(lambda s, d, p, m, sc: update(s, d, p, CAM, GRID, PARAMS, masks=m, scores=sc))
    got = jitted(state, depth, pose, masks, scores)
    want = update(state, depth, pose, CAM, GRID, PARAMS, masks=masks, scores=scores)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-6)
    poses = [random_pose(rng) for _ in range(3)]
    batched = jax.jit(jax.vmap(lambda p: crop(state, p, GRID)))(_stack(poses))
    for b, p in enumerate(poses):
        single = crop(state, p, GRID)
        for name in ("attr", "expl", "obst"):
            np.testing.assert_array_equal(getattr(batched, name)[b], getattr(single, name))


# ------------------------------------------------------------------------------------------
# Attraction by hand: majority ownership, ties, overlaps, closest first, non-finite scores.
# ------------------------------------------------------------------------------------------

# Camera at the centre of voxel (0, 5, 2) looking along +x: the four central pixels at depths
# 8.5 .. 11 all land in voxel (2, 5, 2) (x in [-22.5 + 7.5, -22.5 + 12.5)).
HAND_POSE = ([-22.5, 2.5, 7.5], 0.0)
HAND_VOXEL = (2, 5, 2)
PIXELS = {"A": (5, 7), "B": (5, 8), "C": (6, 7), "D": (6, 8)}


def _hand_inputs(depths, members, scores):
    """depth image with only the four central pixels valid; masks from {mask: pixel names}."""
    depth = np.full((CAM.height, CAM.width), np.nan, np.float32)
    for name, d in depths.items():
        depth[PIXELS[name]] = d
    masks = np.zeros((len(scores), CAM.height, CAM.width), bool)
    for k, names in members.items():
        for name in names:
            masks[(k, *PIXELS[name])] = True
    return depth, jnp.asarray(masks), jnp.asarray(scores, jnp.float32)


def test_majority_tie_goes_to_lowest_mask_with_its_own_min_depth():
    """Mask 1 {B, C} and mask 2 {A, C} tie at 2 pixels (C is in both): mask 1 owns the voxel;
    d_new is the min over mask 1's pixels (9.0), not over all pixels (A: 8.5)."""
    depth, masks, scores = _hand_inputs(
        {"A": 8.5, "B": 11.0, "C": 9.0, "D": 10.0},
        {0: ["D"], 1: ["B", "C"], 2: ["A", "C"]},
        [0.3, 0.6, 0.8],
    )
    pose = make_pose(*HAND_POSE)
    state, info, _ = check_update(init(GRID), depth, pose, masks=masks, scores=scores)
    assert bool(info.hit[HAND_VOXEL]) and int(np.asarray(info.hit).sum()) == 1
    assert float(state.attr[HAND_VOXEL]) == pytest.approx(0.6)
    assert float(state.attr_depth[HAND_VOXEL]) == 9.0
    assert int(np.isfinite(np.asarray(state.attr_depth)).sum()) == 1

    # Same depths, other scores: d_new == attr_depth, so nothing changes (strictly closer only).
    state2, _, _ = check_update(state, depth, pose, masks=masks, scores=scores[::-1] * 0 + 0.95)
    np.testing.assert_array_equal(state2.attr, state.attr)
    np.testing.assert_array_equal(state2.attr_depth, state.attr_depth)

    # Farther: no change either.
    state3, _, _ = check_update(state2, depth + 1.0, pose, masks=masks, scores=scores + 0.1)
    np.testing.assert_array_equal(state3.attr, state.attr)

    # Mask 2 now strictly wins (3 pixels) and is closer (8.0 < 9.0): it takes over.
    depth4, masks4, _ = _hand_inputs(
        {"A": 8.0, "B": 11.0, "C": 9.0, "D": 10.0}, {1: ["B"], 2: ["A", "C", "D"]}, [0, 0, 0]
    )
    state4, _, _ = check_update(state3, depth4, pose, masks=masks4, scores=scores)
    assert float(state4.attr[HAND_VOXEL]) == pytest.approx(0.8)
    assert float(state4.attr_depth[HAND_VOXEL]) == 8.0


def test_nonfinite_score_mask_counts_as_empty():
    """With mask 1's score NaN, mask 2 (2 pixels) beats mask 0 (1 pixel): score 0.8 at depth
    min(A, C) = 8.5. With every score non-finite, no mask owns the voxel."""
    depth, masks, _ = _hand_inputs(
        {"A": 8.5, "B": 11.0, "C": 9.0, "D": 10.0},
        {0: ["D"], 1: ["A", "B", "C"], 2: ["A", "C"]},
        [0, 0, 0],
    )
    pose = make_pose(*HAND_POSE)
    scores = jnp.array([0.3, jnp.nan, 0.8], jnp.float32)
    state, _, _ = check_update(init(GRID), depth, pose, masks=masks, scores=scores)
    assert float(state.attr[HAND_VOXEL]) == pytest.approx(0.8)
    assert float(state.attr_depth[HAND_VOXEL]) == 8.5
    scores = jnp.array([jnp.inf, jnp.nan, -jnp.inf], jnp.float32)
    state, _, _ = check_update(init(GRID), depth, pose, masks=masks, scores=scores)
    np.testing.assert_array_equal(state.attr, 0.0)
    assert np.all(np.isposinf(np.asarray(state.attr_depth)))
    assert np.all(np.isfinite(np.asarray(state.attr)))


def test_pixels_in_no_mask_do_not_own():
    depth, masks, scores = _hand_inputs({"A": 8.5, "B": 9.0}, {}, [0.5, 0.7])
    state, info, _ = check_update(
        init(GRID), depth, make_pose(*HAND_POSE), masks=masks, scores=scores
    )
    assert bool(state.obst[HAND_VOXEL])
    np.testing.assert_array_equal(state.attr, 0.0)
    assert np.all(np.isposinf(np.asarray(state.attr_depth)))


def test_offline_closest_first_and_nonfinite_values():
    depth, _, _ = _hand_inputs({"A": 10.0, "B": 11.0}, {}, [])
    pose = make_pose(*HAND_POSE)
    offline = jnp.full(GRID.shape, 0.25).at[HAND_VOXEL].set(0.75)
    state, _, _ = check_update(init(GRID), depth, pose, offline_attr=offline)
    assert float(state.attr[HAND_VOXEL]) == 0.75 and float(state.attr_depth[HAND_VOXEL]) == 10.0
    assert int(np.isfinite(np.asarray(state.attr_depth)).sum()) == 1
    # Equal depth: unchanged even though the offline value differs.
    state2, _, _ = check_update(state, depth, pose, offline_attr=offline * 0 + 0.5)
    assert float(state2.attr[HAND_VOXEL]) == 0.75
    # Closer, with a NaN offline value: read as 0.
    state3, _, _ = check_update(
        state2, depth - 1.0, pose, offline_attr=offline.at[HAND_VOXEL].set(jnp.nan)
    )
    assert float(state3.attr[HAND_VOXEL]) == 0.0 and float(state3.attr_depth[HAND_VOXEL]) == 9.0


# ------------------------------------------------------------------------------------------
# Bad values
# ------------------------------------------------------------------------------------------


def _assert_same_state(a: MapState, b: MapState):
    for field in MapState._fields:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)


@pytest.mark.parametrize("fill", [np.nan, np.inf, -np.inf, 0.0, -5.0, "mixed"])
def test_all_invalid_frame_leaves_maps_unchanged(fill):
    rng = np.random.default_rng(7)
    state = random_state(rng)
    if fill == "mixed":
        depth = rng.choice(BAD_VALUES, (CAM.height, CAM.width)).astype(np.float32)
    else:
        depth = np.full((CAM.height, CAM.width), fill, np.float32)
    masks, scores = random_masks(rng)
    after, info = update(
        state, jnp.asarray(depth), random_pose(rng), CAM, GRID, PARAMS, masks=masks, scores=scores
    )
    _assert_same_state(after, state)
    assert not np.asarray(info.visible).any() and not np.asarray(info.hit).any()


@pytest.mark.parametrize(
    "position, yaw, pitch",
    [
        ([np.nan, 0.0, 0.0], 0.0, 0.0),
        ([0.0, np.inf, 0.0], 0.0, 0.0),
        ([0.0, 0.0, 0.0], np.nan, 0.0),
        ([0.0, 0.0, 0.0], 0.0, -np.inf),
        ([np.inf, -np.inf, np.nan], np.nan, np.nan),
    ],
)
def test_nonfinite_pose_leaves_maps_unchanged(position, yaw, pitch):
    rng = np.random.default_rng(8)
    state = random_state(rng)
    pose = make_pose(position, yaw, pitch)
    for attraction in (
        {},
        dict(zip(("masks", "scores"), random_masks(rng), strict=True)),
        {"offline_attr": random_offline(rng)},
    ):
        after, info = update(
            state, jnp.asarray(random_depth(rng)), pose, CAM, GRID, PARAMS, **attraction
        )
        _assert_same_state(after, state)
        assert not np.asarray(info.visible).any() and not np.asarray(info.hit).any()


# ------------------------------------------------------------------------------------------
# Batching and compilation
# ------------------------------------------------------------------------------------------


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


@pytest.mark.parametrize("mode", ["online", "offline", "none"])
def test_update_batch_equals_loop_of_updates(mode):
    rng = np.random.default_rng(400)
    batch = 3
    states = [random_state(rng) for _ in range(batch)]
    depths = [jnp.asarray(random_depth(rng)) for _ in range(batch)]
    poses = [random_pose(rng, outside=(b == 2)) for b in range(batch)]
    extras = []
    for _ in range(batch):
        if mode == "online":
            masks, scores = random_masks(rng, nan_score=True)
            extras.append({"masks": masks, "scores": scores})
        elif mode == "offline":
            extras.append({"offline_attr": random_offline(rng)})
        else:
            extras.append({})
    batched_extra = {k: jnp.stack([e[k] for e in extras]) for k in extras[0]}
    got_state, got_info = update_batch(
        _stack(states), jnp.stack(depths), _stack(poses), CAM, GRID, PARAMS, **batched_extra
    )
    for b in range(batch):
        want_state, want_info = update(
            states[b], depths[b], poses[b], CAM, GRID, PARAMS, **extras[b]
        )
        for field in MapState._fields:
            np.testing.assert_allclose(
                np.asarray(getattr(got_state, field))[b],
                getattr(want_state, field),
                rtol=1e-6,
                atol=1e-6,
                err_msg=f"env {b} {field}",
            )
        for field in ("visible", "hit"):
            np.testing.assert_array_equal(
                np.asarray(getattr(got_info, field))[b], getattr(want_info, field)
            )
        np.testing.assert_allclose(np.asarray(got_info.distance)[b], want_info.distance, rtol=1e-6)


def test_update_compiles_once_per_static_shape(caplog):
    """Different values with the same shapes, dtypes and static configuration reuse one
    compiled executable of the module-level jitted core."""
    camera = Camera(width=10, height=6, fov_deg=80.0, max_depth=30.0)  # shapes unique to this test
    jitted = maps._update_jit
    rng = np.random.default_rng(500)
    state = random_state(rng)
    before = jitted._cache_size()
    for _ in range(4):
        masks, scores = random_masks(rng, camera, k=3)
        state, _ = update(
            state,
            jnp.asarray(random_depth(rng, camera)),
            random_pose(rng),
            camera,
            GRID,
            PARAMS,
            masks=masks,
            scores=scores,
        )
    assert jitted._cache_size() == before + 1
    # NumPy inputs and a pose from Python floats add a dispatch-cache entry (keyed on the array
    # type) but must not trace or compile the core again.
    masks, scores = random_masks(rng, camera, k=3)
    with caplog.at_level("WARNING"), jax.log_compiles(True):
        update(
            np_state_to_maps(state),
            random_depth(rng, camera),
            make_pose([1.0, 2.0, 3.0], 0.5),
            camera,
            GRID,
            PARAMS,
            masks=np.asarray(masks),
            scores=np.asarray(scores),
        )
    recompiles = [r.getMessage() for r in caplog.records if "_update_core" in r.getMessage()]
    assert not recompiles, recompiles


def np_state_to_maps(state: MapState) -> MapState:
    return MapState(*(np.asarray(x) for x in state))


# ------------------------------------------------------------------------------------------
# Bad input: clear ValueErrors naming the argument
# ------------------------------------------------------------------------------------------

H, W = CAM.height, CAM.width
_GOOD_MASKS = jnp.zeros((K, H, W), bool)
_GOOD_SCORES = jnp.ones((K,), jnp.float32)


def _good_pose():
    return make_pose([0.0, 0.0, 5.0], 0.3)


BAD_INPUTS = [
    ("depth", {"depth": jnp.zeros((H, W + 1))}),
    ("depth", {"depth": jnp.zeros((W, H))}),
    ("depth", {"depth": jnp.zeros((1, H, W))}),
    ("depth", {"depth": jnp.zeros((H, W), jnp.int32)}),
    ("depth", {"depth": jnp.zeros((H, W), bool)}),
    ("pose", {"pose": Pose(jnp.zeros(2), jnp.float32(0.0), jnp.float32(0.0))}),
    ("pose", {"pose": Pose(jnp.zeros((1, 3)), jnp.float32(0.0), jnp.float32(0.0))}),
    ("pose", {"pose": Pose(jnp.zeros(3), jnp.zeros(2), jnp.float32(0.0))}),
    ("pose", {"pose": Pose(jnp.zeros(3), jnp.float32(0.0), jnp.zeros(1))}),
    ("pose", {"pose": Pose(jnp.zeros(3, jnp.int32), jnp.float32(0.0), jnp.float32(0.0))}),
    ("masks", {"masks": jnp.zeros((K, H, W + 1), bool), "scores": _GOOD_SCORES}),
    ("masks", {"masks": jnp.zeros((H, W), bool), "scores": _GOOD_SCORES}),
    ("masks", {"masks": jnp.zeros((K, H, W), jnp.float32), "scores": _GOOD_SCORES}),
    ("scores", {"masks": _GOOD_MASKS, "scores": jnp.ones((K + 1,))}),
    ("scores", {"masks": _GOOD_MASKS, "scores": jnp.ones((K, 1))}),
    ("scores", {"masks": _GOOD_MASKS, "scores": jnp.ones((K,), jnp.int32)}),
    ("offline_attr", {"offline_attr": jnp.zeros((10, 10, 4))}),
    ("offline_attr", {"offline_attr": jnp.zeros(GRID.shape, jnp.int32)}),
    ("state", {"state": init(GridSpec(shape=(10, 10, 4), voxel_size=5.0))}),
    ("state", {"state": init(GRID)._replace(attr=jnp.zeros((10, 10, 6)))}),
    ("state", {"state": init(GRID)._replace(attr_depth=jnp.zeros((10, 5)))}),
    ("state", {"state": init(GRID)._replace(expl=jnp.zeros((5, 10, 10)))}),
    ("state", {"state": init(GRID)._replace(obst=jnp.zeros((10, 10, 5, 1), bool))}),
]


@pytest.mark.parametrize(
    "name, override", BAD_INPUTS, ids=[f"{n}-{i}" for i, (n, _) in enumerate(BAD_INPUTS)]
)
def test_bad_input_raises_value_error_naming_it(name, override):
    args = {"state": init(GRID), "depth": jnp.ones((H, W)), "pose": _good_pose()}
    args.update(override)
    with pytest.raises(ValueError, match=name):
        update(camera=CAM, grid=GRID, params=PARAMS, **args)


def test_masks_and_offline_attr_together_raise():
    with pytest.raises(ValueError):
        update(
            init(GRID),
            jnp.ones((H, W)),
            _good_pose(),
            CAM,
            GRID,
            PARAMS,
            masks=_GOOD_MASKS,
            scores=_GOOD_SCORES,
            offline_attr=jnp.zeros(GRID.shape),
        )


def test_update_batch_bad_input():
    state = _stack([init(GRID)] * 2)
    pose = _stack([_good_pose()] * 2)
    with pytest.raises(ValueError, match="depth"):
        update_batch(state, jnp.ones((2, H, W + 1)), pose, CAM, GRID, PARAMS)
    with pytest.raises(ValueError):  # batch sizes disagree
        update_batch(state, jnp.ones((3, H, W)), pose, CAM, GRID, PARAMS)


# ------------------------------------------------------------------------------------------
# Successive random updates (hypothesis): finite maps, monotone rules, and the reference
# ------------------------------------------------------------------------------------------


@st.composite
def frames(draw):
    """One frame: pose (inside, outside or non-finite), depth (with a random share of bad
    and no-return pixels), masks and scores (sometimes non-finite)."""
    seed = draw(st.integers(0, 2**32 - 1))
    position = [
        draw(st.floats(-45.0, 45.0)),
        draw(st.floats(-45.0, 45.0)),
        draw(st.floats(-20.0, 35.0)),
    ]
    if draw(st.integers(0, 9)) == 0:
        position[draw(st.integers(0, 2))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    yaw = draw(st.floats(-7.0, 7.0)) if draw(st.integers(0, 9)) else np.nan
    pitch = draw(st.sampled_from([0.0, -math.pi / 2, 0.4, -0.6]))
    bad_fraction = draw(st.sampled_from([0.0, 0.2, 0.6, 1.0]))
    nan_score = draw(st.booleans())
    return seed, make_pose(position, yaw, pitch), bad_fraction, nan_score


@settings(max_examples=25)
@given(
    sequence=st.lists(frames(), min_size=2, max_size=4),
    mode=st.sampled_from(["online", "offline", "none"]),
)
def test_successive_updates_stay_finite_and_monotone(sequence, mode):
    state = init(GRID)
    offline = random_offline(np.random.default_rng(sequence[0][0]))
    for seed, pose, bad_fraction, nan_score in sequence:
        rng = np.random.default_rng(seed)
        depth = random_depth(rng, bad_fraction=bad_fraction)
        extra = {}
        if mode == "online":
            masks, scores = random_masks(rng, nan_score=nan_score)
            extra = {"masks": masks, "scores": scores}
        elif mode == "offline":
            extra = {"offline_attr": offline}
        after, info = update(state, jnp.asarray(depth), pose, CAM, GRID, PARAMS, **extra)
        attr, attr_depth = np.asarray(after.attr), np.asarray(after.attr_depth)
        expl, obst = np.asarray(after.expl), np.asarray(after.obst)
        assert np.all(np.isfinite(attr)) and np.all(np.isfinite(expl))
        assert not np.any(np.isnan(attr_depth)) and np.all(attr_depth > 0)
        assert np.all(obst >= np.asarray(state.obst)), "obstacle map lost a voxel"
        assert np.all(expl >= np.asarray(state.expl)), "exploration decreased"
        assert np.all(attr_depth <= np.asarray(state.attr_depth)), "attr_depth increased"
        changed = attr_depth < np.asarray(state.attr_depth)
        np.testing.assert_array_equal(attr[~changed], np.asarray(state.attr)[~changed])
        finite_pose = bool(np.all(np.isfinite(np.asarray(pose.position)))) and math.isfinite(
            float(pose.yaw)
        )
        if finite_pose:
            expected = reference_update(state, depth, pose, **extra)
            assert_matches(state, after, info, expected, guard=False)
        else:
            _assert_same_state(after, state)
        state = after


# ------------------------------------------------------------------------------------------
# Egocentric crops
# ------------------------------------------------------------------------------------------

BIG_GRID = GridSpec()  # APEX's 40 x 40 x 10 at 5 m; crops are cheap
SPEC = CropSpec()


def _crop_state(rng, grid=BIG_GRID) -> MapState:
    """Distinct values everywhere so that any wrong index shows."""
    shape = grid.shape
    return MapState(
        attr=jnp.asarray(rng.uniform(0.0, 1.0, shape), jnp.float32),
        attr_depth=jnp.full(shape, 5.0),
        expl=jnp.asarray(rng.uniform(0.0, 3.0, shape), jnp.float32),
        obst=jnp.asarray(rng.random(shape) < 0.5),
    )


def _reference_crops(state, pose, grid=BIG_GRID, spec=SPEC):
    position, yaw, _ = pose_values(pose)
    big = (spec.attr_side, spec.attr_levels)
    small = (spec.obst_side, spec.obst_levels)
    return (
        ref.crop(state.attr, position, yaw, grid, *big, pad=-1.0),
        ref.crop(state.expl, position, yaw, grid, *big, pad=-1.0),
        ref.crop(np.asarray(state.obst, float), position, yaw, grid, *small, pad=1.0),
        ref.crop_ambiguous(position, yaw, grid, *big),
        ref.crop_ambiguous(position, yaw, grid, *small),
    )


def _assert_crops(got, state, pose, exact=False):
    attr, expl, obst, amb_big, amb_small = _reference_crops(state, pose)
    assert got.attr.shape == (10, 20, 20) and got.expl.shape == (10, 20, 20)
    assert got.obst.shape == (4, 8, 8)
    assert got.attr.dtype == got.expl.dtype == got.obst.dtype == jnp.float32
    if exact:
        assert not amb_big.any() and not amb_small.any()
    for name, want, amb in (
        ("attr", attr, amb_big),
        ("expl", expl, amb_big),
        ("obst", obst, amb_small),
    ):
        have = np.asarray(getattr(got, name))
        np.testing.assert_array_equal(have[~amb], want[~amb].astype(np.float32), err_msg=name)
    assert amb_big.mean() < 0.05


@pytest.mark.parametrize("seed", range(6))
def test_crop_matches_reference_random_yaw(seed):
    rng = np.random.default_rng(600 + seed)
    state = _crop_state(rng)
    position = rng.uniform(-110.0, 110.0, 3) * np.array([1.0, 1.0, 0.3])  # sometimes outside
    pose = make_pose(position, rng.uniform(-2 * math.pi, 2 * math.pi), rng.uniform(-1, 1))
    _assert_crops(crop(state, pose, BIG_GRID, SPEC), state, pose)


@pytest.mark.parametrize("quarter", [-1, 0, 1, 2, 3, 4])
def test_crop_cardinal_headings_are_exact(quarter):
    """At the episode start (a voxel corner, grid coordinate (20, 20, 5)) with a cardinal yaw,
    every sample sits on a voxel centre: the crop equals the reference everywhere."""
    state = _crop_state(np.random.default_rng(quarter + 10))
    pose = make_pose([0.0, 0.0, 0.0], quarter * math.pi / 2)
    _assert_crops(crop(state, pose, BIG_GRID, SPEC), state, pose, exact=True)


def test_crop_cardinal_headings_index_permutations():
    """The explicit permutations: at grid coordinate g = (20, 20, 5),
    yaw 0:     crop[k, r, c] = map[g_x + 9 - r, g_y + 9 - c, g_z + k - 5]
    yaw pi/2:  crop[k, r, c] = map[g_x + c - 10, g_y + 9 - r, g_z + k - 5]
    yaw pi:    crop[k, r, c] = map[g_x + r - 10, g_y + c - 10, g_z + k - 5]
    yaw -pi/2: crop[k, r, c] = map[g_x + 9 - c, g_y + r - 10, g_z + k - 5]."""
    state = _crop_state(np.random.default_rng(20))
    attr = np.asarray(state.attr)
    k, r, c = np.meshgrid(np.arange(10), np.arange(20), np.arange(20), indexing="ij")
    z = 5 + k - 5
    cases = {
        0.0: (20 + 9 - r, 20 + 9 - c),
        math.pi / 2: (20 + c - 10, 20 + 9 - r),
        math.pi: (20 + r - 10, 20 + c - 10),
        -math.pi / 2: (20 + 9 - c, 20 + r - 10),
    }
    for yaw, (x, y) in cases.items():
        got = np.asarray(crop(state, make_pose([0.0, 0.0, 0.0], yaw), BIG_GRID, SPEC).attr)
        np.testing.assert_array_equal(got, attr[x, y, z], err_msg=f"yaw {yaw}")


@pytest.mark.parametrize(
    "yaw, big_rc, small_rc",
    [
        # Voxel 3 ahead (+x), 2 to the left (+y), 1 up, heading east.
        (0.0, (6, 7), (0, 1)),
        # Heading north: +x is to the right, +y ahead.
        (math.pi / 2, (7, 13), (1, 7)),
        # Heading west: +x behind, +y to the right.
        (math.pi, (13, 12), (7, 6)),
        # Heading south: +x to the left, +y behind.
        (-math.pi / 2, (12, 6), (6, 0)),
    ],
)
def test_crop_single_marked_voxel(yaw, big_rc, small_rc):
    """One marked voxel at (23, 22, 6), seen from (20, 20, 5): it appears at one (k, r, c)."""
    grid = BIG_GRID
    state = init(grid)
    state = state._replace(
        attr=state.attr.at[23, 22, 6].set(0.8),
        expl=state.expl.at[23, 22, 6].set(2.5),
        obst=state.obst.at[23, 22, 6].set(True),
    )
    crops = crop(state, make_pose([0.0, 0.0, 0.0], yaw), grid, SPEC)
    for name, value, (k, rc) in (
        ("attr", 0.8, (6, big_rc)),
        ("expl", 2.5, (6, big_rc)),
        ("obst", 1.0, (3, small_rc)),
    ):
        have = np.asarray(getattr(crops, name))
        want = np.zeros_like(have)
        want[(k, *rc)] = value
        np.testing.assert_allclose(have, want, err_msg=f"{name} at yaw {yaw}")


def test_crop_padding_outside_grid():
    """Near the grid's low corner, facing away from it: samples outside get -1 / -1 / +1."""
    state = init(BIG_GRID)
    pose = make_pose([-99.0, -99.0, -24.0], math.pi * 1.25)  # facing south-west, out of the grid
    crops = crop(state, pose, BIG_GRID, SPEC)
    attr, expl, obst, *_ = _reference_crops(state, pose)
    for name, want in (("attr", attr), ("expl", expl), ("obst", obst)):
        np.testing.assert_array_equal(np.asarray(getattr(crops, name)), want, err_msg=name)
    assert (attr == -1.0).mean() > 0.5 and (obst == 1.0).mean() > 0.5 and (attr == 0.0).any()


def test_crop_ignores_pitch():
    state = _crop_state(np.random.default_rng(30))
    a = crop(state, make_pose([3.0, -7.0, 2.0], 0.7, 0.0), BIG_GRID, SPEC)
    b = crop(state, make_pose([3.0, -7.0, 2.0], 0.7, -1.2), BIG_GRID, SPEC)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_crop_custom_spec():
    spec = CropSpec(attr_side=6, attr_levels=3, obst_side=4, obst_levels=2)
    state = _crop_state(np.random.default_rng(40))
    pose = make_pose([12.0, 31.0, -3.0], 2.1)
    got = crop(state, pose, BIG_GRID, spec)
    position, yaw, _ = pose_values(pose)
    assert got.attr.shape == (3, 6, 6) and got.obst.shape == (2, 4, 4)
    np.testing.assert_array_equal(got.expl, ref.crop(state.expl, position, yaw, BIG_GRID, 6, 3, -1))
    np.testing.assert_array_equal(
        got.obst, ref.crop(np.asarray(state.obst, float), position, yaw, BIG_GRID, 4, 2, 1.0)
    )


# ------------------------------------------------------------------------------------------
# The obstacle map alone (the action decision module's per-frame update)
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_update_obstacles_matches_reference_and_update(seed):
    rng = np.random.default_rng(300 + seed)
    state = random_state(rng)
    depth, pose = random_depth(rng), random_pose(rng)
    obst = maps.update_obstacles(state.obst, jnp.asarray(depth), pose, CAM, GRID)
    expected = reference_update(state, depth, pose, CAM, GRID, PARAMS)
    ok = ~expected["ambiguous"]
    assert obst.dtype == jnp.bool_ and obst.shape == GRID.shape
    np.testing.assert_array_equal(np.asarray(obst)[ok], expected["obst"][ok])
    full, _ = update(state, jnp.asarray(depth), pose, CAM, GRID, PARAMS)
    np.testing.assert_array_equal(obst, full.obst)


@pytest.mark.parametrize("fill", BAD_VALUES)
def test_update_obstacles_ignores_bad_depth_and_bad_poses(fill):
    rng = np.random.default_rng(7)
    state = random_state(rng)
    bad = np.full((CAM.height, CAM.width), fill, np.float32)
    pose = random_pose(rng)
    np.testing.assert_array_equal(
        maps.update_obstacles(state.obst, bad, pose, CAM, GRID), state.obst
    )
    nan_pose = make_pose([np.nan, 0.0, 0.0], 0.0)
    depth = random_depth(rng)
    same = maps.update_obstacles(state.obst, depth, nan_pose, CAM, GRID)
    np.testing.assert_array_equal(same, state.obst)


def test_update_obstacles_bad_shapes_raise():
    obst = init(GRID).obst
    depth = np.ones((CAM.height, CAM.width), np.float32)
    pose = make_pose([0.0, 0.0, 0.0], 0.0)
    with pytest.raises(ValueError, match="depth"):
        maps.update_obstacles(obst, depth[1:], pose, CAM, GRID)
    with pytest.raises(ValueError, match="obst"):
        maps.update_obstacles(obst[1:], depth, pose, CAM, GRID)
    with pytest.raises(ValueError, match="obst"):
        maps.update_obstacles(obst.astype(jnp.float32), depth, pose, CAM, GRID)


# ------------------------------------------------------------------------------------------
# Narrow storage
# ------------------------------------------------------------------------------------------


def _as_dtype(state: MapState, dtype) -> MapState:
    return state._replace(
        attr=state.attr.astype(dtype),
        attr_depth=state.attr_depth.astype(dtype),
        expl=state.expl.astype(dtype),
    )


@pytest.mark.parametrize("dtype", ["float16", "bfloat16"])
def test_init_stores_the_maps_in_the_narrow_dtype(dtype):
    state = init(GRID, dtype)
    assert state.attr.dtype == state.attr_depth.dtype == state.expl.dtype == jnp.dtype(dtype)
    assert state.obst.dtype == jnp.bool_
    assert np.all(np.isposinf(np.asarray(state.attr_depth, np.float32)))
    with pytest.raises(ValueError, match="dtype must be one of"):
        init(GRID, "int8")


@settings(max_examples=20, deadline=None)
@given(
    sequence=st.lists(frames(), min_size=1, max_size=3),
    mode=st.sampled_from(["online", "offline"]),
    dtype=st.sampled_from(["float16", "bfloat16"]),
)
def test_a_narrow_update_is_the_float32_update_rounded(sequence, mode, dtype):
    """One update of a narrow state equals the float32 update of the same maps widened,
    rounded to the narrow type, bit for bit (the Storage section of `core.maps`)."""
    rng = np.random.default_rng(sequence[0][0])
    state = _as_dtype(random_state(rng), dtype)
    offline = random_offline(rng)
    for seed, pose, bad_fraction, nan_score in sequence:
        rng = np.random.default_rng(seed)
        depth = jnp.asarray(random_depth(rng, bad_fraction=bad_fraction))
        if mode == "online":
            masks, scores = random_masks(rng, nan_score=nan_score)
            extra = {"masks": masks, "scores": scores}
        else:
            extra = {"offline_attr": offline}
        narrow, info = update(state, depth, pose, CAM, GRID, PARAMS, **extra)
        wide, wide_info = update(
            _as_dtype(state, jnp.float32), depth, pose, CAM, GRID, PARAMS, **extra
        )
        for field in MapState._fields:
            value = getattr(narrow, field)
            assert value.dtype == getattr(state, field).dtype, field
            expected = getattr(wide, field).astype(value.dtype)
            np.testing.assert_array_equal(
                np.asarray(value, np.float32), np.asarray(expected, np.float32), err_msg=field
            )
        for a, b in zip(info, wide_info, strict=True):
            np.testing.assert_array_equal(a, b)
        state = narrow
