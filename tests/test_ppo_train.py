"""make_train end to end: PPO solves a tiny jittable corridor in a few seconds on the CPU; the
rollout's truncation bootstrap matches a per-env loop."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from apex_jax.ppo import nn
from apex_jax.ppo.ppo import PPOConfig, make_train, truncated_values

LENGTH, MAX_STEPS = 6, 20


class Corridor:
    """Start in cell 0 of a corridor; action 1 moves right, 0 left. Reaching the last cell
    terminates with +1; each step costs 0.01; episodes truncate after MAX_STEPS. Optimal return
    1 - 0.01 * (LENGTH - 1) = 0.95. Follows apex_jax.sim.env's auto-reset and info conventions."""

    action_size = 2

    def _obs(self, position, steps):
        return jnp.concatenate([jax.nn.one_hot(position, LENGTH), steps[None] / MAX_STEPS])

    def reset(self, key):
        zero = jnp.zeros(())
        start = jnp.zeros((), jnp.int32)
        obs = self._obs(start, zero)
        return State(
            pipeline_state=(start, zero),
            obs=obs,
            reward=zero,
            done=zero,
            metrics={},
            info={"truncation": zero, "final_obs": obs},
        )

    def step(self, state, action):
        position, steps = state.pipeline_state
        position = jnp.clip(position + 2 * action - 1, 0, LENGTH - 1)
        steps = steps + 1
        goal = position == LENGTH - 1
        truncated = ~goal & (steps >= MAX_STEPS)
        done = goal | truncated
        reward = jnp.where(goal, 1.0, 0.0) - 0.01
        final_obs = self._obs(position, steps)
        position = jnp.where(done, 0, position)
        steps = jnp.where(done, 0.0, steps)
        return State(
            pipeline_state=(position, steps),
            obs=self._obs(position, steps),
            reward=reward,
            done=done.astype(jnp.float32),
            metrics={},
            info={"truncation": truncated.astype(jnp.float32), "final_obs": final_obs},
        )


def init_mlp(key):
    k1, k2, k3 = jax.random.split(key, 3)
    return {
        "hidden": nn.dense_init(k1, LENGTH + 1, 32),
        "pi": nn.dense_init(k2, 32, 2, 0.01),
        "v": nn.dense_init(k3, 32, 1, 1.0),
    }


def apply_mlp(params, obs):
    hidden = nn.tanh(nn.dense(params["hidden"], obs))
    return nn.dense(params["pi"], hidden), nn.dense(params["v"], hidden)[..., 0]


def test_ppo_solves_the_corridor():
    config = PPOConfig(
        num_envs=16,
        num_steps=32,
        num_updates=30,
        num_epochs=4,
        num_minibatches=4,
        lr=3e-3,
        entropy_coef=0.01,
    )
    train = make_train(config, Corridor(), init_mlp, apply_mlp).train
    start = time.perf_counter()
    state, metrics = jax.jit(train)(jax.random.PRNGKey(0))
    jax.block_until_ready(metrics)
    returns = metrics["episode_return"]
    assert time.perf_counter() - start < 60  # "a few seconds" on a quiet CPU; loose for CI
    assert float(returns[0]) < 0.5  # a random walk rarely reaches the end quickly
    assert float(returns[-5:].mean()) > 0.9  # near the optimum 0.95
    assert int(state.update) == config.num_updates
    for value in metrics.values():
        assert bool(jnp.all(jnp.isfinite(value)))


@pytest.mark.parametrize("num_truncated", [0, 1, 3, 4, 5, 12])
def test_truncated_values_match_a_loop_over_envs(num_truncated):
    num_envs, capacity = 12, 4
    params = init_mlp(jax.random.PRNGKey(1))
    rng = np.random.default_rng(num_truncated)
    final_obs = rng.normal(size=(num_envs, LENGTH + 1)).astype(np.float32)
    truncated = np.zeros(num_envs, np.float32)
    truncated[rng.permutation(num_envs)[:num_truncated]] = 1.0
    values = jax.jit(truncated_values, static_argnums=(0, 4))(
        apply_mlp, params, jnp.asarray(final_obs), jnp.asarray(truncated), capacity
    )
    expected = np.zeros(num_envs, np.float32)
    for env in range(num_envs):
        if truncated[env]:
            expected[env] = float(apply_mlp(params, jnp.asarray(final_obs[env : env + 1]))[1][0])
    np.testing.assert_allclose(np.asarray(values), expected, rtol=1e-5, atol=1e-6)
