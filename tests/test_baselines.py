"""Baseline rules (random, FBE, heuristic of appendix C, attraction peak) against loop-by-loop
float64 NumPy references and hand-built maps, on a 16 x 16 x 8 grid and a 16 x 16 camera.

Every rule runs batched (`jax.vmap` under `jax.jit`) on batches of exactly BATCH states, so each
compiles once for the whole file; hand-built cases are padded to BATCH by repetition.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tiny import small_dataset

from apex_jax.agent import baselines
from apex_jax.core.geometry import Camera, GridSpec
from apex_jax.core.maps import MapState
from apex_jax.sim.env import AerialObjectNav, EnvConfig

GRID = GridSpec(shape=(16, 16, 8), voxel_size=5.0, origin=(-40.0, -40.0, -20.0))
CAMERA = Camera(width=16, height=16, fov_deg=90.0, max_depth=100.0)
CONFIG = EnvConfig(camera=CAMERA, grid=GRID)
FORWARD, LEFT, RIGHT, AROUND, UP, DOWN = range(6)
BATCH = 8
HOME = (8, 8, 3)  # the UAV's voxel in the hand-built cases
FBE_PARAMS = baselines.FrontierParams()


def batched(act):
    return jax.jit(jax.vmap(act, in_axes=(None, 0, 0)))


RULES = {
    "random": baselines.random_action,
    "safe-random": baselines.safe_random_action,
    "straight": baselines.straight_action,
    "fbe": baselines.frontier_action,
    "heuristic": baselines.heuristic_action,
}
ACT = {name: batched(act) for name, act in RULES.items()}
SAFE = jax.jit(jax.vmap(lambda env, s: baselines.safe_moves(env, s.pipeline_state), (None, 0)))
PREDICT = {
    occlusion: jax.jit(
        jax.vmap(
            lambda env, s, o=occlusion: baselines.predicted_rewards(
                env, s.pipeline_state, baselines.HeuristicParams(occlusion=o)
            ),
            (None, 0),
        )
    )
    for occlusion in (True, False)
}


@pytest.fixture(scope="module")
def env():
    dataset = small_dataset(seed=1, train_scenes=1, train_tasks=1, unseen_scenes=1, eval_tasks=1)
    return AerialObjectNav(dataset, "train", CONFIG, allow_empty_attraction=True)


@pytest.fixture(scope="module")
def base(env):
    return env.reset_to(jnp.int32(0), jax.random.PRNGKey(0))


# --- building states -------------------------------------------------------------------------
def centre(ijk) -> np.ndarray:
    return np.asarray(GRID.origin) + (np.asarray(ijk, np.float64) + 0.5) * GRID.voxel_size


def known_maps(expl=1.0):
    """Everything seen (expl), nothing occupied, no attraction: no frontier anywhere."""
    return {
        "attr": np.zeros(GRID.shape, np.float32),
        "attr_depth": np.full(GRID.shape, np.inf, np.float32),
        "expl": np.full(GRID.shape, expl, np.float32),
        "obst": np.zeros(GRID.shape, bool),
    }


def make_state(base, maps, position, yaw):
    """`base` with hand maps and a map-frame pose (position m, yaw rad)."""
    nav = base.pipeline_state
    nav = nav._replace(
        maps=MapState(**{k: jnp.asarray(v) for k, v in maps.items()}),
        position=nav.origin + jnp.asarray(position, jnp.float32),
        yaw=jnp.float32(yaw),
    )
    return base.replace(pipeline_state=nav)


def stack(states):
    states = states + [states[-1]] * (BATCH - len(states))
    return jax.tree.map(lambda *x: jnp.stack(x), *states)


def random_case(rng):
    """Random maps (some unknown, some occupied, scattered attraction) and a map-frame pose."""
    seen = rng.random(GRID.shape) < 0.6
    maps = {
        "attr": np.where(rng.random(GRID.shape) < 0.3, rng.random(GRID.shape), 0.0),
        "attr_depth": np.where(
            seen & (rng.random(GRID.shape) < 0.5), rng.uniform(1.0, 50.0, GRID.shape), np.inf
        ),
        "expl": np.where(seen, rng.uniform(0.01, 1.0, GRID.shape), 0.0),
        "obst": rng.random(GRID.shape) < 0.12,
    }
    maps = {k: v.astype(bool if k == "obst" else np.float32) for k, v in maps.items()}
    low = np.asarray(GRID.origin) + 0.5
    position = rng.uniform(low, low + np.asarray(GRID.extent) - 1.0)
    yaw = (
        rng.choice([0.0, math.pi / 2, math.pi, -math.pi / 2])
        if rng.random() < 0.5
        else rng.uniform(-math.pi, math.pi)
    )
    return maps, position.astype(np.float32), float(np.float32(yaw))


@pytest.fixture(scope="module")
def random_batches(base):
    rng = np.random.default_rng(7)
    batches = []
    for _ in range(3):
        cases = [random_case(rng) for _ in range(BATCH)]
        batches.append((cases, stack([make_state(base, *case) for case in cases])))
    return batches


# --- loop-by-loop references (float64, APEX action set written out) ---------------------------
def ref_outcome(position, yaw, action):
    """Pose after an APEX action: forward 10 m, turns +-90 / 180 degrees, up / down 5 m."""
    position = np.asarray(position, np.float64)
    if action == FORWARD:
        return position + 10.0 * np.array([math.cos(yaw), math.sin(yaw), 0.0]), yaw
    turns = {LEFT: math.pi / 2, RIGHT: -math.pi / 2, AROUND: math.pi}
    if action in turns:
        return position, yaw + turns[action]
    return position + np.array([0.0, 0.0, 5.0 if action == UP else -5.0]), yaw


def ref_voxel(point):
    return tuple(int(c) for c in np.floor((point - np.asarray(GRID.origin)) / GRID.voxel_size))


def ref_inside(point):
    return all(0 <= c < n for c, n in zip(ref_voxel(point), GRID.shape, strict=True))


def segment_enters_box(p, q, lo, hi):
    """Slab test: does segment p -> q cross the box [lo, hi] over a positive length?"""
    t0, t1 = 0.0, 1.0
    for axis in range(3):
        d = q[axis] - p[axis]
        if d == 0.0:
            if not lo[axis] <= p[axis] < hi[axis]:
                return False
            continue
        ta, tb = (lo[axis] - p[axis]) / d, (hi[axis] - p[axis]) / d
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
    return t0 < t1


def ref_safe(maps, position, yaw):
    safe = []
    own = ref_voxel(np.asarray(position, np.float64))
    for action in range(6):
        end, _ = ref_outcome(position, yaw, action)
        if action in (LEFT, RIGHT, AROUND):
            safe.append(True)
            continue
        ok = ref_inside(np.asarray(position, np.float64)) and ref_inside(end)
        for i in range(GRID.shape[0]):
            for j in range(GRID.shape[1]):
                for k in range(GRID.shape[2]):
                    if not maps["obst"][i, j, k] or (i, j, k) == own:
                        continue
                    lo = centre((i, j, k)) - 0.5 * GRID.voxel_size
                    if segment_enters_box(position, end, lo, lo + GRID.voxel_size):
                        ok = False
        safe.append(ok)
    return np.array(safe)


def ref_frontiers(maps):
    expl, obst, depth = maps["expl"], maps["obst"], maps["attr_depth"]
    out = np.zeros(GRID.shape, bool)
    for i, j, k in np.ndindex(*GRID.shape):
        if expl[i, j, k] == 0 or obst[i, j, k]:
            continue
        for di, dj, dk in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            a, b, c = i + di, j + dj, k + dk
            if not (0 <= a < GRID.shape[0] and 0 <= b < GRID.shape[1] and 0 <= c < GRID.shape[2]):
                continue
            if expl[a, b, c] == 0 and not obst[a, b, c] and math.isinf(depth[a, b, c]):
                out[i, j, k] = True
    return out


def ref_fbe(maps, position, yaw, params=FBE_PARAMS):
    best, goal = math.inf, None
    for ijk in zip(*np.nonzero(ref_frontiers(maps)), strict=True):
        gap = float(np.linalg.norm(centre(ijk) - position))
        if params.exclude_radius <= gap < best:
            best, goal = gap, centre(ijk)
    safe = ref_safe(maps, position, yaw)
    if goal is None:
        return FORWARD if safe[FORWARD] else LEFT
    scores = []
    for action in range(6):
        end, new_yaw = ref_outcome(position, yaw, action)
        gap = goal - end
        cosine = (math.cos(new_yaw) * gap[0] + math.sin(new_yaw) * gap[1]) / np.linalg.norm(gap)
        angle = math.acos(max(-1.0, min(1.0, cosine)))
        score = np.linalg.norm(gap) + params.heading_weight * angle
        scores.append(score if safe[action] else math.inf)
    return int(np.argmin(scores))


def ref_predicted_glass(maps, position, yaw, params=CONFIG.reward_params):
    """Eq. 5-7 over the voxels whose centre projects into the image within d_thresh (no
    occlusion); -inf for unsafe actions."""
    focal = CAMERA.width / (2.0 * math.tan(math.radians(CAMERA.fov_deg) / 2.0))
    safe = ref_safe(maps, position, yaw)
    values = []
    for action in range(6):
        if not safe[action]:
            values.append(-math.inf)
            continue
        p, y = ref_outcome(position, yaw, action)
        forward = np.array([math.cos(y), math.sin(y), 0.0])
        left = np.array([-math.sin(y), math.cos(y), 0.0])
        total = 0.0
        for ijk in np.ndindex(*GRID.shape):
            offset = centre(ijk) - p
            depth = offset @ forward
            if depth <= 0:
                continue
            u = CAMERA.width / 2 - focal * (offset @ left) / depth
            v = CAMERA.height / 2 - focal * offset[2] / depth
            distance = np.linalg.norm(offset)
            if (
                not (0 <= u < CAMERA.width and 0 <= v < CAMERA.height)
                or distance >= params.d_thresh
            ):
                continue
            weight = 1.0 - distance / params.d_thresh
            total += params.attr_weight * maps["attr"][ijk] * weight
            total += params.alpha * (params.epsilon - maps["expl"][ijk]) * weight
        values.append(total)
    return np.array(values)


# --- tests -----------------------------------------------------------------------------------
def test_frontiers_match_loop_reference_and_hand_cases(random_batches):
    for cases, _ in random_batches[:1]:
        for maps, _, _ in cases:
            got = np.asarray(jax.jit(baselines.frontiers)(MapState(**maps)))
            np.testing.assert_array_equal(got, ref_frontiers(maps))
    maps = known_maps()
    maps["expl"][5, 5, 5] = 0.0  # unknown pocket: its 6 free neighbours are frontiers
    maps["expl"][0, 0, 0] = 0.0
    maps["attr_depth"][0, 0, 0] = 12.0  # a scored voxel was seen by some frame: not unknown
    maps["expl"][2, 2, 2] = 0.0
    maps["obst"][2, 2, 2] = True  # an obstacle is not unknown
    maps["obst"][4, 5, 5] = True  # an occupied neighbour is not free, hence not a frontier
    got = np.asarray(baselines.frontiers(MapState(**maps)))
    assert set(zip(*np.nonzero(got), strict=True)) == {
        (6, 5, 5),
        (5, 4, 5),
        (5, 6, 5),
        (5, 5, 4),
        (5, 5, 6),
    }


def test_safe_moves_match_loop_reference(env, random_batches):
    for cases, states in random_batches:
        got = np.asarray(SAFE(env, states))
        for case, row in zip(cases, got, strict=True):
            np.testing.assert_array_equal(row, ref_safe(*case))


def test_safe_moves_hand_cases(env, base):
    home = centre(HOME)
    wall = known_maps()
    wall["obst"][9, 8, 3] = True  # 5 m ahead: forward is blocked
    wall["obst"][8, 8, 3] = True  # the UAV's own voxel never blocks
    top = centre((8, 8, GRID.shape[2] - 1))  # ascending leaves the grid, descending does not
    got = np.asarray(
        SAFE(
            env,
            stack([make_state(base, wall, home, 0.0), make_state(base, known_maps(), top, 0.0)]),
        )
    )
    np.testing.assert_array_equal(got[0], [False, True, True, True, True, True])
    np.testing.assert_array_equal(got[1], [True, True, True, True, False, True])


def test_fbe_heads_for_the_frontier(env, base):
    home = centre(HOME)
    cases = []
    for unknown, obstacle, expected in (
        ((13, 8, 3), None, FORWARD),  # frontier (12, 8, 3) 20 m ahead
        ((3, 8, 3), None, AROUND),  # 20 m behind: turn toward it
        ((8, 13, 3), None, LEFT),
        ((8, 3, 3), None, RIGHT),
        ((8, 8, 6), None, UP),  # frontier (8, 8, 5) 10 m above
        ((13, 8, 3), (9, 8, 3), UP),  # ahead but forward is blocked: climb, it stays in front
        (None, None, FORWARD),  # no frontier: explore forward
        (None, (9, 8, 3), LEFT),  # no frontier, forward blocked: turn
    ):
        maps = known_maps()
        if unknown is not None:
            maps["expl"][unknown] = 0.0
        if obstacle is not None:
            maps["obst"][obstacle] = True
        cases.append((make_state(base, maps, home, 0.0), expected))
    got = np.asarray(
        ACT["fbe"](
            env, jax.random.split(jax.random.PRNGKey(0), BATCH), stack([c[0] for c in cases])
        )
    )
    assert got.tolist() == [c[1] for c in cases]


def test_planners_match_references_and_stay_safe(env, random_batches):
    keys = jax.random.split(jax.random.PRNGKey(1), BATCH)
    for cases, states in random_batches:
        safe = np.asarray(SAFE(env, states))
        fbe = np.asarray(ACT["fbe"](env, keys, states))
        heuristic = np.asarray(ACT["heuristic"](env, keys, states))
        occluded = np.asarray(PREDICT[True](env, states))
        glass = np.asarray(PREDICT[False](env, states))
        assert fbe.dtype == heuristic.dtype == np.int32 and fbe.shape == (BATCH,)
        for b, case in enumerate(cases):
            assert safe[b, [LEFT, RIGHT, AROUND]].all()  # the safe set is never empty
            assert safe[b, fbe[b]] and safe[b, heuristic[b]]
            assert fbe[b] == ref_fbe(*case)
            assert heuristic[b] == np.argmax(occluded[b])
            np.testing.assert_array_equal(np.isinf(occluded[b]), ~safe[b])
            np.testing.assert_allclose(glass[b], ref_predicted_glass(*case), rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("attr_once", [False, True])
def test_heuristic_turns_toward_an_attraction_blob(env, base, attr_once):
    # The heuristic scores the map's attraction whatever the training reward's attr_once
    reward_params = dataclasses.replace(CONFIG.reward_params, attr_once=attr_once)
    env = env.with_config(reward_params=reward_params)
    home = centre(HOME)
    cases = []
    # expl = epsilon everywhere: exploration predicts 0, only attraction decides
    for blob, expected in (
        ((8, 11, 3), LEFT),
        ((8, 5, 3), RIGHT),
        ((5, 8, 3), AROUND),
        ((15, 8, 3), FORWARD),
    ):  # 35 m ahead: only forward brings it in range
        maps = known_maps(expl=CONFIG.reward_params.epsilon)
        maps["attr"][blob] = 1.0
        cases.append((make_state(base, maps, home, 0.0), expected))
    got = np.asarray(
        ACT["heuristic"](
            env, jax.random.split(jax.random.PRNGKey(0), BATCH), stack([c[0] for c in cases])
        )
    )
    assert got[: len(cases)].tolist() == [c[1] for c in cases]


def test_occlusion_hides_a_blob_behind_a_known_wall(env, base):
    maps = known_maps(expl=CONFIG.reward_params.epsilon)
    maps["attr"][12, 8, 3] = 1.0  # 20 m ahead
    walled = {k: v.copy() for k, v in maps.items()}
    walled["obst"][10, :, :] = True  # 10 m ahead, between the UAV and the blob
    states = stack([make_state(base, m, centre(HOME), 0.0) for m in (maps, walled)])
    occluded, glass = (np.asarray(PREDICT[o](env, states)) for o in (True, False))
    np.testing.assert_allclose(occluded[0], glass[0], rtol=1e-6)  # nothing to hide
    assert (glass[1, [UP, DOWN]] > 0.1).all()  # still in the frustum from above and below
    np.testing.assert_array_equal(occluded[1, [UP, DOWN]], 0.0)
    assert np.isneginf(occluded[1, FORWARD])  # and flying into the wall is unsafe


def test_attraction_peak_hand_map():
    maps = MapState(**{k: jnp.asarray(v) for k, v in known_maps().items()})
    point, score = baselines.attraction_peak(maps, GRID)
    np.testing.assert_allclose(point, centre((0, 0, 0)))
    assert float(score) == 0.0
    attr = np.zeros(GRID.shape, np.float32)
    attr[3, 4, 5] = attr[2, 9, 1] = 0.9  # tie: (2, 9, 1) has the lower flat index
    attr[1, 1, 1] = 0.5
    point, score = jax.jit(baselines.attraction_peak, static_argnums=1)(
        maps._replace(attr=jnp.asarray(attr)), GRID
    )
    np.testing.assert_allclose(point, centre((2, 9, 1)))
    assert float(score) == pytest.approx(0.9)


def test_random_action_covers_the_action_set(env, base):
    keys = jax.random.split(jax.random.PRNGKey(3), 600)
    act = jax.jit(jax.vmap(baselines.random_action, in_axes=(None, 0, None)))
    got = np.asarray(act(env, keys, base))
    assert got.dtype == np.int32 and got.min() >= 0 and got.max() < env.action_size
    counts = np.bincount(got, minlength=env.action_size)
    assert (counts > 60).all()  # 100 expected per id
    np.testing.assert_array_equal(
        np.asarray(ACT["random"](env, keys[:BATCH], stack([base]))), got[:BATCH]
    )


def test_safe_random_walk_picks_only_safe_moves_and_covers_them(env, base, random_batches):
    """Over random maps, every action the walk takes is safe by the loop reference, and over
    many keys it takes each safe action about equally often."""
    keys = jax.random.split(jax.random.PRNGKey(5), BATCH)
    for cases, states in random_batches:
        got = np.asarray(ACT["safe-random"](env, keys, states))
        assert got.dtype == np.int32
        for b, case in enumerate(cases):
            assert ref_safe(*case)[got[b]]
    home = centre(HOME)
    wall = known_maps()
    wall["obst"][9, 8, 3] = True  # forward blocked: five safe actions remain
    state = make_state(base, wall, home, 0.0)
    many = jax.jit(jax.vmap(baselines.safe_random_action, in_axes=(None, 0, None)))
    counts = np.bincount(
        np.asarray(many(env, jax.random.split(jax.random.PRNGKey(6), 1000), state)), minlength=6
    )
    assert counts[FORWARD] == 0 and (counts[1:] > 140).all()  # 200 expected for each


def test_straight_flight_always_goes_forward(env, random_batches):
    keys = jax.random.split(jax.random.PRNGKey(7), BATCH)
    for _, states in random_batches[:1]:
        got = np.asarray(ACT["straight"](env, keys, states))
        assert got.dtype == np.int32 and (got == FORWARD).all()
