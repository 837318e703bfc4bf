"""Scene renderer (`apex_jax.sim.render`) against the loop-by-loop reference and analytic cases.

The reference (`reference_render.py`, float64, interval classification of sorted face crossings)
is independent of the fast code. Depth is compared as planar depth: the fast code returns the
exact parameter of the entry face (no sampling), so the tolerance is float32 rounding (relative
1e-5), not a fraction of a voxel. Labels must be identical except for rays the reference flags
as ambiguous (passing within 1e-4 voxel of an edge or corner, starting on a face, or hitting at
max_depth), where float32 rounding may change the answer.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_render as ref

from apex_jax.core.geometry import Camera, GridSpec, make_pose
from apex_jax.core.raycast import DEFAULT_BACKEND
from apex_jax.sim import render as render_mod
from apex_jax.sim.render import (
    RenderParams,
    build_accel,
    render,
    render_batch,
    render_counted,
    render_indexed,
)

GRID = GridSpec(shape=(32, 32, 16), voxel_size=1.0, origin=(0.0, 0.0, 0.0))
# An odd voxel size and origin for generality (the simulator uses 1 m voxels at the origin).
GRID_ODD = GridSpec(shape=(20, 16, 10), voxel_size=2.5, origin=(-30.0, -17.5, -4.0))
CAM = Camera(width=12, height=10, fov_deg=90.0, max_depth=40.0)  # non-square: catches H/W swaps
JAX = RenderParams(backend="jax")
WARP = RenderParams(backend="warp")
# max_iterations > 1 + sum(n - 1): every ray ends
PLAIN = RenderParams(skip_empty=False, max_iterations=100, backend="jax")


def _scene(kind, seed, grid=GRID):
    rng = np.random.default_rng(seed)
    if kind == "boxes":
        return ref.random_boxes(rng, grid.shape, n_boxes=8)
    return ref.random_voxels(rng, grid.shape, density=0.03)


def _random_pose(rng, grid, outside=False):
    lo = np.asarray(grid.origin)
    hi = lo + np.asarray(grid.extent)
    if outside:  # beyond one face of the box (camera outside the scene)
        pos = rng.uniform(lo, hi)
        axis = rng.integers(0, 3)
        offset = rng.uniform(1, 8)
        pos[axis] = hi[axis] + offset if rng.random() < 0.5 else lo[axis] - offset
    else:
        pos = rng.uniform(lo + 0.5, hi - 0.5)
    yaw = rng.uniform(-math.pi, math.pi)
    pitch = rng.choice([rng.uniform(-math.pi / 2, math.pi / 2), -math.pi / 2, 0.0])
    return np.float32(pos), np.float32(yaw), np.float32(pitch)


def _render_np(labels, accel, pose, camera=CAM, grid=GRID, params=JAX):
    depth, label = render(labels, accel, make_pose(*pose), camera, grid, params)
    return np.asarray(depth), np.asarray(label)


def _compare_to_reference(labels, pose, camera=CAM, grid=GRID, params=JAX):
    depth, label = _render_np(labels, build_accel(labels), pose, camera, grid, params)
    assert depth.shape == label.shape == (camera.height, camera.width)
    assert depth.dtype == np.float32 and label.dtype == np.uint8
    rd, rl, amb = ref.render(
        labels,
        *pose,
        camera.width,
        camera.height,
        camera.fov_deg,
        camera.max_depth,
        grid.voxel_size,
        grid.origin,
    )
    ok = (label == rl) & np.isclose(depth, rd, rtol=1e-5, atol=1e-5 * grid.voxel_size)
    bad = ~ok & ~amb
    assert not bad.any(), (
        f"pose {pose}: {bad.sum()} pixels differ, e.g. {np.argwhere(bad)[:3].tolist()}: "
        f"depth {depth[bad][:3]} vs {rd[bad][:3]}, label {label[bad][:3]} vs {rl[bad][:3]}"
    )
    no_return = (rl == 0) & ~amb
    assert (depth[no_return] == np.float32(camera.max_depth)).all()
    return int(amb.sum()), int((rl != 0).sum())


@pytest.mark.parametrize("kind", ["boxes", "voxels"])
def test_matches_reference_random_scenes(kind):
    rng = np.random.default_rng(1 if kind == "boxes" else 2)
    ambiguous = hits = total = 0
    for seed in range(3):
        labels = _scene(kind, seed)
        for i in range(5):
            a, h = _compare_to_reference(labels, _random_pose(rng, GRID, outside=i == 4))
            ambiguous, hits, total = ambiguous + a, hits + h, total + CAM.width * CAM.height
    assert hits > total // 3  # the scenes are actually seen
    assert ambiguous < total // 50  # and the comparison is not vacuous


def test_matches_reference_odd_grid():
    rng = np.random.default_rng(3)
    labels = _scene("boxes", 7, GRID_ODD)
    for i in range(5):
        _compare_to_reference(labels, _random_pose(rng, GRID_ODD, outside=i == 4), grid=GRID_ODD)


def _wall_scene():
    labels = np.zeros(GRID.shape, np.uint8)
    labels[30:, :, :] = 9  # a wall whose face is the plane x = 30 m
    return labels


@pytest.mark.parametrize("params", [JAX, WARP], ids=["jax", "warp"])
def test_instance_image_is_the_hit_voxels_instance(params):
    """With a per-voxel instance grid the renderer returns the instance value of the voxel each
    pixel hit (0 for no return), as the reference's hit voxel says; batched and per-env forms
    agree."""
    rng = np.random.default_rng(11)
    labels = _scene("boxes", 4)
    instances = rng.integers(0, 256, labels.shape).astype(np.uint8)
    accel = build_accel(labels)
    checked = 0
    for i in range(4):
        pose = _random_pose(rng, GRID, outside=i == 3)
        depth, label, instance = map(
            np.asarray, render(labels, accel, make_pose(*pose), CAM, GRID, params, instances)
        )
        assert instance.dtype == np.uint8
        rd, rl, amb, ri = ref.render(
            labels,
            *pose,
            CAM.width,
            CAM.height,
            CAM.fov_deg,
            CAM.max_depth,
            GRID.voxel_size,
            GRID.origin,
            instances,
        )
        sure = ~amb
        assert (instance[sure] == ri[sure]).all()
        assert (instance[label == 0] == 0).all()
        checked += int((sure & (rl != 0)).sum())
    assert checked > 100
    stack = jnp.stack([jnp.asarray(labels), jnp.zeros_like(jnp.asarray(labels))])
    stack_accel = jnp.asarray(np.stack([accel, build_accel(np.zeros_like(labels))]))
    stack_inst = jnp.stack([jnp.asarray(instances), jnp.asarray(instances)])
    poses = make_pose(
        jnp.asarray([[3.0, 5.0, 8.0], [3.0, 5.0, 8.0]]), jnp.asarray([0.3, 0.3]), -0.2
    )
    _, _, batch_inst = render_batch(
        stack, stack_accel, jnp.asarray([0, 1], jnp.int32), poses, CAM, GRID, params, stack_inst
    )
    _, _, one = render(
        labels, accel, make_pose([3.0, 5.0, 8.0], 0.3, -0.2), CAM, GRID, params, instances
    )
    np.testing.assert_array_equal(np.asarray(batch_inst[0]), np.asarray(one))
    assert not np.asarray(batch_inst[1]).any()  # the empty scene hits nothing
    with pytest.raises(ValueError, match="scene_instances"):
        render_indexed(
            stack,
            stack_accel,
            jnp.int32(0),
            make_pose([3.0, 5.0, 8.0], 0.0),
            CAM,
            GRID,
            params,
            stack_inst[:1],
        )


def test_wall_face_planar_depth():
    labels = _wall_scene()
    depth, label = _render_np(labels, build_accel(labels), ([10, 16, 8], 0, 0))
    # Pixel (v, u) looks along (1, left, up); it meets x = 30 at y = 16 + 20 left, z = 8 + 20 up.
    f = CAM.focal
    left = -(np.arange(CAM.width) + 0.5 - CAM.width / 2) / f
    up = -(np.arange(CAM.height) + 0.5 - CAM.height / 2) / f
    sees = (np.abs(up)[:, None] < 8 / 20) & (np.abs(left)[None, :] < 16 / 20)
    assert 20 < sees.sum() < sees.size
    assert (depth[sees] == 20.0).all() and (label[sees] == 9).all()
    assert (depth[~sees] == CAM.max_depth).all() and (label[~sees] == 0).all()  # leave the box


def test_surface_at_max_depth_is_no_return():
    """From outside the box: the wall 40 m away (= max_depth) is a no return, 39.5 m a hit."""
    labels = _wall_scene()
    accel = build_accel(labels)
    depth, label = _render_np(labels, accel, ([-10.0, 16.0, 8.0], 0, 0))
    assert (depth == 40.0).all() and (label == 0).all()
    depth, label = _render_np(labels, accel, ([-9.5, 16.0, 8.0], 0, 0))
    assert depth[5, 6] == 39.5 and label[5, 6] == 9


def _ray_box(origin, d, lo, hi):
    """Slab test (float64): entry parameter and whether the entry point is within 1e-3 of an
    edge of the box (two coordinates on the box boundary)."""
    t_lo, t_hi = -np.inf, np.inf
    for a in range(3):
        ta, tb = (lo[a] - origin[a]) / d[a], (hi[a] - origin[a]) / d[a]
        t_lo, t_hi = max(t_lo, min(ta, tb)), min(t_hi, max(ta, tb))
    if not 0 < t_lo < t_hi:
        return None, False
    q = origin + t_lo * d
    on_boundary = sum(min(abs(q[a] - lo[a]), abs(q[a] - hi[a])) < 1e-3 for a in range(3))
    return t_lo, on_boundary >= 2


def test_oblique_box_analytic():
    lo, hi = np.array([20.0, 8.0, 2.0]), np.array([26.0, 22.0, 9.0])
    labels = np.zeros(GRID.shape, np.uint8)
    labels[20:26, 8:22, 2:9] = 4
    position, yaw, pitch = np.float32([5.5, 12.3, 6.7]), np.float32(0.35), np.float32(-0.12)
    depth, label = _render_np(labels, build_accel(labels), (position, yaw, pitch))
    rays = ref.camera_rays(CAM.width, CAM.height, 90.0, float(yaw), float(pitch))  # forward = 1
    hits = 0
    for v in range(CAM.height):
        for u in range(CAM.width):
            t, near_edge = _ray_box(position.astype(np.float64), rays[v, u], lo, hi)
            if near_edge:
                continue
            if t is None:
                assert depth[v, u] == CAM.max_depth and label[v, u] == 0
            else:
                hits += 1
                assert label[v, u] == 4 and abs(depth[v, u] - t) < 1e-5 * t, (v, u, depth[v, u], t)
    assert 10 < hits < CAM.width * CAM.height


def _ground_scene(grid):
    labels = np.zeros(grid.shape, np.uint8)
    labels[:, :, :3] = 1  # ground top at z = 3 m
    labels[:, :, 2] = 7
    return labels


def test_downward_camera_sees_the_ground():
    labels = _ground_scene(GRID)
    accel = build_accel(labels)
    x, y, yaw = 16.3, 15.6, np.float32(0.7)
    rays = ref.camera_rays(CAM.width, CAM.height, 90.0, float(yaw), float(np.float32(-math.pi / 2)))
    for altitude in (12.0, 17.0):  # 17: the camera is above the scene box and looks into it
        # Planar depth altitude - 3 wherever the ground point lies in the scene box.
        ground = np.asarray([x, y]) + (altitude - 3.0) * rays[..., :2]
        inside = np.all((ground > 1e-3) & (ground < 32 - 1e-3), axis=-1)
        assert inside.sum() > 20
        for params in (JAX, WARP):
            depth, label = _render_np(
                labels, accel, ([x, y, altitude], yaw, -math.pi / 2), params=params
            )
            np.testing.assert_allclose(depth[inside], altitude - 3.0, rtol=1e-5)
            assert (label[inside] == 7).all()
            assert (depth[~inside] == CAM.max_depth).all() and (label[~inside] == 0).all()


def test_no_return_cases():
    labels = _ground_scene(GRID)
    accel = build_accel(labels)
    cases = [
        ([16.2, 15.1, 8.3], 0.3, 1.2),  # looking up into the sky
        ([-10.0, 16.0, 8.0], math.pi, 0.0),  # outside the box, looking away
        ([40.0, 16.0, 20.0], 0.0, 0.5),  # outside, above and beyond
        ([float("nan"), 16.0, 8.0], 0.0, 0.0),  # non-finite poses
        ([16.0, 16.0, 8.0], float("inf"), 0.0),
        ([16.0, 16.0, 8.0], 0.0, float("nan")),
    ]
    for pose in cases:
        for params in (JAX, WARP):
            depth, label = _render_np(labels, accel, pose, params=params)
            assert (depth == CAM.max_depth).all() and (label == 0).all(), pose


def test_camera_inside_solid_reads_depth_zero():
    labels = _ground_scene(GRID)
    for params in (JAX, WARP):
        depth, label = _render_np(
            labels, build_accel(labels), ([5.5, 5.5, 2.5], 0.0, -0.3), params=params
        )
        assert (depth == 0.0).all() and (label == 7).all()


def test_build_accel_matches_brute_force():
    rng = np.random.default_rng(4)
    for density in (0.0, 0.02, 0.1):
        labels = ref.random_voxels(rng, (9, 7, 6), density)
        for cap in (3, 255):
            accel = build_accel(labels, max_distance=cap)
            assert accel.shape == (9, 7, 6, 4) and accel.dtype == np.uint8
            for channel, axis in enumerate((None, 0, 1, 2)):
                expected = ref.chebyshev_distance(labels, cap, layer_axis=axis)
                np.testing.assert_array_equal(accel[..., channel], expected, f"channel {channel}")
    stack = np.stack(
        [ref.random_voxels(rng, (6, 6, 4), density) for density in (0, 0.05, 0.1, 0.3)]
    )
    for cap in (2, 255):  # a stack's scenes, built in threads, each as on its own and in order
        built = build_accel(stack, max_distance=cap)
        for scene, labels in enumerate(stack):
            np.testing.assert_array_equal(built[scene], build_accel(labels, max_distance=cap))


def test_skipping_changes_nothing():
    """The accelerated march equals the plain DDA bit for bit (and needs far fewer iterations)."""
    rng = np.random.default_rng(5)
    for seed, kind in enumerate(["boxes", "voxels", "boxes"]):
        labels = _scene(kind, 10 + seed)
        accel = build_accel(labels)
        for i in range(3):
            pose = make_pose(*_random_pose(rng, GRID, outside=i == 2))
            fast = render_counted(labels, accel, pose, CAM, GRID)
            plain = render_counted(labels, accel, pose, CAM, GRID, PLAIN)
            np.testing.assert_array_equal(fast[0], plain[0])
            np.testing.assert_array_equal(fast[1], plain[1])
            assert (fast[2] >= 0).all() and (plain[2] >= 0).all()  # every ray resolved
            assert fast[2].sum() <= plain[2].sum()
    # Degenerate rays (integer and half-integer cameras, yaw k pi / 4, pitch 0 / +-pi/4 / -pi/2:
    # exact ties through voxel edges and corners): still bit for bit, on both backends.
    labels = _scene("boxes", 13)
    accel = build_accel(labels)
    for _ in range(6):
        position = rng.integers(1, [31, 31, 15]) + rng.choice([0.0, 0.5], 3)
        pitch = rng.choice([0.0, -math.pi / 4, math.pi / 4, -math.pi / 2])
        pose = make_pose(position, rng.integers(-4, 4) * math.pi / 4, pitch)
        fast = render_counted(labels, accel, pose, CAM, GRID)
        plain = render_counted(labels, accel, pose, CAM, GRID, PLAIN)
        warp = render_counted(labels, accel, pose, CAM, GRID, WARP)
        for x, y, z in zip(fast[:2], plain[:2], warp[:2], strict=True):
            np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(x, z)
    # An open scene: the skipping march takes a handful of jumps where the DDA walks.
    labels = _ground_scene(GRID)
    pose = make_pose([3.2, 4.1, 12.5], 0.6, -0.2)
    fast = render_counted(labels, build_accel(labels), pose, CAM, GRID)[2]
    plain = render_counted(labels, build_accel(labels), pose, CAM, GRID, PLAIN)[2]
    assert fast.max() <= 12 and plain.mean() > 3 * fast.mean()


SHORT = RenderParams(max_iterations=3)


def test_unresolved_rays_are_no_return():
    labels = _scene("voxels", 3)
    accel = build_accel(labels)
    pose = make_pose([3.2, 4.1, 12.5], 0.6, -0.2)
    for backend in ("jax", "warp"):
        short = RenderParams(max_iterations=SHORT.max_iterations, backend=backend)
        depth, label, its = map(np.asarray, render_counted(labels, accel, pose, CAM, GRID, short))
        unresolved = its == -1
        assert unresolved.any() and (its[~unresolved] <= SHORT.max_iterations).all()
        assert (depth[unresolved] == CAM.max_depth).all() and (label[unresolved] == 0).all()


def test_backends_agree_single():
    rng = np.random.default_rng(6)
    for seed, kind in enumerate(["boxes", "voxels"]):
        labels = _scene(kind, 20 + seed)
        accel = build_accel(labels)
        for i in range(4):
            pose = make_pose(*_random_pose(rng, GRID, outside=i == 3))
            for jax_params, warp_params in (
                (JAX, WARP),
                (PLAIN, RenderParams(skip_empty=False, max_iterations=100, backend="warp")),
                (SHORT, RenderParams(max_iterations=SHORT.max_iterations, backend="warp")),
            ):
                a = render_counted(labels, accel, pose, CAM, GRID, jax_params)
                b = render_counted(labels, accel, pose, CAM, GRID, warp_params)
                for x, y in zip(a, b, strict=True):
                    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _batch_inputs():
    rng = np.random.default_rng(7)
    scenes = np.stack([_scene("boxes", 30), _scene("voxels", 31)])
    poses = [_random_pose(rng, GRID) for _ in range(4)]
    batch = make_pose(
        np.stack([p[0] for p in poses]),
        np.stack([p[1] for p in poses]),
        np.stack([p[2] for p in poses]),
    )
    return scenes, build_accel(scenes), jnp.asarray([0, 1, 1, 0], jnp.int32), poses, batch


def test_backends_agree_batched():
    scenes, accel, index, poses, batch = _batch_inputs()
    scenes_d, accel_d = jnp.asarray(scenes), jnp.asarray(accel)
    out = {}
    for params in (JAX, WARP):
        depth, label = render_batch(scenes_d, accel_d, index, batch, CAM, GRID, params)
        assert depth.shape == label.shape == (4, CAM.height, CAM.width)
        out[params.backend] = (np.asarray(depth), np.asarray(label))
        for b in range(4):  # each environment renders its own scene
            single = _render_np(
                scenes[int(index[b])], accel[int(index[b])], poses[b], params=params
            )
            # The batched and the single pose compile apart: XLA:CPU may contract or vectorise
            # the ray set-up differently (seen: 1-2 ulp on one CPU, none on another).
            np.testing.assert_allclose(out[params.backend][0][b], single[0], rtol=1e-6, atol=0)
            np.testing.assert_array_equal(out[params.backend][1][b], single[1])
    np.testing.assert_array_equal(out["jax"][0], out["warp"][0])
    np.testing.assert_array_equal(out["jax"][1], out["warp"][1])


def test_user_vmap_of_per_env_render_copies_no_scene():
    """A simulator written for one env and vmapped (scene stack unbatched, or per-env scenes
    batched) gives the same images on both backends and as render_batch."""
    scenes, accel, index, _, batch = _batch_inputs()
    scenes_d, accel_d = jnp.asarray(scenes), jnp.asarray(accel)
    expected = render_batch(scenes_d, accel_d, index, batch, CAM, GRID)
    for params in (JAX, WARP):

        @jax.jit
        def step(index, pose, params=params):
            return render_indexed(scenes_d, accel_d, index, pose, CAM, GRID, params)

        got = jax.vmap(step)(index, batch)
        np.testing.assert_array_equal(got[0], expected[0])
        np.testing.assert_array_equal(got[1], expected[1])
    # Per-environment scene arrays vmapped too (the Warp rule folds them into the stack).
    per_env = jax.vmap(lambda lab, acc, pose: render(lab, acc, pose, CAM, GRID, WARP))(
        scenes_d[index], accel_d[index], batch
    )
    np.testing.assert_array_equal(per_env[0], expected[0])
    np.testing.assert_array_equal(per_env[1], expected[1])
    # Nested vmap (e.g. envs x cameras) through the Warp rule.
    nested = jax.vmap(
        jax.vmap(lambda i, pose: render_indexed(scenes_d, accel_d, i, pose, CAM, GRID, WARP))
    )(index.reshape(2, 2), jax.tree.map(lambda x: x.reshape(2, 2, *x.shape[1:]), batch))
    np.testing.assert_array_equal(np.asarray(nested[0]).reshape(expected[0].shape), expected[0])


def test_jit_compiles_once_per_static_shape():
    labels = _ground_scene(GRID)
    accel = jnp.asarray(build_accel(labels))
    cache = render_mod._render_indexed_jit._cache_size
    render(labels, accel, make_pose([3.0, 5.0, 8.0], 0.1, -0.1), CAM, GRID)  # compiled (now)
    before = cache()
    for x in (4.0, 5.0):
        render(labels, accel, make_pose([x, 5.0, 8.0], x, -0.1), CAM, GRID)
    assert cache() == before
    render(labels, accel, make_pose([x, 5.0, 8.0], x, -0.1), CAM, GRID, SHORT)
    assert cache() == before + 1  # a new static configuration compiles once more
    batch_cache = render_mod._render_batch_jit._cache_size
    stack, stack_accel = jnp.stack([labels, labels]), jnp.stack([accel, accel])
    for i, x in enumerate((3.0, 4.0, 5.0)):
        poses = make_pose(jnp.full((4, 3), x), jnp.zeros(4), jnp.zeros(4))
        render_batch(stack, stack_accel, jnp.zeros(4, jnp.int32), poses, CAM, GRID)
        before = batch_cache() if i == 0 else before
    assert batch_cache() == before


def test_bad_inputs_raise_value_error():
    labels = _ground_scene(GRID)
    accel = build_accel(labels)
    pose = make_pose([5.0, 5.0, 8.0], 0.0)
    with pytest.raises(ValueError, match="labels"):
        render(labels.astype(np.float32), accel, pose, CAM, GRID)
    with pytest.raises(ValueError, match="labels"):
        render(labels[:-1], accel, pose, CAM, GRID)
    with pytest.raises(ValueError, match="accel"):
        render(labels, accel[..., 0], pose, CAM, GRID)
    with pytest.raises(ValueError, match="pose.position"):
        render(labels, accel, make_pose([5.0, 5.0], 0.0), CAM, GRID)
    with pytest.raises(ValueError, match="pose"):
        render(labels, accel, ([5.0, 5.0, 8.0], 0.0, 0.0), CAM, GRID)
    with pytest.raises(ValueError, match="camera"):
        render(labels, accel, pose, GRID, GRID)
    stack, stack_accel = labels[None], accel[None]
    poses = make_pose(np.zeros((2, 3)), np.zeros(2))
    with pytest.raises(ValueError, match="scene_index"):
        render_batch(stack, stack_accel, np.zeros(2, np.float32), poses, CAM, GRID)
    with pytest.raises(ValueError, match="poses.position"):
        render_batch(stack, stack_accel, np.zeros(3, np.int32), poses, CAM, GRID)
    with pytest.raises(ValueError, match="scene_accel"):
        render_batch(stack, stack_accel[..., :2], np.zeros(2, np.int32), poses, CAM, GRID)
    with pytest.raises(ValueError, match="scene_labels"):
        render_indexed(labels, accel, 0, pose, CAM, GRID)
    with pytest.raises(ValueError, match="backend"):
        RenderParams(backend="cuda")
    with pytest.raises(ValueError, match="max_iterations"):
        RenderParams(max_iterations=-1)
    with pytest.raises(ValueError, match="labels"):
        build_accel(labels[0])


def test_render_params_is_hashable_static_config():
    assert hash(RenderParams()) == hash(RenderParams())
    assert WARP != JAX and RenderParams().backend == DEFAULT_BACKEND
    with pytest.raises(dataclasses_frozen_error()):
        RenderParams().max_iterations = 3  # type: ignore[misc]


def dataclasses_frozen_error():
    import dataclasses

    return dataclasses.FrozenInstanceError


@pytest.mark.slow
@pytest.mark.parametrize("params", [JAX, WARP], ids=["jax", "warp"])
def test_a_stack_past_two_gigabytes_renders_its_last_scene(params):
    """Scenes are indexed as (scene, voxel within it), never by one int32 offset into the
    stack: the last scene of a stack whose render structure holds more than 2^31 bytes renders
    as it does alone (129 scenes of 256 x 256 x 64 voxels: 2.2 GB of structure)."""
    shape = (256, 256, 64)
    grid = GridSpec(shape=shape, voxel_size=1.0, origin=(0.0, 0.0, 0.0))
    count = 2**31 // (int(np.prod(shape)) * render_mod.ACCEL_CHANNELS) + 1
    last = np.zeros(shape, np.uint8)
    last[:, :, :2] = 3
    last[150:170, 120:140, 2:30] = 9
    labels = np.zeros((count, *shape), np.uint8)
    labels[-1] = last
    accel = np.full((count, *shape, render_mod.ACCEL_CHANNELS), 255, np.uint8)  # empty scenes
    accel[-1] = build_accel(last)
    assert accel.nbytes > 2**31
    camera = Camera(width=32, height=32, fov_deg=90.0, max_depth=100.0)
    pose = make_pose(np.array([120.0, 130.0, 10.0]), 0.0, -0.2)
    alone = render_indexed(last[None], accel[-1:], jnp.int32(0), pose, camera, grid, params)
    stacked = render_indexed(labels, accel, jnp.int32(count - 1), pose, camera, grid, params)
    del labels, accel
    assert np.any(np.asarray(alone[1]) == 9)
    for a, b in zip(alone, stacked, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
