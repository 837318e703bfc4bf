"""Running observation statistics and reward scaling against NumPy computed from scratch."""

from __future__ import annotations

import numpy as np

from apex_jax.ppo import normalize


def test_running_stats_match_numpy_over_streamed_batches():
    rng = np.random.default_rng(0)
    batches = [
        {
            "a": rng.normal(3.0, 2.0, (n, 4)).astype(np.float32),
            "b": rng.uniform(-1, 5, (n, 2, 3)).astype(np.float32),
        }
        for n in (5, 17, 1, 40)
    ]
    stats = normalize.stats_init({"a": np.zeros(4), "b": np.zeros((2, 3))})
    for batch in batches:
        stats = normalize.stats_update(stats, batch)
    for name in ("a", "b"):
        every = np.concatenate([b[name] for b in batches])
        np.testing.assert_allclose(stats.mean[name], every.mean(0), rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(stats.var[name], every.var(0), rtol=1e-3, atol=1e-4)
    assert float(stats.count) == np.float32(63 + 1e-4)


def test_two_sample_axes_and_clipped_normalisation():
    rng = np.random.default_rng(1)
    batch = rng.normal(-2.0, 0.5, (6, 8, 3)).astype(np.float32)  # [T, N, features]
    stats = normalize.stats_update(normalize.stats_init(np.zeros(3)), batch, axes=2)
    flat = batch.reshape(-1, 3)
    np.testing.assert_allclose(stats.mean, flat.mean(0), rtol=1e-4, atol=1e-4)
    z = np.asarray(normalize.normalize(stats, np.asarray([[-2.0] * 3, [1e6] * 3]), clip=5.0))
    assert np.all(np.abs(z[0]) < 0.5) and np.all(z[1] == 5.0)


def test_reward_scaling_divides_by_the_std_of_the_discounted_return():
    rng = np.random.default_rng(2)
    gamma, steps, envs = 0.9, 30, 3
    rewards = rng.normal(0, 4, (steps, envs)).astype(np.float32)
    dones = (rng.random((steps, envs)) < 0.2).astype(np.float32)
    scaler = normalize.scaler_init(envs)
    seen, ret = [], np.zeros(envs)
    for t in range(steps):
        scaler, scaled = normalize.scale_rewards(scaler, rewards[t], dones[t], gamma)
        ret = ret * gamma + rewards[t]
        seen.extend(ret.tolist())
        var = np.var(seen) * len(seen) / (len(seen) + 1e-4)  # the epsilon prior sample
        np.testing.assert_allclose(
            scaled, np.clip(rewards[t] / np.sqrt(var + 1e-8), -10, 10), rtol=2e-3, atol=1e-4
        )
        ret = ret * (1 - dones[t])
