"""make_train end to end: PPO solves a tiny jittable corridor in a few seconds on the CPU."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
from brax.envs.base import State

from apex_jax.ppo import nn
from apex_jax.ppo.ppo import PPOConfig, make_train

LENGTH, MAX_STEPS = 6, 20


class Corridor:
    """Start in cell 0 of a corridor; action 1 moves right, 0 left. Reaching the last cell
    terminates with +1; each step costs 0.01; episodes truncate after MAX_STEPS. Optimal return
    1 - 0.01 * (LENGTH - 1) = 0.95. Follows apex_jax.env's auto-reset and info conventions."""

    action_size = 2

    def _obs(self, position, steps):
        return jnp.concatenate([jax.nn.one_hot(position, LENGTH), steps[None] / MAX_STEPS])

    def reset(self, key):
        zero = jnp.zeros(())
        start = jnp.zeros((), jnp.int32)
        obs = self._obs(start, zero)
        return State(pipeline_state=(start, zero), obs=obs, reward=zero, done=zero, metrics={},
                     info={"truncation": zero, "final_obs": obs})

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
        return State(pipeline_state=(position, steps), obs=self._obs(position, steps),
                     reward=reward, done=done.astype(jnp.float32), metrics={},
                     info={"truncation": truncated.astype(jnp.float32), "final_obs": final_obs})


def init_mlp(key):
    k1, k2, k3 = jax.random.split(key, 3)
    return {"hidden": nn.dense_init(k1, LENGTH + 1, 32), "pi": nn.dense_init(k2, 32, 2, 0.01),
            "v": nn.dense_init(k3, 32, 1, 1.0)}


def apply_mlp(params, obs):
    hidden = nn.tanh(nn.dense(params["hidden"], obs))
    return nn.dense(params["pi"], hidden), nn.dense(params["v"], hidden)[..., 0]


def test_ppo_solves_the_corridor():
    config = PPOConfig(num_envs=16, num_steps=32, num_updates=30, num_epochs=4,
                       num_minibatches=4, lr=3e-3, entropy_coef=0.01)
    _, _, train = make_train(config, Corridor(), init_mlp, apply_mlp)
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
