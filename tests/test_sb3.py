"""The Stable-Baselines3 adapter `sim.sb3.sb3_vec_env` (skipped where SB3 is not installed): the
same observations, rewards, dones and end-of-episode infos as SB3's own `make_vec_env` over the
single env, SB3's seeding, rendering, and a short PPO run on it."""

from __future__ import annotations

import numpy as np
import pytest
from tiny import small_dataset

from apex_jax.core.geometry import Camera
from apex_jax.sim.gym import ENV_ID, make_vector_env

pytest.importorskip("stable_baselines3")
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

from apex_jax.sim.sb3 import sb3_vec_env  # noqa: E402

CAMERA = Camera(width=16, height=16, fov_deg=90.0, max_depth=100.0)
KWARGS = {"camera": CAMERA, "max_steps": 2, "allow_empty_attraction": True}
LEFT = 1
N = 3


@pytest.fixture(scope="module")
def dataset():
    return small_dataset()


def test_adapter_matches_make_vec_env_step_for_step(dataset):
    """Seeded alike (sub-env i from seed + i), both run the same two-step episodes; only the
    next episodes differ (each draws its own random task)."""
    ours = sb3_vec_env(make_vector_env(N, dataset=dataset, **KWARGS))
    theirs = make_vec_env(ENV_ID, n_envs=N, env_kwargs={"dataset": dataset, **KWARGS})
    assert ours.observation_space == theirs.observation_space
    assert ours.action_space == theirs.action_space
    assert ours.get_attr("render_mode") == [None] * N
    for venv in (ours, theirs):
        venv.seed(3)
    first = [ours.reset(), theirs.reset()]
    for key in first[0]:
        np.testing.assert_array_equal(first[0][key], first[1][key])
    for step in (1, 2):
        (obs_a, rew_a, done_a, info_a), (obs_b, rew_b, done_b, info_b) = (
            venv.step(np.full(N, LEFT)) for venv in (ours, theirs)
        )
        np.testing.assert_allclose(rew_a, rew_b, rtol=1e-6)
        assert rew_a.dtype == rew_b.dtype and done_a.dtype == done_b.dtype
        assert done_a.tolist() == done_b.tolist() == [step == 2] * N
        for a, b in zip(info_a, info_b, strict=True):
            for key in ("success", "collision", "out_of_bounds", "task", "TimeLimit.truncated"):
                assert a[key] == b[key], key
            if step == 2:
                assert a["is_success"] == b["success"]
                assert a["episode"]["l"] == b["episode"]["l"] == 2
                assert a["episode"]["r"] == pytest.approx(b["episode"]["r"], abs=1e-5)
                for key, value in a["terminal_observation"].items():
                    np.testing.assert_array_equal(value, b["terminal_observation"][key])
        if step == 1:
            for key in obs_a:
                np.testing.assert_array_equal(obs_a[key], obs_b[key])
    ours.close()
    theirs.close()


def test_adapter_renders_and_refuses_per_env_options(dataset):
    venv = sb3_vec_env(make_vector_env(N, dataset=dataset, render_mode="rgb_array", **KWARGS))
    venv.reset()
    frames = venv.get_images()
    assert len(frames) == N and all(f.dtype == np.uint8 and f.ndim == 3 for f in frames)
    venv.set_options({"task": 0})
    with pytest.raises(ValueError, match="per-env reset options"):
        venv.reset()
    with pytest.raises(NotImplementedError, match=r"\.envs"):
        venv.env_method("render")
    venv.close()


def test_ppo_trains_on_the_adapter_and_logs_success(dataset):
    venv = sb3_vec_env(make_vector_env(N, dataset=dataset, **KWARGS))
    model = PPO("MultiInputPolicy", venv, n_steps=4, batch_size=6, n_epochs=1, seed=0)
    model.learn(total_timesteps=2 * 4 * N)
    assert model.num_timesteps == 2 * 4 * N
    assert len(model.ep_info_buffer) == 4 * N  # two-step episodes: 24 steps end 12 episodes
    assert len(model.ep_success_buffer) == 4 * N
    venv.close()
