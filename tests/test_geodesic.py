"""Geodesic distances over a scene's free space (`apex_jax.sim.geodesic`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from apex_jax.sim.geodesic import GeodesicOracle, distance_field, geodesic_distance
from apex_jax.sim.scenes import SceneSpec, build_scene, class_id


def maze() -> np.ndarray:
    """A one-layer maze at 1 m voxels: floor (z = 0) and ceiling (z = 2) solid, the free layer
    z = 1 split by a wall along y = 2 for x = 0..2; the gap is x = 3..4.

        x\\y  0 1 2 3 4
         0    S . # . G
         1    . . # . .
         2    . . # . .
         3    . . . . .
         4    . . . . .
    """
    lab = np.zeros((5, 5, 3), np.uint8)
    lab[:, :, 0] = lab[:, :, 2] = class_id("grass")
    lab[0:3, 2, 1] = class_id("building")
    return lab


def test_geodesic_maze_known_shortest_path():
    lab = maze()
    start, goal = (0.5, 0.5, 1.5), (0.5, 4.5, 1.5)
    # S -> (3,1): 2 + sqrt 2; (3,1) -> (3,2) -> (3,3): 2 (the diagonals around the wall's end
    # would cut its corner); (3,3) -> G: 2 + sqrt 2.
    expected = 6.0 + 2.0 * math.sqrt(2.0)
    for method in ("scipy", "numpy"):
        got = geodesic_distance(lab, 1.0, start, [goal], radius=0.5, cell_size=1.0, method=method)
        assert got == pytest.approx(expected, abs=1e-9), method
    # a success radius lets the path stop early: the goal set is every cell within 1.5 m of G,
    # so (3, 3) -> (1, 3) ends it
    got = geodesic_distance(lab, 1.0, start, [goal], radius=1.5, cell_size=1.0)
    assert got == pytest.approx(expected - math.sqrt(2.0), abs=1e-9)
    # the start's offset from its cell centre is added
    got = geodesic_distance(lab, 1.0, (0.5, 0.8, 1.5), [goal], radius=0.5, cell_size=1.0)
    assert got == pytest.approx(expected + 0.3, abs=1e-9)
    # closing the gap makes the goal unreachable; a start inside the wall has no distance
    closed = lab.copy()
    closed[:, 2, 1] = class_id("building")
    assert geodesic_distance(closed, 1.0, start, [goal], 0.5, 1.0) == math.inf
    assert geodesic_distance(lab, 1.0, (1.5, 2.5, 1.5), [goal], 0.5, 1.0) == math.inf


def test_geodesic_coarse_cells_and_open_space():
    # open space: the geodesic is at least the straight line minus the radius, and a straight
    # axis-aligned run is exact
    lab = np.zeros((40, 10, 10), np.uint8)
    lab[:, :, 0] = class_id("grass")
    start, goal = np.array([3.0, 5.0, 5.0]), np.array([37.0, 5.0, 5.0])
    got = geodesic_distance(lab, 1.0, start, [goal], radius=2.0, cell_size=2.0)
    # start cell centre (3, 5, 5): offset 0; goal cells within 2 m of x = 37: centre x = 35
    assert got == pytest.approx(32.0)
    with pytest.raises(ValueError, match="multiple"):
        geodesic_distance(lab, 1.0, start, [goal], cell_size=1.5)


def test_distance_field_scipy_matches_numpy():
    rng = np.random.default_rng(0)
    free = rng.random((12, 11, 6)) > 0.3
    goal = np.zeros_like(free)
    goal[rng.integers(12, size=3), rng.integers(11, size=3), rng.integers(6, size=3)] = True
    a = distance_field(free, goal, 2.0, method="scipy")
    b = distance_field(free, goal, 2.0, method="numpy")
    np.testing.assert_allclose(a, b, rtol=1e-12)
    assert np.isfinite(a).sum() > 50 and np.all(np.isinf(a[~free]))
    assert np.all(distance_field(free, np.zeros_like(free), 2.0) == np.inf)


def test_oracle_caches_per_key():
    scene = build_scene(1, "park", SceneSpec((96, 96, 32)))
    oracle = GeodesicOracle(scene.labels, 1.0, 2.0, 38.0)
    tents = scene.instances("tent")
    f1 = oracle.field(tents, key="tent")
    assert oracle.field(np.zeros((0, 3)), key="tent") is f1
    assert oracle.free.shape == (48, 48, 16)
