"""Running observation normalisation and reward scaling (APEX trained with SB3's VecNormalize:
clip 10). Pure pytrees, so they live in the train state and checkpoint with it.

Observation statistics merge each batch with Chan et al.'s parallel mean/variance update. Rewards
are divided by the running standard deviation of the discounted return (not centred), the
return being accumulated per environment and reset at episode ends.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "normalize",
    "RewardScaler",
    "RunningStats",
    "scale_rewards",
    "scaler_init",
    "stats_init",
    "stats_update",
]


class RunningStats(NamedTuple):
    """Per-element mean and (population) variance of everything seen, for a pytree of arrays."""

    mean: Any
    var: Any
    count: jax.Array  # f32[]: samples merged (starts at a tiny epsilon, as SB3)


def stats_init(example: Any) -> RunningStats:
    """Empty statistics shaped like one sample `example` (a pytree of arrays, no batch axis)."""
    zeros = jax.tree.map(lambda x: jnp.zeros(jnp.shape(x), jnp.float32), example)
    ones = jax.tree.map(lambda x: jnp.ones(jnp.shape(x), jnp.float32), example)
    return RunningStats(zeros, ones, jnp.asarray(1e-4, jnp.float32))


def stats_update(stats: RunningStats, batch: Any, axes: int = 1) -> RunningStats:
    """Merge a batch whose leading `axes` axes are samples (e.g. 2 for [T, N, ...])."""
    first = jax.tree.leaves(batch)[0]
    n = jnp.asarray(first.shape[:axes], jnp.float32).prod()
    reduce = tuple(range(axes))
    batch_mean = jax.tree.map(lambda x: jnp.mean(x, axis=reduce), batch)
    batch_var = jax.tree.map(lambda x: jnp.var(x, axis=reduce), batch)
    total = stats.count + n

    def merge_mean(mean, b_mean):
        return mean + (b_mean - mean) * n / total

    def merge_var(mean, var, b_mean, b_var):
        delta = b_mean - mean
        return (var * stats.count + b_var * n + delta**2 * stats.count * n / total) / total

    return RunningStats(
        jax.tree.map(merge_mean, stats.mean, batch_mean),
        jax.tree.map(merge_var, stats.mean, stats.var, batch_mean, batch_var),
        total,
    )


def normalize(stats: RunningStats, x: Any, clip: float = 10.0, eps: float = 1e-8) -> Any:
    """(x - mean) / sqrt(var + eps), clipped to [-clip, clip]; x may carry leading batch axes."""
    return jax.tree.map(
        lambda v, m, s: jnp.clip((v - m) / jnp.sqrt(s + eps), -clip, clip), x, stats.mean, stats.var
    )


class RewardScaler(NamedTuple):
    """Discounted return per environment and the running statistics of it."""

    discounted: jax.Array  # f32[N]
    stats: RunningStats  # scalar statistics


def scaler_init(num_envs: int) -> RewardScaler:
    return RewardScaler(jnp.zeros(num_envs), stats_init(jnp.zeros(())))


def scale_rewards(
    scaler: RewardScaler,
    rewards: jax.Array,
    dones: jax.Array,
    gamma: float,
    clip: float = 10.0,
    eps: float = 1e-8,
) -> tuple[RewardScaler, jax.Array]:
    """One step of all envs: update the discounted return with `rewards` f32[N], merge it into
    the statistics, return rewards / sqrt(var + eps) clipped; the return restarts where done."""
    discounted = scaler.discounted * gamma + rewards
    stats = stats_update(scaler.stats, discounted)
    scaled = jnp.clip(rewards / jnp.sqrt(stats.var + eps), -clip, clip)
    return RewardScaler(discounted * (1.0 - dones), stats), scaled
