"""Voxel traversal (`apex_jax.core.raycast.traverse`) against a brute-force reference.

For every segment the reference tests every voxel of a small grid with an exact slab test
(`reference.segment_sets`) and densely samples the segment (`reference.sampled_voxels`). The
listed voxels must (1) contain every voxel crossed with positive length, (2) touch the closed
segment, (3) form a face-connected path without repeats, monotone in the segment's direction,
from the clipped start's voxel to the clipped end's voxel, and (4) equal the positive-length set
exactly for generic segments. Degenerate segments (axis-aligned, zero-length, on faces, through
edges and corners, outside the grid) are generated on a grid whose float32 arithmetic is exact.
"""

from __future__ import annotations

import itertools
import math

import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref

from apex_jax.core.geometry import GridSpec
from apex_jax.core.raycast import max_traversal_steps, traverse

# Voxel size a power of two and an integer origin: grid coordinates of integer / quarter-integer
# grid points are exact in float32, so exact ties (edges, corners, faces) really are ties.
GRID_EXACT = GridSpec(shape=(6, 6, 4), voxel_size=2.0, origin=(-6.0, -6.0, -4.0))
# An ordinary grid (5 m voxels, odd origin) for generic segments.
GRID_GENERIC = GridSpec(shape=(5, 7, 3), voxel_size=5.0, origin=(-12.5, -17.3, 1.1))
UNIT_GRID = GridSpec(shape=(4, 4, 2), voxel_size=1.0, origin=(0.0, 0.0, 0.0))


def _to_world(g, grid):
    """Grid coordinates -> float32 world coordinates (what the implementation receives)."""
    g = np.asarray(g, np.float64)
    return (np.asarray(grid.origin) + g * grid.voxel_size).astype(np.float32)


def _steps(grid):
    """A max_steps longer than any path in `grid`, so the tail of every row must be padding."""
    return sum(grid.shape) + 2


def _run(origins_w, ends_w, grid, max_steps=None):
    """traverse() on float32 world segments, returned as NumPy.

    The batch is padded with NaN segments (which list nothing) to a multiple of 1024 rays, so
    the whole module compiles only a handful of shapes; the padding rows are checked too.
    """
    max_steps = _steps(grid) if max_steps is None else max_steps
    n = len(origins_w)
    pad = -n % 1024
    nan_rows = np.full((pad, 3), np.nan, np.float32)
    origins = np.concatenate([np.asarray(origins_w, np.float32), nan_rows])
    ends = np.concatenate([np.asarray(ends_w, np.float32), nan_rows])
    ijk, valid = traverse(jnp.asarray(origins), jnp.asarray(ends), grid, max_steps)
    ijk, valid = np.asarray(ijk), np.asarray(valid)
    assert ijk.shape == (n + pad, max_steps, 3) and ijk.dtype == np.int32
    assert valid.shape == (n + pad, max_steps) and valid.dtype == np.bool_
    assert not valid[n:].any(), "NaN segments must list nothing"
    return ijk[:n], valid[:n]


def _listed(ijk_row, valid_row):
    """The valid prefix of one row as a list of voxel tuples; asserts the prefix property."""
    m = int(valid_row.sum())
    assert valid_row[:m].all() and not valid_row[m:].any(), f"valid is not a prefix: {valid_row}"
    return [tuple(int(c) for c in v) for v in ijk_row[:m]]


def _check_path(listed, p, q, shape):
    """Face-connected, no repeats, in bounds, each step along the segment's direction."""
    assert len(set(listed)) == len(listed), f"repeated voxel in {listed}"
    for v in listed:
        assert all(0 <= v[a] < shape[a] for a in range(3)), f"out of grid: {v}"
    d = np.asarray(q, np.float64) - np.asarray(p, np.float64)
    for a_vox, b_vox in itertools.pairwise(listed):
        diff = np.subtract(b_vox, a_vox)
        assert np.abs(diff).sum() == 1, f"not face-connected: {a_vox} -> {b_vox} in {listed}"
        axis = int(np.flatnonzero(diff)[0])
        assert np.sign(diff[axis]) == np.sign(d[axis]), f"step against direction: {listed}"


def _check_segment(listed, p, q, shape):
    """All traversal properties for one segment in grid coordinates; returns whether the
    segment was generic (and thus checked for exact equality)."""
    _check_path(listed, p, q, shape)
    must, may = ref.segment_sets(p, q, shape)
    clip = ref.clip_to_box(p, q, shape)
    if clip is None:
        if ref.clip_to_box(p, q, shape, ref.TOL) is None:
            assert listed == [], f"segment {p}->{q} misses the grid but lists {listed}"
        else:  # within rounding of the grid box: listing its touched voxels is fine too
            assert all(may[v] for v in listed), f"{p}->{q}: listed {listed}"
        return False
    p64, q64 = np.asarray(p, np.float64), np.asarray(q, np.float64)
    start = p64 + clip[0] * (q64 - p64)
    end = p64 + clip[1] * (q64 - p64)
    length = float(np.linalg.norm(end - start))
    if length <= ref.TOL and np.linalg.norm(q64 - p64) > ref.TOL:
        # Grazes the grid box at one point (an outer edge / corner): either answer is fine as
        # long as what is listed touches the segment.
        assert all(may[v] for v in listed), f"{p}->{q}: listed {listed}"
        return False
    listed_set = set(listed)
    missing = {tuple(int(c) for c in v) for v in np.argwhere(must)} - listed_set
    assert not missing, f"{p}->{q}: crossed voxels {sorted(missing)} not listed in {listed}"
    stray = [v for v in listed if not may[v]]
    assert not stray, f"{p}->{q}: listed {stray} do not touch the segment ({listed})"
    assert listed[0] in ref.candidate_voxels(start, shape, clamp_upper=True), (
        f"{p}->{q}: first voxel {listed[0]} does not contain the clipped start {start}"
    )
    assert listed[-1] in ref.candidate_voxels(end, shape, clamp_upper=True), (
        f"{p}->{q}: last voxel {listed[-1]} does not contain the clipped end {end}"
    )
    sampled = ref.sampled_voxels(p, q, shape) - listed_set
    assert not sampled, f"{p}->{q}: sampled voxels {sorted(sampled)} not listed in {listed}"
    generic = (
        not (may & ~must).any()
        and len(ref.candidate_voxels(start, shape, clamp_upper=True)) == 1
        and len(ref.candidate_voxels(end, shape, clamp_upper=True)) == 1
    )
    if generic:
        expected = {tuple(int(c) for c in v) for v in np.argwhere(must)}
        assert listed_set == expected, f"{p}->{q}: listed {listed}, crossed {sorted(expected)}"
    return generic


# ------------------------------------------------------------------------------------------
# Segment generators, in grid coordinates.
# ------------------------------------------------------------------------------------------


def _generic(rng, n, shape):
    hi = np.asarray(shape, float)
    return rng.uniform(-2.0, hi + 2.0, (n, 3)), rng.uniform(-2.0, hi + 2.0, (n, 3))


def _degenerate(rng, n, shape):
    """A mix of every degenerate family the traversal must survive."""
    hi = np.asarray(shape)
    ps, qs = [], []
    for i in range(n):
        family = i % 9
        if family == 0:  # axis-aligned, possibly on faces
            p = rng.uniform(-1.0, hi + 1.0)
            if rng.random() < 0.5:
                p = np.round(p * 2) / 2
            q = p.copy()
            q[rng.integers(3)] += rng.uniform(-hi.max(), hi.max())
        elif family == 1:  # zero-length, inside, on faces / corners / upper faces, or outside
            p = rng.uniform(-0.5, hi + 0.5)
            if rng.random() < 0.5:
                p = rng.integers(0, hi + 1).astype(float)
            q = p.copy()
        elif family == 2:  # both endpoints at integer grid points (faces, edges, corners)
            p = rng.integers(-1, hi + 2).astype(float)
            q = rng.integers(-1, hi + 2).astype(float)
        elif family == 3:  # exact diagonals from integer points: through edges and corners
            p = rng.integers(0, hi + 1).astype(float)
            step = rng.integers(-1, 2, 3)
            step[rng.integers(3)] = rng.choice([-1, 1])
            q = p + step * rng.integers(1, 5)
        elif family == 4:  # diagonals from half-integer points: edges crossed mid-segment
            p = rng.integers(0, hi).astype(float) + 0.5
            step = rng.integers(-1, 2, 3)
            step[rng.integers(3)] = rng.choice([-1, 1])
            q = p + step * rng.uniform(0.5, 4.0)
        elif family == 5:  # start / end exactly on a face, other coordinates random
            p = rng.uniform(-1.0, hi + 1.0)
            q = rng.uniform(-1.0, hi + 1.0)
            p[rng.integers(3)] = rng.integers(0, hi.max() + 1)
            q[rng.integers(3)] = rng.integers(0, hi.max() + 1)
        elif family == 6:  # lying in a face plane (interior, lower or upper grid face)
            p = rng.uniform(-1.0, hi + 1.0)
            q = rng.uniform(-1.0, hi + 1.0)
            a = rng.integers(3)
            p[a] = q[a] = rng.integers(0, hi[a] + 1)
        elif family == 7:  # quarter-integer endpoints: many exact ties
            p = rng.integers(-4, 4 * hi + 5) / 4.0
            q = rng.integers(-4, 4 * hi + 5) / 4.0
        else:  # entirely outside on one side, or starting outside and entering
            p = rng.uniform(-1.0, hi + 1.0)
            q = rng.uniform(-1.0, hi + 1.0)
            a = rng.integers(3)
            if rng.random() < 0.5:
                side = rng.choice([-1.0, 1.0])
                p[a] = -rng.uniform(0.01, 2) if side < 0 else hi[a] + rng.uniform(0.01, 2)
                q[a] = -rng.uniform(0.01, 2) if side < 0 else hi[a] + rng.uniform(0.01, 2)
            else:
                p[a] = -rng.uniform(0.5, 3.0)
        ps.append(p)
        qs.append(q)
    return np.array(ps, float), np.array(qs, float)


def _check_world(pw, qw, grid, max_steps=None):
    """Run the implementation on all float32 world segments at once and check each against the
    reference. Returns the fraction of the segments meeting the grid that were generic."""
    shape = grid.shape
    ijk, valid = _run(pw, qw, grid, max_steps)
    generic = meeting = 0
    for n in range(len(pw)):
        # The reference sees exactly the float32 inputs, in float64 grid coordinates.
        p, q = ref.grid_coords(pw[n], grid), ref.grid_coords(qw[n], grid)
        listed = _listed(ijk[n], valid[n])
        meeting += ref.clip_to_box(p, q, shape) is not None
        try:
            generic += _check_segment(listed, p, q, shape)
        except AssertionError as err:
            raise AssertionError(f"segment {n}: world {pw[n]} -> {qw[n]}: {err}") from None
    return generic / max(meeting, 1)


def _check_all(p_grid, q_grid, grid, max_steps=None):
    """`_check_world` for segments given in grid coordinates."""
    return _check_world(_to_world(p_grid, grid), _to_world(q_grid, grid), grid, max_steps)


def test_random_generic_segments_exact():
    """2000 random segments on each grid, many starting outside or missing the grid: listed
    set == positive-length set whenever the segment is generic (almost always)."""
    rng = np.random.default_rng(0)
    for grid in (GRID_EXACT, GRID_GENERIC):
        p, q = _generic(rng, 2000, grid.shape)
        assert _check_all(p, q, grid) > 0.9  # the exact-equality branch really ran


def test_random_inside_segments_exact():
    rng = np.random.default_rng(1)
    hi = np.asarray(GRID_GENERIC.shape, float)
    p, q = rng.uniform(0.0, hi, (1000, 3)), rng.uniform(0.0, hi, (1000, 3))
    assert _check_all(p, q, GRID_GENERIC) > 0.95


def test_degenerate_segments():
    rng = np.random.default_rng(2)
    p, q = _degenerate(rng, 2700, GRID_EXACT.shape)
    _check_all(p, q, GRID_EXACT)
    # Same families on the non-exact grid: rounding may break ties either way, still valid.
    p, q = _degenerate(rng, 900, GRID_GENERIC.shape)
    _check_all(p, q, GRID_GENERIC)


def test_in_plane_segments_exact_grid():
    """Segments lying exactly in a face plane (float32-exact grid): the half-open rule puts them
    in the layer above the plane (the last layer for the grid's upper face), so the listed path
    is exactly that of the same segment moved half a voxel into that layer."""
    rng = np.random.default_rng(6)
    shape = np.asarray(GRID_EXACT.shape)
    p = rng.integers(-4, 4 * shape + 5, (600, 3)) / 4.0
    q = rng.integers(-4, 4 * shape + 5, (600, 3)) / 4.0
    axis = rng.integers(0, 3, 600)
    plane = rng.integers(0, shape[axis] + 1)
    rows = np.arange(600)
    p[rows, axis] = q[rows, axis] = plane
    ijk, valid = _run(_to_world(p, GRID_EXACT), _to_world(q, GRID_EXACT), GRID_EXACT)
    moved_p, moved_q = p.copy(), q.copy()
    layer = np.minimum(plane, shape[axis] - 1) + 0.5
    moved_p[rows, axis] = moved_q[rows, axis] = layer
    for n in rows:
        listed = _listed(ijk[n], valid[n])
        try:
            _check_segment(listed, moved_p[n], moved_q[n], GRID_EXACT.shape)
        except AssertionError as err:
            raise AssertionError(f"in-plane segment {p[n]} -> {q[n]}: {err}") from None


def test_zero_length_segments_exact_grid():
    """A zero-length segment lists exactly the voxel containing it (upper faces clamped), or
    nothing outside the closed grid box; points on faces, edges and corners included."""
    rng = np.random.default_rng(7)
    shape = np.asarray(GRID_EXACT.shape)
    points = rng.integers(-2, 2 * shape + 3, (800, 3)) / 2.0
    ijk, valid = _run(_to_world(points, GRID_EXACT), _to_world(points, GRID_EXACT), GRID_EXACT)
    for n, g in enumerate(points):
        inside = bool(np.all((g >= 0) & (g <= shape)))
        expected = [tuple(int(c) for c in np.minimum(np.floor(g), shape - 1))] if inside else []
        assert _listed(ijk[n], valid[n]) == expected, f"zero-length segment at grid point {g}"


def test_default_grid_random_segments():
    """The real 40 x 40 x 10 grid at 5 m with 50 m rays around the start, with the step bound
    the maps use: nothing is truncated and every property holds."""
    grid = GridSpec()
    rng = np.random.default_rng(3)
    start = rng.uniform(-30.0, 30.0, (300, 3))
    start[:50] = 0.0  # from the episode start, a voxel corner
    direction = rng.normal(size=(300, 3))
    end = start + 50.0 * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    assert (
        _check_world(
            start.astype(np.float32), end.astype(np.float32), grid, max_traversal_steps(grid, 50.0)
        )
        > 0.7
    )


# ------------------------------------------------------------------------------------------
# Hand-written paths (tie rule, faces, clipping).
# ------------------------------------------------------------------------------------------

HAND_CASES = [
    # Exact edge crossings: x is stepped before y at a tie.
    ((0.5, 0.5, 0.5), (2.5, 2.5, 0.5), [(0, 0, 0), (1, 0, 0), (1, 1, 0), (2, 1, 0), (2, 2, 0)]),
    ((2.5, 2.5, 0.5), (0.5, 0.5, 0.5), [(2, 2, 0), (1, 2, 0), (1, 1, 0), (0, 1, 0), (0, 0, 0)]),
    ((0.5, 2.5, 0.5), (2.5, 0.5, 0.5), [(0, 2, 0), (1, 2, 0), (1, 1, 0), (2, 1, 0), (2, 0, 0)]),
    # Exact corner crossing: x, then y, then z.
    ((0.5, 0.5, 0.5), (1.5, 1.5, 1.5), [(0, 0, 0), (1, 0, 0), (1, 1, 0), (1, 1, 1)]),
    ((0.5, 1.5, 0.5), (1.5, 0.5, 1.5), [(0, 1, 0), (1, 1, 0), (1, 0, 0), (1, 0, 1)]),
    # y and z tie while x does not.
    ((0.2, 0.5, 0.5), (0.6, 1.5, 1.5), [(0, 0, 0), (0, 1, 0), (0, 1, 1)]),
    # Axis-aligned and clipped.
    ((0.5, 0.5, 0.5), (3.5, 0.5, 0.5), [(0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0)]),
    ((-2.0, 1.5, 1.5), (1.5, 1.5, 1.5), [(0, 1, 1), (1, 1, 1)]),
    ((2.5, 0.5, 0.5), (10.0, 0.5, 0.5), [(2, 0, 0), (3, 0, 0)]),
    ((1.5, 1.5, -3.0), (1.5, 1.5, 9.0), [(1, 1, 0), (1, 1, 1)]),
    # Ending / starting exactly on an interior face: that face's upper voxel is included.
    ((0.5, 0.5, 0.5), (2.0, 0.5, 0.5), [(0, 0, 0), (1, 0, 0), (2, 0, 0)]),
    ((2.0, 0.5, 0.5), (0.5, 0.5, 0.5), [(2, 0, 0), (1, 0, 0), (0, 0, 0)]),
    ((3.5, 3.0, 0.5), (3.5, 1.5, 0.5), [(3, 3, 0), (3, 2, 0), (3, 1, 0)]),
    # Lying in an interior face plane: the half-open rule puts it in the upper voxel.
    ((0.5, 2.0, 0.5), (2.5, 2.0, 0.5), [(0, 2, 0), (1, 2, 0), (2, 2, 0)]),
    # Lying on the grid's upper face: clamped into the last layer.
    ((0.5, 4.0, 0.5), (2.5, 4.0, 0.5), [(0, 3, 0), (1, 3, 0), (2, 3, 0)]),
    ((4.0, 4.0, 2.0), (4.0, 4.0, 0.5), [(3, 3, 1), (3, 3, 0)]),
    # Zero length: exactly its voxel (interior face, upper corner), or nothing outside.
    ((1.0, 2.0, 1.0), (1.0, 2.0, 1.0), [(1, 2, 1)]),
    ((4.0, 4.0, 2.0), (4.0, 4.0, 2.0), [(3, 3, 1)]),
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), [(0, 0, 0)]),
    ((4.5, 1.0, 1.0), (4.5, 1.0, 1.0), []),
    # Missing the grid box.
    ((-1.0, -1.0, 0.5), (-1.0, 5.0, 0.5), []),
    ((0.5, 0.5, 2.5), (3.5, 3.5, 2.5), []),
    ((5.0, 5.0, 0.5), (9.0, -3.0, 0.5), []),
]


@pytest.mark.parametrize(
    "grid",
    [UNIT_GRID, GridSpec(shape=(4, 4, 2), voxel_size=2.5, origin=(-10.0, 5.0, -1.0))],
    ids=["unit", "scaled"],
)
def test_hand_paths(grid):
    p = np.array([c[0] for c in HAND_CASES], float)
    q = np.array([c[1] for c in HAND_CASES], float)
    ijk, valid = _run(_to_world(p, grid), _to_world(q, grid), grid)
    for n, (start, end, expected) in enumerate(HAND_CASES):
        assert _listed(ijk[n], valid[n]) == expected, f"{start} -> {end}"


def test_non_finite_segments_list_nothing():
    bad = np.array(
        [
            [[np.nan, 0.5, 0.5], [1.5, 0.5, 0.5]],
            [[0.5, 0.5, 0.5], [np.inf, 0.5, 0.5]],
            [[0.5, -np.inf, 0.5], [0.5, 0.5, 0.5]],
            [[0.5, 0.5, 0.5], [0.5, 0.5, np.nan]],
            [[np.inf, np.inf, np.inf], [np.inf, np.inf, np.inf]],
        ],
        np.float32,
    )
    _, valid = _run(bad[:, 0], bad[:, 1], UNIT_GRID)
    assert not valid.any()


def test_truncation_keeps_the_first_voxels():
    """A path longer than max_steps is cut to its first max_steps voxels, identically."""
    rng = np.random.default_rng(4)
    p, q = _generic(rng, 500, GRID_EXACT.shape)
    pw, qw = _to_world(p, GRID_EXACT), _to_world(q, GRID_EXACT)
    full_ijk, full_valid = _run(pw, qw, GRID_EXACT)
    short_ijk, short_valid = _run(pw, qw, GRID_EXACT, 3)
    np.testing.assert_array_equal(short_valid, full_valid[:, :3])
    for n in range(len(pw)):
        m = int(short_valid[n].sum())
        np.testing.assert_array_equal(short_ijk[n, :m], full_ijk[n, :m])
    assert (full_valid.sum(1) > 3).sum() > 100  # truncation actually happened


def test_max_traversal_steps_formula():
    grid = GridSpec()
    assert max_traversal_steps(grid, 50.0) == 4 + math.floor(math.sqrt(3.0) * 50.0 / 5.0) == 21
    assert max_traversal_steps(grid, 1000.0) == 1 + 39 + 39 + 9
    assert max_traversal_steps(GRID_EXACT, 3.0) == 4 + math.floor(math.sqrt(3.0) * 1.5)
    assert max_traversal_steps(GRID_EXACT, 100.0) == 1 + 5 + 5 + 3
    assert isinstance(max_traversal_steps(grid, 50.0), int)


def test_max_traversal_steps_is_an_upper_bound():
    """No segment of length <= L lists more voxels than max_traversal_steps(grid, L), even
    diagonal ones through corners (the worst case for the bound)."""
    grid = GRID_EXACT
    rng = np.random.default_rng(5)
    length = 5.0  # metres = 2.5 voxels
    bound = max_traversal_steps(grid, length)
    direction = rng.normal(size=(1500, 3))
    direction[:300] = np.sign(direction[:300])  # exact diagonals
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    start = rng.uniform(0.0, np.asarray(grid.shape, float), (1500, 3))
    start[:300] = np.round(start[:300])  # from corners
    p, q = start, start + direction * (length / grid.voxel_size) * 0.999
    _, valid = _run(_to_world(p, grid), _to_world(q, grid), grid)
    counts = valid.sum(axis=1)
    assert counts.max() <= bound
    assert counts.max() >= bound - 2  # the bound is not absurdly loose for this check to mean much
