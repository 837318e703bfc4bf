"""Rewards (`apex_jax.core.rewards`, paper eq. 5-7) against hand-computed cases and loop references,
and the end-to-end wiring with a real map update (attraction after, exploration before)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref

from apex_jax.core.geometry import Camera, GridSpec, make_pose
from apex_jax.core.maps import MapParams, UpdateInfo, init, update
from apex_jax.core.rewards import (
    RewardParams,
    attraction_reward,
    exploration_reward,
    sparse_reward,
    total_reward,
)


def _info(visible, distance):
    visible = jnp.asarray(visible, bool)
    return UpdateInfo(
        visible=visible, hit=jnp.zeros_like(visible), distance=jnp.asarray(distance, jnp.float32)
    )


# Four voxels in a row (shape (4, 1, 1)): visible at 10 m, visible at 20 m, hidden at 5 m,
# visible at 40 m (beyond d_thresh = 30: a negative weight that must be excluded).
VISIBLE = np.array([True, True, False, True]).reshape(4, 1, 1)
DISTANCE = np.array([10.0, 20.0, 5.0, 40.0]).reshape(4, 1, 1)


def test_default_params():
    p = RewardParams()
    assert (p.d_thresh, p.epsilon, p.alpha, p.attr_weight) == (30.0, 0.4, 0.2, 1.0)
    assert (p.success_reward, p.failure_penalty, p.key_bonus, p.key_score) == (
        50.0,
        -50.0,
        0.0,
        0.9,
    )


def test_attraction_reward_hand_values():
    attr = jnp.array([0.5, 1.0, 0.9, 0.7]).reshape(4, 1, 1)
    info = _info(VISIBLE, DISTANCE)
    # 0.5 * (1 - 10/30) + 1.0 * (1 - 20/30) = 1/3 + 1/3
    r = attraction_reward(attr, info, RewardParams())
    assert float(r) == pytest.approx(2.0 / 3.0, rel=1e-6)
    assert jnp.shape(r) == ()
    # attr_weight scales it; key bonus 5 on scores >= 0.75 (1.0 qualifies, 0.5 not):
    # 2 * (2/3 + 5 * (1/3)) = 14/3
    params = RewardParams(attr_weight=2.0, key_bonus=5.0, key_score=0.75)
    assert float(attraction_reward(attr, info, params)) == pytest.approx(14.0 / 3.0, rel=1e-6)


def test_attraction_once_pays_each_voxels_gain_once():
    before = jnp.array([0.5, 0.0, 0.9, 0.0]).reshape(4, 1, 1)
    after = jnp.array([0.5, 1.0, 0.9, 0.7]).reshape(4, 1, 1)
    info = _info(VISIBLE, DISTANCE)
    params = RewardParams(attr_once=True)
    # only voxel 1 gained (1.0) and is visible and near: 1.0 * (1 - 20/30)
    r = attraction_reward(after, info, params, attr_before=before)
    assert float(r) == pytest.approx(1.0 / 3.0, rel=1e-6)
    assert float(attraction_reward(after, info, params, attr_before=after)) == 0.0
    lower = attraction_reward(before, info, params, attr_before=after)  # a drop pays nothing
    assert float(lower) == 0.0
    with pytest.raises(ValueError, match="attr_before"):
        attraction_reward(after, info, params)


def test_key_bonus_threshold_is_inclusive():
    attr = jnp.array([0.75, 0.7499]).reshape(2, 1, 1)
    info = _info([[[True]], [[True]]], [[[15.0]], [[15.0]]])
    params = RewardParams(key_bonus=4.0, key_score=0.75)  # 0.75 exact in float32
    # (0.75 + 4) * 0.5 + 0.7499 * 0.5
    expected = (0.75 + 4.0) * 0.5 + 0.7499 * 0.5
    assert float(attraction_reward(attr, info, params)) == pytest.approx(expected, rel=1e-5)


def test_distance_threshold_is_strict_and_weight_zero_at_threshold():
    attr = jnp.ones((3, 1, 1))
    info = _info(np.ones((3, 1, 1), bool), np.array([30.0, 29.0, 30.5]).reshape(3, 1, 1))
    r = attraction_reward(attr, info, RewardParams(key_bonus=10.0, key_score=0.5))
    # Only 29 m counts: (1 + 10) * (1/30); 30 m has weight 0 and 30.5 m is excluded.
    assert float(r) == pytest.approx(11.0 / 30.0, rel=1e-5)


def test_exploration_reward_hand_values():
    expl_before = jnp.array([0.1, 0.5, 0.0, 0.0]).reshape(4, 1, 1)
    info = _info(VISIBLE, DISTANCE)
    # (0.4 - 0.1) * 2/3 + (0.4 - 0.5) * 1/3 = 0.2 - 1/30; hidden and far voxels excluded
    r = exploration_reward(expl_before, info, RewardParams())
    assert float(r) == pytest.approx(0.2 - 1.0 / 30.0, rel=1e-5)
    r = exploration_reward(expl_before, info, RewardParams(epsilon=1.0, d_thresh=50.0))
    # (0.9 * 0.8) + (0.5 * 0.6) + (1.0 * 0.2)
    assert float(r) == pytest.approx(0.72 + 0.3 + 0.2, rel=1e-5)


def test_saturated_exploration_reward_never_penalises_a_look():
    expl_before = jnp.array([0.1, 2.5, 0.0, 0.0]).reshape(4, 1, 1)
    info = _info(VISIBLE, DISTANCE)
    # the over-explored voxel at 20 m counts (0.4 - 0.4) = 0 instead of (0.4 - 2.5) * 1/3
    r = exploration_reward(expl_before, info, RewardParams(saturate_expl=True))
    assert float(r) == pytest.approx(0.3 * 2.0 / 3.0, rel=1e-5)
    r_paper = exploration_reward(expl_before, info, RewardParams())
    assert float(r_paper) == pytest.approx(0.2 - 2.1 / 3.0, rel=1e-5)


def test_sparse_reward():
    params = RewardParams()
    success = jnp.array([True, False, False, True])
    failure = jnp.array([False, True, False, True])
    np.testing.assert_allclose(sparse_reward(success, failure, params), [50.0, -50.0, 0.0, 50.0])
    custom = RewardParams(success_reward=7.0, failure_penalty=-3.0)
    np.testing.assert_allclose(sparse_reward(success, failure, custom), [7.0, -3.0, 0.0, 7.0])
    # Broadcasting: a scalar failure against a batch of successes.
    np.testing.assert_allclose(
        sparse_reward(jnp.array([True, False]), jnp.array(True), custom), [7.0, -3.0]
    )
    assert float(sparse_reward(jnp.array(False), jnp.array(False), params)) == 0.0
    for s in (True, False):
        for f in (True, False):
            want = ref.sparse_reward(s, f, custom)
            assert float(sparse_reward(jnp.array(s), jnp.array(f), custom)) == want


def test_total_reward():
    params = RewardParams(alpha=0.25)
    assert float(total_reward(jnp.float32(1.5), jnp.float32(2.0), jnp.float32(-50.0), params)) == (
        pytest.approx(1.5 + 0.5 - 50.0)
    )
    r = total_reward(jnp.array([1.0, 0.0]), jnp.array([4.0, -8.0]), jnp.array([0.0, 50.0]), params)
    np.testing.assert_allclose(r, [2.0, 48.0])


@pytest.mark.parametrize("seed", range(4))
def test_dense_rewards_match_loop_reference(seed):
    rng = np.random.default_rng(seed)
    shape = (6, 5, 4)
    attr = rng.uniform(0.0, 1.0, shape).astype(np.float32)
    expl = rng.uniform(0.0, 1.5, shape).astype(np.float32)
    visible = rng.random(shape) < 0.5
    distance = rng.uniform(0.0, 45.0, shape).astype(np.float32)
    params = RewardParams(
        d_thresh=float(rng.uniform(20, 40)),
        epsilon=float(rng.uniform(0.2, 1.0)),
        attr_weight=float(rng.uniform(0.5, 2.0)),
        key_bonus=float(rng.choice([0.0, 5.0])),
        key_score=0.8,
    )
    info = _info(visible, distance)
    r_attr = attraction_reward(jnp.asarray(attr), info, params)
    r_expl = exploration_reward(jnp.asarray(expl), info, params)
    assert float(r_attr) == pytest.approx(
        ref.attraction_reward(attr, visible, distance, params), rel=1e-5, abs=1e-5
    )
    assert float(r_expl) == pytest.approx(
        ref.exploration_reward(expl, visible, distance, params), rel=1e-5, abs=1e-5
    )


def test_rewards_vmap_over_environments():
    rng = np.random.default_rng(9)
    shape = (3, 4, 5, 2)
    attr = rng.uniform(0.0, 1.0, shape).astype(np.float32)
    visible = rng.random(shape) < 0.5
    distance = rng.uniform(0.0, 40.0, shape).astype(np.float32)
    params = RewardParams(key_bonus=2.0, key_score=0.5)
    batched = jax.vmap(lambda a, i: attraction_reward(a, i, params))(
        jnp.asarray(attr), _info(visible, distance)
    )
    want = [ref.attraction_reward(attr[b], visible[b], distance[b], params) for b in range(3)]
    np.testing.assert_allclose(batched, want, rtol=1e-5)


def test_rewards_from_a_real_update():
    """Wiring: attraction reward reads the map after the update, exploration reward the map
    before; both over the update's visible voxels within d_thresh."""
    grid = GridSpec(shape=(8, 8, 4), voxel_size=5.0, origin=(-20.0, -20.0, -10.0))
    camera = Camera(width=8, height=8, fov_deg=90.0, max_depth=40.0)
    pose = make_pose([-17.5, 2.5, 2.5], 0.0)  # centre of voxel (0, 4, 2), facing +x
    depth = jnp.full((8, 8), 22.0)
    masks = jnp.ones((1, 8, 8), bool)
    state = init(grid)
    state = state._replace(expl=state.expl + 0.1)
    new_state, info = update(
        state, depth, pose, camera, grid, MapParams(), masks=masks, scores=jnp.array([0.6])
    )
    params = RewardParams()
    visible, distance = np.asarray(info.visible), np.asarray(info.distance)
    r_attr = attraction_reward(new_state.attr, info, params)
    r_expl = exploration_reward(state.expl, info, params)
    want_attr = ref.attraction_reward(np.asarray(new_state.attr), visible, distance, params)
    want_expl = ref.exploration_reward(np.asarray(state.expl), visible, distance, params)
    assert want_attr > 0.0 and want_expl > 0.0
    assert float(r_attr) == pytest.approx(want_attr, rel=1e-5)
    assert float(r_expl) == pytest.approx(want_expl, rel=1e-5)
    # The wall 22 m ahead is owned (0.6), visible (endpoint voxels) and within d_thresh.
    owned = np.asarray(new_state.attr) == np.float32(0.6)
    assert (owned & visible & (distance < params.d_thresh)).sum() >= 2
