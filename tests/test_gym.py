"""Gymnasium adapters: check_env on the single env, the vector env's shapes, SAME_STEP infos
(compared with gymnasium's own SyncVectorEnv), final_obs on truncation, action validation,
seeding, registration and rendering. One small dataset, a 16 x 16 camera and max_steps=2
throughout, so that every env below shares the same four compiled functions."""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import sys
import warnings

import gymnasium
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from tiny import small_dataset

from apex_jax.core.geometry import Camera
from apex_jax.sim import gym as apex_gym
from apex_jax.sim import offline, picture
from apex_jax.sim.env import AerialObjectNav, EnvConfig
from apex_jax.sim.gym import ENV_ID, ApexEnv, ApexVectorEnv, make_env, make_vector_env
from apex_jax.sim.motion import ACTION_SETS
from apex_jax.sim.tasks import load_dataset

CAMERA = Camera(width=16, height=16, fov_deg=90.0, max_depth=100.0)
CONFIG = EnvConfig(camera=CAMERA, max_steps=2)
KWARGS = {"camera": CAMERA, "max_steps": 2, "allow_empty_attraction": True}
FORWARD, LEFT = 0, 1
N = 3
# the tiny scenes and maps are square: four 256-pixel panels and three 4-pixel gaps
PICTURE_SHAPE = (256, 4 * 256 + 3 * 4, 3)
MARKER = np.array([220, 20, 60], np.uint8)  # the UAV's red


@pytest.fixture(scope="module")
def dataset():
    return small_dataset()


@pytest.fixture(scope="module")
def raw(dataset):
    return AerialObjectNav(dataset, "train", CONFIG, allow_empty_attraction=True)


@pytest.fixture(scope="module")
def single(raw):
    return ApexEnv(raw)


@pytest.fixture(scope="module")
def vec(raw):
    return ApexVectorEnv(raw, N)


def structure(tree):
    """Keys, dtypes and shapes of an info tree (object arrays: per entry), and its masks."""
    if isinstance(tree, dict):
        return {k: (v.tolist() if k.startswith("_") else structure(v)) for k, v in tree.items()}
    if isinstance(tree, np.ndarray) and tree.dtype == object:
        return [None if x is None else structure(x) for x in tree]
    return (np.asarray(tree).dtype.str, np.shape(tree))


@contextlib.contextmanager
def gymnasium_warnings_as_errors():
    """Gymnasium's checker warnings raise, except the ones these envs earn by design."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*infinity.*")  # the expl/state bounds
        warnings.filterwarnings("ignore", message=".*not having a spec.*")  # a bare env has none
        warnings.filterwarnings("ignore", message=".*different from the unwrapped.*")
        yield


def test_check_env_passes_on_the_single_env_and_through_gymnasium_make(single, dataset):
    with gymnasium_warnings_as_errors():
        check_env(single)
        env = gymnasium.make(ENV_ID, dataset=dataset, **KWARGS)
        assert isinstance(env.unwrapped, ApexEnv)
        check_env(env.unwrapped)
        check_env(env)  # through gymnasium's PassiveEnvChecker and OrderEnforcing wrappers
        env.close()


def test_check_env_passes_with_rgb_array_rendering(raw, dataset):
    """check_env's render checks: the declared modes and fps, and the picture's type; through
    gymnasium.make it also builds the env in every declared mode (rgb_array only, headless)."""
    with gymnasium_warnings_as_errors():
        check_env(ApexEnv(raw, render_mode="rgb_array"))
        env = gymnasium.make(ENV_ID, dataset=dataset, render_mode="rgb_array", **KWARGS)
        assert env.render_mode == "rgb_array" and env.metadata["render_fps"] > 0
        check_env(env.unwrapped)
        env.reset(seed=0)
        frame = env.render()
        assert isinstance(frame, np.ndarray) and frame.shape == PICTURE_SHAPE
        env.close()


def marker_centre(frame: np.ndarray) -> np.ndarray:
    """(row, col) centroid of the UAV marker's pixels on the scene panel (the first 256 columns)."""
    rows, cols = np.nonzero((frame[:, :256] == MARKER).all(axis=2))
    assert rows.size > 20, "no UAV marker on the scene panel"
    return np.array([rows.mean(), cols.mean()])


def test_rgb_array_picture_follows_the_uav_to_where_the_episode_ends(raw):
    env = ApexEnv(raw, render_mode="rgb_array")
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.render()
    env.reset(seed=0, options={"task": 1})
    start = env.render()
    assert start.dtype == np.uint8 and start.shape == PICTURE_SHAPE and start.flags.writeable
    obs, *_ = env.step(LEFT)
    turned = env.render()
    assert (turned != start).any()  # the marker turned and the maps took a new frame
    # a turn moves only the centroid of the (asymmetric) triangle, by under a pixel and a half
    np.testing.assert_allclose(marker_centre(turned), marker_centre(start), atol=1.5)
    _, _, terminated, truncated, _ = env.step(FORWARD)  # max_steps=2: the episode ends here
    assert terminated or truncated
    # the picture is of the finished episode: the UAV one forward move further along its heading
    # (north up: +y is -row), not at the next episode's start
    cos, sin = obs["state"][3:5]
    forward = ACTION_SETS["apex"][1][FORWARD][0] * 256 / (raw.scene_grid.extent[0])
    np.testing.assert_allclose(
        marker_centre(env.render()) - marker_centre(turned), forward * np.array([-sin, cos]), atol=1
    )
    env.close()


def test_vector_env_renders_one_picture_per_sub_env(raw, single):
    vec = ApexVectorEnv(raw, N, render_mode="rgb_array")
    assert vec.metadata["render_modes"][0] == "rgb_array" and vec.metadata["render_fps"] > 0
    with pytest.raises(gymnasium.error.ResetNeeded):
        vec.render()
    vec.reset(seed=[5, None, 9])
    frames = vec.render()
    assert isinstance(frames, tuple) and len(frames) == N
    assert all(f.dtype == np.uint8 and f.shape == PICTURE_SHAPE for f in frames)
    alone = ApexEnv(raw, render_mode="rgb_array")
    alone.reset(seed=9)  # the same state as sub-env 2 (see the seeding test)
    np.testing.assert_array_equal(frames[2], alone.render())
    vec.step(np.full(N, FORWARD))
    assert all((after != before).any() for after, before in zip(vec.render(), frames, strict=True))
    assert single.render() is None  # render_mode None
    vec.close()


def test_render_modes_are_checked_and_human_needs_a_display(raw, monkeypatch):
    for bad in ("ansi", "rgb_array_list", "RGB"):
        with pytest.raises(ValueError, match="render_mode must be one of"):
            ApexEnv(raw, render_mode=bad)
        with pytest.raises(ValueError, match="render_mode must be one of"):
            ApexVectorEnv(raw, N, render_mode=bad)
    monkeypatch.setattr(apex_gym, "display_available", lambda: False)
    with pytest.raises(ValueError, match="needs a display"):
        ApexEnv(raw, render_mode="human")
    with pytest.raises(ValueError, match="needs a display"):
        ApexVectorEnv(raw, N, render_mode="human")
    assert ApexEnv(raw, render_mode="rgb_array").metadata["render_modes"] == ["rgb_array"]
    monkeypatch.setattr(apex_gym, "display_available", lambda: True)
    assert ApexEnv(raw).metadata["render_modes"] == ["rgb_array", "human"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the Linux display rule")
def test_display_available_reads_the_display_variables(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert not picture.display_available()
    monkeypatch.setenv("WAYLAND_DISPLAY", "wayland-0")
    assert picture.display_available()


def test_human_mode_shows_every_reset_and_step(raw, monkeypatch):
    monkeypatch.setattr(apex_gym, "display_available", lambda: True)
    shown = []
    monkeypatch.setattr(picture.Window, "show", lambda self, frame: shown.append(frame))
    for env, action in (
        (ApexEnv(raw, "human"), LEFT),
        (ApexVectorEnv(raw, N, "human"), [LEFT] * N),
    ):
        env.reset(seed=0)
        env.step(action)
        assert env.render() is None and len(shown) == 2
        assert all(f.dtype == np.uint8 and f.shape == PICTURE_SHAPE for f in shown)
        env.close()
        shown.clear()


@pytest.mark.filterwarnings("ignore:.*non-interactive.*:UserWarning")  # Agg shows no window
def test_window_draws_every_picture_into_one_figure():
    import matplotlib

    matplotlib.use("Agg")  # headless: the window is a figure that is never put on a screen
    import matplotlib.pyplot as plt

    before = set(plt.get_fignums())
    window = picture.Window(fps=1000)
    frame = np.zeros(PICTURE_SHAPE, np.uint8)
    window.show(frame)
    window.show(frame + 1)  # the second picture reuses the figure
    assert len(set(plt.get_fignums()) - before) == 1
    window.close()
    assert set(plt.get_fignums()) == before


def test_single_env_keeps_the_pre_reset_observation_and_needs_reset(single):
    obs, info = single.reset(seed=0, options={"task": 1})
    assert info == {"task": 1} and obs in single.observation_space
    obs, reward, terminated, truncated, info = single.step(LEFT)
    assert (terminated, truncated) == (False, False) and obs["state"][5] == pytest.approx(0.01)
    obs, reward, terminated, truncated, info = single.step(np.int64(LEFT))
    assert (terminated, truncated) == (False, True) and isinstance(reward, float)
    assert obs["state"][5] == pytest.approx(0.02)  # the finished episode, not the next one
    assert obs in single.observation_space and info["task"] == 1 and not info["success"]
    assert set(info["metrics"]) >= {"distance_to_target", "path_length"}
    with pytest.raises(gymnasium.error.ResetNeeded):
        single.step(LEFT)
    single.reset()
    for bad in (6, -1, 0.5, np.array([0, 1])):
        with pytest.raises(ValueError, match="action"):
            single.step(bad)
    with pytest.raises(ValueError, match="task"):
        single.reset(options={"task": 99})


def test_vector_reset_and_step_shapes_dtypes_and_spaces(vec):
    assert vec.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert vec.single_action_space == gymnasium.spaces.Discrete(6)
    assert vec.action_space == gymnasium.spaces.MultiDiscrete([6] * N)
    obs, infos = vec.reset(seed=0)
    assert obs in vec.observation_space and infos["_task"].all()
    assert {k: v.shape for k, v in obs.items()} == {
        "attr": (N, 10, 20, 20),
        "expl": (N, 10, 20, 20),
        "obst": (N, 4, 8, 8),
        "state": (N, 6),
    }
    assert all(v.dtype == np.float32 and v.flags.writeable for v in obs.values())
    obs, rewards, terms, truncs, infos = vec.step(np.full(N, LEFT))
    assert obs in vec.observation_space and "final_obs" not in infos
    assert rewards.dtype == np.float64 and rewards.shape == (N,)
    assert terms.dtype == truncs.dtype == np.bool_ and not (terms | truncs).any()
    assert infos["success"].dtype == np.bool_ and infos["task"].dtype == np.int64
    assert infos["metrics"]["path_length"].dtype == np.float64 and infos["_metrics"].all()


def test_truncation_fills_final_obs_and_infos_like_sync_vector_env(vec, single, raw):
    sync = SyncVectorEnv([lambda: ApexEnv(raw)] * N, autoreset_mode=AutoresetMode.SAME_STEP)
    seen = []
    for env in (vec, sync):
        env.reset(seed=1)
        env.step(np.full(N, LEFT))
        mask = np.array([True, False, False])  # restart env 0: the others end on the next step
        env.reset(seed=2, options={"reset_mask": mask})
        obs, _, terms, truncs, infos = env.step(np.full(N, LEFT))
        assert terms.tolist() == [False] * N and truncs.tolist() == [False, True, True]
        assert infos["final_obs"][0] is None and infos["_final_obs"].tolist() == truncs.tolist()
        for i in (1, 2):
            assert infos["final_obs"][i] in vec.single_observation_space
            assert infos["final_obs"][i]["state"][5] == pytest.approx(0.02)  # pre-reset
        np.testing.assert_allclose(obs["state"][:, 5], [0.01, 0.0, 0.0])  # new episodes
        assert infos["_final_info"].tolist() == truncs.tolist()
        assert infos["final_info"]["_success"].tolist() == truncs.tolist()
        assert infos["_success"].tolist() == [True, False, False] and infos["_task"].all()
        seen.append(structure(infos))
    assert seen[0] == seen[1]
    sync.close()


def test_bad_actions_raise_value_error(vec):
    vec.reset(seed=0)
    for bad in ([0, 6, 0], [-1, 0, 0], np.array([0.5, 0, 0]), [0, 0], 1):
        with pytest.raises(ValueError, match="action"):
            vec.step(bad)
    with pytest.raises(ValueError, match="task"):
        vec.reset(options={"tasks": [0, 1, 99]})


def test_seeded_reset_is_reproducible_and_matches_the_raw_env(vec, single):
    first, _ = vec.reset(seed=7)
    # the states of jax.vmap(env.reset)(split(PRNGKey(7), N)): reset passes split(key)[1] on,
    # and the episode splits it into the step key and the episode key
    keys = [
        jax.random.split(jax.random.split(key)[1])[0]
        for key in jax.random.split(jax.random.PRNGKey(7), N)
    ]
    np.testing.assert_array_equal(np.asarray(vec.state.pipeline_state.key), np.stack(keys))
    step_1 = vec.step(np.array([0, LEFT, 4]))
    second, _ = vec.reset(seed=7)
    step_2 = vec.step(np.array([0, LEFT, 4]))
    listed, _ = vec.reset(seed=[5, None, 9])  # a list of seeds: PRNGKey(seed) per environment
    alone, _ = single.reset(seed=9)
    for key in first:
        np.testing.assert_array_equal(first[key], second[key])
        np.testing.assert_array_equal(step_1[0][key], step_2[0][key])
        np.testing.assert_array_equal(listed[key][2], alone[key])
    np.testing.assert_array_equal(step_1[1], step_2[1])


def test_registration_and_factories(dataset, tiny_dir, tmp_path):
    assert ENV_ID in gymnasium.registry
    assert gymnasium.spec(ENV_ID).vector_entry_point == "apex_jax.sim.gym:make_vector_env"
    env = gymnasium.make(ENV_ID, dataset=dataset, **KWARGS)
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space
    envs = gymnasium.make_vec(ENV_ID, num_envs=N, dataset=dataset, **KWARGS)
    assert isinstance(envs.unwrapped, ApexVectorEnv)
    assert envs.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    obs, _ = envs.reset(seed=0)
    assert obs in envs.observation_space
    with pytest.raises(FileNotFoundError, match="offline"):
        make_env(dataset_dir=tiny_dir, camera=CAMERA)
    shutil.copytree(tiny_dir, tmp_path / "data")
    attr = np.full((load_dataset(tiny_dir).train_tasks.num_tasks, 40, 40, 10), 0.5, np.float32)
    offline.save_offline_maps(tmp_path / "data", "train", attr, offline.CoverageConfig())
    loaded = make_vector_env(N, dataset_dir=tmp_path / "data", config=CONFIG)
    np.testing.assert_array_equal(np.asarray(loaded.env.arrays.offline_attr), attr)
    with pytest.raises(TypeError, match="max_step"):
        make_env(dataset=dataset, max_step=3)
    with pytest.raises(ValueError, match="render_mode"):
        make_env(dataset=dataset, render_mode="ansi", allow_empty_attraction=True)


def test_importing_the_package_registers_the_id():
    """`import apex_jax` is enough for `gymnasium.make("ApexAerialNav-v0", ...)`; the adapters
    load on the first make, not on the import."""
    code = (
        "import sys, apex_jax, gymnasium; spec = gymnasium.spec('ApexAerialNav-v0'); "
        "assert spec.entry_point == 'apex_jax.sim.gym:make_env'; "
        "assert 'apex_jax.sim.gym' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
