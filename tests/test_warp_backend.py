"""The Warp traversal kernel is held to the pure-JAX walk: same visible sets, same maps."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apex_jax.core import maps
from apex_jax.core.geometry import Camera, GridSpec, make_pose
from apex_jax.core.raycast import mark_frame, max_traversal_steps, visible_mask

wp = pytest.importorskip("warp")

GRID = GridSpec(shape=(12, 10, 6), voxel_size=5.0, origin=(-30.0, -25.0, -15.0))
CAMERA = Camera(width=16, height=12, fov_deg=90.0, max_depth=60.0)


def random_segments(rng, n):
    origin = rng.uniform(-40, 40, 3).astype(np.float32)  # sometimes outside the grid
    ends = (origin + rng.normal(0, 30, (n, 3))).astype(np.float32)
    ends[rng.random(n) < 0.05] = np.nan  # rays that cast nothing
    ends[: n // 10, 2] = origin[2]  # axis-aligned and in-plane segments
    return origin, ends


@pytest.mark.parametrize("seed", range(4))
def test_visible_mask_backends_agree(seed):
    rng = np.random.default_rng(seed)
    origin, ends = random_segments(rng, 500)
    steps = max_traversal_steps(GRID, 60.0)
    fast = jax.jit(lambda o, e: visible_mask(o, e, GRID, steps, "warp"))(origin, ends)
    slow = jax.jit(lambda o, e: visible_mask(o, e, GRID, steps, "jax"))(origin, ends)
    assert int(slow.sum()) > 0
    np.testing.assert_array_equal(np.asarray(fast), np.asarray(slow))


@pytest.mark.parametrize("seed", range(3))
def test_mark_frame_backends_agree(seed):
    """The one-pass kernel marks what the three XLA functions mark, out-of-range voxels and
    repeated voxels (the atomic min) included."""
    rng = np.random.default_rng(seed)
    origin, ends = random_segments(rng, 400)
    voxel = rng.integers(0, GRID.num_voxels + 5, 400).astype(np.int32)  # >= V: none
    voxel[:100] = voxel[100:200]  # many rays land in one voxel: the min decides
    depth = rng.uniform(0.5, 90.0, 400).astype(np.float32)
    steps = max_traversal_steps(GRID, 60.0)
    fast, slow = (
        jax.jit(lambda o, e, v, d, b=b: mark_frame(o, e, v, d, GRID, steps, b))(
            origin, ends, voxel, depth
        )
        for b in ("warp", "jax")
    )
    assert int(slow[1].sum()) > 0 and bool(np.isfinite(np.asarray(slow[2])).any())
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_batched_update_backends_agree():
    rng = np.random.default_rng(7)
    batch = 5
    depth = rng.uniform(1.0, 80.0, (batch, CAMERA.height, CAMERA.width)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = np.nan
    depth[rng.random(depth.shape) < 0.05] = -1.0
    pose = make_pose(
        rng.uniform(-35, 35, (batch, 3)), rng.uniform(-3, 3, batch), rng.uniform(-0.5, 0.5, batch)
    )
    state = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), maps.init(GRID))
    offline = rng.uniform(0, 1, (batch, *GRID.shape)).astype(np.float32)
    results = [
        maps.update_batch(
            state, depth, pose, CAMERA, GRID, maps.MapParams(backend=b), offline_attr=offline
        )
        for b in ("jax", "warp")
    ]
    assert int(results[0][1].visible.sum()) > 0
    for a, b in zip(jax.tree.leaves(results[0]), jax.tree.leaves(results[1]), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_unknown_backend_is_rejected():
    with pytest.raises(ValueError, match="backend"):
        visible_mask(jnp.zeros(3), jnp.ones((4, 3)), GRID, 8, "cuda")


@wp.kernel
def _offset_rays(
    shared: wp.array(dtype=wp.float32),
    per_env: wp.array(dtype=wp.float32),
    out: wp.array2d(dtype=wp.float32),
):
    env, ray = wp.tid()
    out[env, ray] = shared[ray] + per_env[env]


@pytest.mark.parametrize("threaded", [True, False])
@pytest.mark.parametrize("envs", [1, 2, 3, 7])
def test_launcher_matches_one_launch(envs, threaded):
    """`jax_launcher`, with environments sliced over CPU threads or as one `wp.jax_kernel`
    launch, writes every row from its own environment's inputs."""
    from apex_jax.core.backends import jax_launcher

    rays = 5
    call = jax_launcher(
        _offset_rays, num_outputs=1, dims_from="out", shared=("shared",), threaded=threaded
    )
    shared = np.arange(rays, dtype=np.float32) * 0.5
    per_env = np.arange(envs, dtype=np.float32) * 100.0
    (out,) = jax.jit(lambda s, p: call(s, p, dims=(envs, rays)))(shared, per_env)
    np.testing.assert_array_equal(np.asarray(out), per_env[:, None] + shared[None, :])
