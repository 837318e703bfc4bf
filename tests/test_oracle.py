"""Routes on the action lattice (`apex_jax.sim.oracle`) against a slow breadth-first search, and
replayed through the environment's own motion and collision model."""

from __future__ import annotations

import math

import numpy as np
import pytest
import reference_routes as ref

from apex_jax.core.geometry import GridSpec
from apex_jax.sim import motion, oracle, render, scenes

GRID = GridSpec(shape=(12, 12, 6), voxel_size=5.0, origin=(-30.0, -30.0, -15.0))
SCENE = scenes.SceneSpec(shape=(80, 80, 30))


def walls(seed: int) -> np.ndarray:
    """Ground and random wall blocks, 1 m voxels."""
    rng = np.random.default_rng(seed)
    labels = np.zeros(SCENE.shape, np.uint8)
    labels[:, :, :2] = scenes.class_id("grass")
    for _ in range(14):
        x, y = rng.integers(5, 70, 2)
        w, d, h = rng.integers(2, 12), rng.integers(2, 12), rng.integers(4, 25)
        labels[x : x + w, y : y + d, 2 : 2 + h] = scenes.class_id("building")
    return labels


@pytest.mark.parametrize("seed,yaw", [(0, 0.0), (1, math.pi / 2), (2, math.pi)])
def test_lattice_matches_reference_bfs(seed, yaw):
    labels = walls(seed)
    start = np.array([40.3, 40.6, 9.2])
    labels[36:45, 36:45, 5:14] = 0  # keep the start free
    routes = oracle.lattice_routes(
        render.build_accel(labels[None]), 0, scenes.grid(SCENE), start, yaw, GRID
    )
    lo = [-r for r in routes.start]
    ranges = [(lo[a], lo[a] + routes.actions.shape[a]) for a in range(3)]
    want = ref.bfs(labels, 1.0, start, yaw, ranges, motion.sweep_samples("apex", 0.25), 1.0)
    got = {
        (i + lo[0], j + lo[1], k + lo[2], h): int(routes.actions[i, j, k, h])
        for i, j, k, h in np.argwhere(routes.actions >= 0)
    }
    assert got == want
    assert len(got) > 200  # the search got somewhere
    # a route replayed with the environment's motion and collision check reaches its state
    far = max(got, key=got.get)
    node = tuple(far[a] - lo[a] for a in range(3))
    actions = oracle.route(routes, node, far[3])
    assert len(actions) == got[far]
    accel = render.build_accel(labels[None])
    position, heading = np.asarray(start, np.float32), np.float32(yaw)
    moves = np.asarray(motion.ACTION_SETS["apex"][1], np.float32)
    for action in actions:
        end, heading, _ = motion.apply_move(moves[action], position, heading)
        clear = motion.swept_clear(
            accel, 0, scenes.grid(SCENE), position, end, motion.sweep_samples("apex", 0.25), 1.0
        )
        assert bool(np.all(clear))
        position = end
    np.testing.assert_allclose(position, routes.positions[node], atol=1e-3)
    assert math.cos(float(heading) - routes.headings[far[3]]) > 0.999


def test_route_rejects_unreached_states():
    labels = np.zeros(SCENE.shape, np.uint8)
    labels[:, :, :2] = scenes.class_id("grass")
    labels[30:52, 44, :] = scenes.class_id("building")  # a wall across the way north
    routes = oracle.lattice_routes(
        render.build_accel(labels[None]), 0, scenes.grid(SCENE), (40.5, 40.5, 9.0), 0.0, GRID
    )
    start = routes.start
    assert routes.actions[(*start, 0)] == 0 and routes.actions[(*start, 1)] == 1
    assert routes.actions[(*start, 2)] == 1  # turn around is one action
    assert not routes.forward_ok[(*start, 1)] and routes.forward_ok[(*start, 0)]  # north: wall
    blocked = np.argwhere(routes.actions == oracle.UNREACHED)[0]
    with pytest.raises(ValueError, match="not reachable"):
        oracle.route(routes, tuple(blocked[:3]), int(blocked[3]))
