"""Checkpoints: save -> resume equals an uninterrupted run bit for bit; bad files fail clearly."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from test_ppo_train import Corridor, apply_mlp, init_mlp

from apex_jax.ppo import checkpoint
from apex_jax.ppo.ppo import PPOConfig, make_train

CONFIG = PPOConfig(num_envs=4, num_steps=8, num_updates=4, num_epochs=2, num_minibatches=2)


@pytest.fixture(scope="module")
def runner():
    init, update_many, _ = make_train(CONFIG, Corridor(), init_mlp, apply_mlp)
    return jax.jit(init), jax.jit(update_many, static_argnums=1)


def test_resume_is_bit_exact(runner, tmp_path):
    init, update_many = runner
    straight, _ = update_many(init(jax.random.PRNGKey(7)), 4)
    half, _ = update_many(init(jax.random.PRNGKey(7)), 2)
    path = checkpoint.save(tmp_path / "ckpt.npz", half, {"stage": 1, "update": 2})
    resumed, meta = checkpoint.load(path, init(jax.random.PRNGKey(0)))
    assert meta == {"stage": 1, "update": 2}
    resumed, _ = update_many(resumed, 2)
    for a, b in zip(jax.tree.leaves(straight), jax.tree.leaves(resumed), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not list(tmp_path.glob("*.tmp"))  # the atomic write left no temporary file


def test_bad_checkpoints_give_clear_errors(runner, tmp_path):
    init, _ = runner
    like = init(jax.random.PRNGKey(0))
    with pytest.raises(FileNotFoundError):
        checkpoint.load(tmp_path / "missing.npz", like)
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt"):
        checkpoint.load(corrupt, like)
    other = checkpoint.save(tmp_path / "other.npz", {"w": np.zeros(3)})
    with pytest.raises(ValueError, match="structure"):
        checkpoint.load(other, like)
    shaped = checkpoint.save(tmp_path / "shaped.npz", {"w": np.zeros(3)})
    with pytest.raises(ValueError, match="leaf 0"):
        checkpoint.load(shaped, {"w": np.zeros(4)})


def test_stage_two_keeps_observation_statistics_and_resets_reward_scaling(runner):
    from apex_jax.experiments.curriculum import begin_stage_two

    init, update_many = runner
    trained, _ = update_many(init(jax.random.PRNGKey(3)), 2)
    second = begin_stage_two(trained)
    for a, b in zip(
        jax.tree.leaves(trained.obs_stats), jax.tree.leaves(second.obs_stats), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(trained.reward_scaler.stats.count) > 1.0
    assert float(second.reward_scaler.stats.count) < 1e-3
    assert np.all(np.asarray(second.reward_scaler.discounted) == 0.0)
