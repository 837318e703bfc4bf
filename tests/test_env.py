"""AerialObjectNav: motion, collision, success radius, bounds, truncation, auto-reset, batching,
offline attraction maps and the gymnasium adapters, on small scenes and a 16 x 16 camera."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference
from tiny import SPEC, TENT, ground_scene, hand_dataset, small_dataset, task_batch

from apex_jax.core.geometry import Camera
from apex_jax.sim import offline, scenes
from apex_jax.sim.env import AerialObjectNav, EnvConfig

CAMERA = Camera(width=16, height=16, fov_deg=90.0, max_depth=100.0)
CONFIG = EnvConfig(camera=CAMERA)
FORWARD, LEFT, RIGHT, AROUND, UP, DOWN = range(6)


@pytest.fixture(scope="module")
def dataset():
    return small_dataset()


def hand(labels, start, yaw, goal, instances=None):
    """One hand-built scene whose only task asks for the tent instance 1 centred at `goal`."""
    return hand_dataset(labels, task_batch(start, yaw, goal), instances)


def make_env(data, **config):
    return AerialObjectNav(
        data, "train", dataclasses.replace(CONFIG, **config), allow_empty_attraction=True
    )


_reset = jax.jit(lambda e, k: e.reset(k))
_step = jax.jit(lambda e, s, a: e.step(s, a))
"""Compiled once per env configuration and shapes: the env is an argument, so every test's env
of the same configuration reuses them."""


def run(env, actions, key=0):
    state = _reset(env, jax.random.PRNGKey(key))
    states = []
    for action in actions:
        state = _step(env, state, jnp.int32(action))
        states.append(state)
    return states


def test_forward_moves_ten_metres_and_turns_keep_cardinal_headings(dataset):
    env = make_env(hand(ground_scene(), (20.0, 48.0, 8.0), 0.0, (90, 90, 3)))
    states = run(env, [FORWARD, LEFT, FORWARD, UP, AROUND])
    positions = [np.asarray(s.pipeline_state.position) for s in states]
    np.testing.assert_allclose(positions[0], [30, 48, 8], atol=1e-5)
    np.testing.assert_allclose(positions[2], [30, 58, 8], atol=1e-4)
    np.testing.assert_allclose(positions[3], [30, 58, 13], atol=1e-4)
    assert math.isclose(float(states[4].pipeline_state.yaw), -math.pi / 2, abs_tol=1e-5)
    assert float(states[2].pipeline_state.path) == pytest.approx(20.0)
    assert not any(float(s.done) for s in states)


def test_collision_into_a_wall_but_not_parallel_to_it(dataset):
    labels = ground_scene()
    labels[40:42, :, :] = scenes.class_id("building")  # a wall whose face is the plane x = 40 m
    into = make_env(hand(labels, (20.0, 48.0, 8.0), 0.0, (90, 90, 3)))
    first, second = run(into, [FORWARD, FORWARD])
    assert float(first.done) == 0.0  # x = 30: 10 m short of the wall
    assert float(second.done) == 1.0 and float(second.info["collision"]) == 1.0
    assert float(second.reward) == pytest.approx(-50.0)
    along = make_env(hand(labels, (37.0, 20.0, 8.0), math.pi / 2, (90, 90, 3)))
    for state in run(along, [FORWARD, FORWARD, FORWARD]):  # 3 m from the face, moving along it
        assert float(state.done) == 0.0 and float(state.info["collision"]) == 0.0


@pytest.mark.parametrize(("gap", "succeeds"), [(9.9, True), (10.1, False)])
def test_success_radius_is_ten_metres(dataset, gap, succeeds):
    target = (30.0 + gap, 48.0, 8.0)
    env = make_env(hand(ground_scene(), (20.0, 48.0, 8.0), 0.0, target))
    (state,) = run(env, [FORWARD])
    assert float(state.info["success"]) == float(succeeds)
    assert float(state.done) == float(succeeds)
    if succeeds:
        assert float(state.reward) == pytest.approx(50.0)


def test_a_crash_near_the_goal_is_a_collision_not_a_success(dataset):
    """The forward move ends 2 m from the goal but sweeps through a wall on its way: a failure
    (-50), never a success, and training cannot profit from cutting through obstacles."""
    labels = ground_scene()
    labels[25:27, 40:56, :20] = scenes.class_id("building")  # a wall across the move at x = 25
    env = make_env(hand(labels, (20.0, 48.0, 8.0), 0.0, (32.0, 48.0, 8.0)))
    (state,) = run(env, [FORWARD])
    assert float(state.info["collision"]) == 1.0 and float(state.info["success"]) == 0.0
    assert float(state.done) == 1.0 and float(state.reward) == pytest.approx(-50.0)


def test_reaching_a_distractor_is_not_a_success(dataset):
    """Two tents: the goal (instance 1) far away, a distractor (instance 2) where the move ends.
    Only the goal instance counts, for success and for the distance metrics."""
    labels, instances = ground_scene(), np.zeros(SPEC.shape, np.uint8)
    labels[32:35, 46:49, 2:4], instances[32:35, 46:49, 2:4] = TENT, 2  # the distractor
    labels[80:83, 80:83, 2:4], instances[80:83, 80:83, 2:4] = TENT, 1  # the goal
    env = make_env(hand(labels, (20.0, 48.0, 8.0), 0.0, (81.5, 81.5, 3.0), instances))
    (state,) = run(env, [FORWARD])
    assert float(state.info["success"]) == 0.0 and float(state.done) == 0.0
    assert float(state.metrics["distance_to_target"]) == pytest.approx(
        math.dist((30.0, 48.0, 8.0), (81.5, 81.5, 3.0)), rel=1e-5
    )


def test_step_input_is_scaled_the_same_whatever_the_episode_length(dataset):
    """The policy's step-fraction input is steps / step_scale (100), in training (100 steps) and
    in evaluation (201) alike."""
    data = hand(ground_scene(), (48.0, 48.0, 8.0), 0.0, (90, 90, 3))
    for max_steps in (100, 201):
        env = make_env(data, max_steps=max_steps)
        states = run(env, [LEFT] * 5)
        assert float(states[-1].obs["state"][5]) == pytest.approx(5 / 100)


def test_leaving_the_map_grid_terminates(dataset):
    env = make_env(hand(ground_scene(), (48.0, 48.0, 8.0), 0.0, (90, 90, 3)))
    states = run(env, [UP] * 5)  # the map reaches 25 m above the start
    assert [float(s.done) for s in states] == [0, 0, 0, 0, 1]
    assert float(states[-1].info["out_of_bounds"]) == 1.0
    assert float(states[-1].info["truncation"]) == 0.0


def test_truncation_is_not_termination(dataset):
    env = make_env(hand(ground_scene(), (48.0, 48.0, 8.0), 0.0, (90, 90, 3)), max_steps=3)
    states = run(env, [LEFT, LEFT, LEFT])
    assert [float(s.done) for s in states] == [0, 0, 1]
    last = states[-1]
    assert float(last.info["truncation"]) == 1.0
    assert float(last.info["success"]) == float(last.info["collision"]) == 0.0
    assert float(last.reward) == 0.0  # no sparse term on truncation
    # the finished episode's last observation is kept; the state is a new episode
    assert int(last.pipeline_state.steps) == 0
    assert float(last.info["final_obs"]["state"][5]) == pytest.approx(3 / 100)  # steps / 100


def test_auto_reset_draws_new_tasks_inside_jit(dataset):
    env = make_env(dataset, max_steps=1)
    step = jax.jit(lambda e, s, a: jax.vmap(e.step)(s, a))
    state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), 8))
    tasks = set()
    for _ in range(4):
        state = step(env, state, jnp.full(8, LEFT, jnp.int32))
        assert np.all(np.asarray(state.done) == 1.0)
        tasks |= set(np.asarray(state.pipeline_state.task).tolist())
    assert len(tasks) > 1
    start = np.asarray(env.arrays.tasks.start)[np.asarray(state.pipeline_state.task)]
    np.testing.assert_allclose(np.asarray(state.pipeline_state.position), start)


def test_batch_of_64_steps_under_jit_without_recompiling(dataset):
    env = make_env(dataset)
    step = jax.jit(lambda e, s, a: jax.vmap(e.step)(s, a))
    state = jax.jit(lambda e, k: jax.vmap(e.reset)(k))(
        env, jax.random.split(jax.random.PRNGKey(0), 64)
    )
    rng = np.random.default_rng(0)
    for _ in range(3):
        state = step(env, state, jnp.asarray(rng.integers(0, 6, 64), jnp.int32))
    assert step._cache_size() == 1
    assert state.obs["attr"].shape == (64, 10, 20, 20) and state.obs["obst"].shape == (64, 4, 8, 8)
    for leaf in jax.tree.leaves(state.obs):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_bad_actions_and_config_are_rejected(dataset):
    env = make_env(dataset)
    env.check_action(np.arange(6))
    for bad in ([6], [-1], np.asarray([0.5])):
        with pytest.raises(ValueError, match="action"):
            env.check_action(bad)
    with pytest.raises(ValueError, match="offline_attr"):
        AerialObjectNav(dataset, "train", CONFIG)
    with pytest.raises(ValueError, match="action_set"):
        EnvConfig(action_set="joystick")


def test_offline_maps_score_the_goal_and_context_above_the_rest(dataset):
    coverage = offline.CoverageConfig(spacing=40.0, camera=CAMERA)
    attr = offline.build_offline_maps(dataset, "train", coverage)
    tasks = dataset.train_tasks
    assert attr.shape == (tasks.num_tasks, 40, 40, 10) and np.all(np.isfinite(attr))
    np.testing.assert_array_equal(attr, offline.build_offline_maps(dataset, "train", coverage))
    grid = coverage.grid
    above = 0
    for i in range(tasks.num_tasks):
        observed = attr[i] > 0
        assert observed.mean() > 0.01 and np.all((attr[i] >= 0) & (attr[i] <= 1))
        ijk = np.floor(
            (tasks.goal[i] - tasks.start[i] - np.asarray(grid.origin)) / grid.voxel_size
        ).astype(int)
        near = attr[i][tuple(slice(max(c - 1, 0), c + 2) for c in ijk)]
        above += near.max() > attr[i][observed].mean()  # the goal's surroundings stand out
        assert attr[i].max() >= 0.5  # something goal-like or contextual was scored high
    assert above >= tasks.num_tasks / 2


def test_map_period_refreshes_attraction_and_exploration_every_k_steps(dataset):
    """The paper's asynchrony: obstacle map every step, the slow maps every map_period steps."""
    env = make_env(dataset, map_period=2)
    first = env.reset(jax.random.PRNGKey(5)).pipeline_state.maps
    states = run(env, [LEFT, LEFT, LEFT, LEFT], key=5)  # each turn shows a new quarter
    expl = [float(first.expl.sum())] + [float(s.pipeline_state.maps.expl.sum()) for s in states]
    obst = [int(first.obst.sum())] + [int(s.pipeline_state.maps.obst.sum()) for s in states]
    assert expl[1] == expl[0] and expl[2] > expl[1]  # step 1 stale, step 2 refreshed
    assert expl[3] == expl[2] and expl[4] > expl[3]
    assert obst[1] > obst[0] and obst[3] > obst[2]  # obstacles also on the stale steps
    assert float(states[0].reward) == 0.0 and float(states[1].reward) != 0.0


def test_online_attraction_scores_observed_voxels(dataset):
    """attraction="online": simulated CAP + SEG masks and scores feed the closest-first rule."""
    env = AerialObjectNav(dataset, "train", dataclasses.replace(CONFIG, attraction="online"))
    state = run(env, [LEFT, LEFT, LEFT], key=2)[-1]
    attr = np.asarray(state.pipeline_state.maps.attr)
    observed = np.isfinite(np.asarray(state.pipeline_state.maps.attr_depth))
    assert observed.any()
    assert np.all(attr[observed] >= 0.1) and np.all(attr[observed] <= 1.0)
    assert np.all(attr[~observed] == 0.0)


def test_curriculum_stage_one_drops_attraction_and_success_rewards(dataset):
    from apex_jax.experiments import curriculum

    target = (39.9, 48.0, 8.0)  # reached by the first forward move
    env = make_env(hand(ground_scene(), (20.0, 48.0, 8.0), 0.0, target))
    stage_one = curriculum.stage_env(env, 1)
    assert stage_one.arrays is env.arrays  # no scene copied
    # one static config: both stages are one compiled step
    assert stage_one.config == env.config
    assert jax.tree.structure(stage_one) == jax.tree.structure(env)
    (full,) = run(env, [FORWARD])
    (first,) = run(stage_one, [FORWARD])
    assert float(full.info["success"]) == float(first.info["success"]) == 1.0
    assert float(full.reward) == pytest.approx(50.0) and float(first.reward) == 0.0
    with pytest.raises(ValueError, match="camera"):
        env.with_config(camera=Camera(width=8, height=8))


def test_envs_of_one_dataset_build_its_render_structure_once(dataset):
    from apex_jax.sim import render

    first = make_env(dataset)
    again = make_env(dataset, max_steps=7)
    assert again.arrays.accel is first.arrays.accel
    np.testing.assert_array_equal(first.arrays.accel, render.build_accel(dataset.labels))
    other = make_env(hand(ground_scene(), (20.0, 48.0, 8.0), 0.0, (39.9, 48.0, 8.0)))
    assert other.arrays.accel is not first.arrays.accel
    labels = np.asarray(other.arrays.labels)
    np.testing.assert_array_equal(other.arrays.accel, render.build_accel(labels))


def test_scene_accel_files_are_read_back(tmp_path, monkeypatch):
    """With `keep_scene_accel` a built structure is written once and later read, not rebuilt."""
    from apex_jax.sim import env as env_module
    from apex_jax.sim import render

    labels = np.zeros((1, 6, 5, 4), np.uint8)
    labels[0, 2, 2, 1] = 3
    env_module.keep_scene_accel(tmp_path)
    try:
        built = np.asarray(env_module.scene_accel(labels))
        assert len(list(tmp_path.glob("accel-*.npy"))) == 1
        env_module._ACCEL.clear()  # a new process: nothing in memory
        monkeypatch.setattr(render, "build_accel", lambda *_: pytest.fail("rebuilt"))
        np.testing.assert_array_equal(np.asarray(env_module.scene_accel(labels)), built)
    finally:
        env_module.keep_scene_accel(None)
        env_module._ACCEL.clear()


IMAGES = {"observation": "images", "image_side": 8}  # the 16 x 16 frame pooled over 2 x 2


def test_image_observation_matches_the_pixel_by_pixel_reference(dataset):
    """The "images" mode (the "w/o 3D map" ablation): depth / max_depth and the offline attraction
    of each pixel's hit voxel, average-pooled, against `reference.image_observation`, at the
    reset frame and after moves; the self state is the maps mode's."""
    grid = CONFIG.grid
    rng = np.random.default_rng(0)
    attr = rng.uniform(0.1, 1.0, (dataset.train_tasks.num_tasks, *grid.shape)).astype(np.float32)
    env = AerialObjectNav(dataset, "train", dataclasses.replace(CONFIG, **IMAGES), attr)
    assert env.observation_size == {"image": (2, 8, 8), "state": (6,)}
    states = [_reset(env, jax.random.PRNGKey(1)), *run(env, [FORWARD, LEFT, UP], key=1)]
    scored = 0.0
    for state in states:
        nav = state.pipeline_state
        depth = np.asarray(env.render_frame(nav, CAMERA)[0])
        expected, ambiguous = reference.image_observation(
            depth, np.asarray(nav.position - nav.origin), float(nav.yaw), CAMERA, grid,
            attr[int(nav.task)], 8,
        )  # fmt: skip
        image = np.asarray(state.obs["image"])
        np.testing.assert_allclose(image[0], expected[0], atol=1e-5)
        assert ambiguous.mean() < 0.5
        np.testing.assert_allclose(image[1][~ambiguous], expected[1][~ambiguous], atol=1e-5)
        scored = max(scored, float(image[1].max()))
    assert scored > 0.1  # some pixels hit scored voxels
    maps_env = AerialObjectNav(dataset, "train", CONFIG, attr)
    np.testing.assert_array_equal(
        maps_env.reset(jax.random.PRNGKey(1)).obs["state"], states[0].obs["state"]
    )


def test_images_mode_shapes_values_online_and_errors(dataset):
    """A batch in "images" mode with online attraction (the evaluation's): every observation
    (final_obs too) has `observation_size`'s shapes, values in [0, 1], no NaN."""
    config = dataclasses.replace(CONFIG, attraction="online", **IMAGES)
    env = AerialObjectNav(dataset, "train", config)
    state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    step = jax.jit(jax.vmap(lambda e, s, a: e.step(s, a), in_axes=(None, 0, 0)))
    for action in (LEFT, FORWARD, LEFT):
        state = step(env, state, jnp.full(4, action, jnp.int32))
    for obs in (state.obs, state.info["final_obs"]):
        assert {key: value.shape[1:] for key, value in obs.items()} == env.observation_size
        image = np.asarray(obs["image"])
        assert np.all(np.isfinite(image)) and image.min() >= 0.0 and image.max() <= 1.0
        assert image[:, 0].min() < 1.0  # something was seen
    with pytest.raises(ValueError, match="observation must be one of"):
        EnvConfig(observation="rgb")
    with pytest.raises(ValueError, match="multiples"):
        EnvConfig(camera=CAMERA, observation="images", image_side=5)


@pytest.mark.parametrize(("dtype", "half_unit"), [("float16", 2.0**-11), ("bfloat16", 2.0**-8)])
def test_narrow_map_storage_stays_within_its_bound_of_the_float32_maps(dataset, dtype, half_unit):
    """The same flight with the maps stored in float16 / bfloat16 (`EnvConfig.map_dtype`):
    attraction is the float32 map's rounded, exploration within n half-units of its largest
    value after n steps (`core.maps`, "Storage"); the episodes end alike."""
    actions = [FORWARD, LEFT, FORWARD, RIGHT, FORWARD, FORWARD, UP, FORWARD, AROUND, FORWARD]
    wide = run(make_env(dataset), actions, key=3)
    narrow = run(make_env(dataset, map_dtype=dtype), actions, key=3)
    for n, (a, b) in enumerate(zip(wide, narrow, strict=True), start=1):
        maps_a, maps_b = a.pipeline_state.maps, b.pipeline_state.maps
        assert maps_b.attr.dtype == maps_b.expl.dtype == maps_b.attr_depth.dtype == jnp.dtype(dtype)
        assert float(a.done) == float(b.done)
        np.testing.assert_array_equal(
            np.asarray(maps_a.attr.astype(dtype), np.float32), np.asarray(maps_b.attr, np.float32)
        )
        expl = np.asarray(maps_a.expl)
        error = np.abs(expl - np.asarray(maps_b.expl, np.float32))
        assert error.max() <= n * half_unit * expl.max() + 1e-6
        np.testing.assert_array_equal(maps_a.obst, maps_b.obst)
        assert float(b.reward) == pytest.approx(float(a.reward), abs=64 * half_unit)


def test_brax_training_wrappers_run_the_env_without_brax_imported_by_it(dataset):
    """The env speaks brax's Env / State API (`sim.brax_api`) without importing brax: brax's
    own training wrappers (episode length, vmap, auto-reset) run it, and importing the env in
    a fresh process leaves brax unimported."""
    from brax.envs.wrappers import training as brax_training

    wrapped = brax_training.wrap(make_env(dataset), episode_length=2)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
    step = jax.jit(wrapped.step)
    for _ in range(3):
        state = step(state, jnp.full(3, LEFT, jnp.int32))
    assert state.obs["attr"].shape == (3, 10, 20, 20)
    assert np.asarray(state.info["steps"]).tolist() == [1.0, 1.0, 1.0]  # reset after 2 steps
    assert wrapped.unwrapped.action_size == 6

    code = "import sys, apex_jax.experiments.training; print('brax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
