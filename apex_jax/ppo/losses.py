"""PPO math of the pure-JAX learner: categorical helpers, GAE and the clipped PPO loss.

Everything is a pure, jittable function of arrays (no optax / flax / distrax).

Categorical helpers take logits f32[..., A] (unnormalised; log_softmax keeps them stable).

`gae` follows the environment's done-handling (`apex_jax.sim.env`): `done = terminated | truncated`,
the environment auto-resets inside `step`, and `info["final_obs"]` holds the finished episode's
last observation. The learner therefore passes `next_values[t]` = V(final_obs) where the episode
ended at step t and V(s_{t+1}) otherwise; termination cuts the bootstrap, truncation bootstraps
through V(final_obs), and the GAE trace never crosses an episode boundary.

`ppo_loss` is the clipped surrogate of Schulman et al. 2017 with Stable-Baselines3's defaults
(clip 0.2, value coefficient 0.5, entropy coefficient 0.0, no value clipping, per-minibatch
advantage normalisation):

    loss = policy_loss + value_coef * value_loss - entropy_coef * entropy
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["entropy", "gae", "log_prob", "normalize", "ppo_loss", "sample"]

# --------------------------------------------------------------------------------------------
# Categorical distribution over the last axis of logits.


def sample(key: jax.Array, logits: jax.Array) -> jax.Array:
    """Draw actions i32[...] from Categorical(softmax(logits f32[..., A]))."""
    return jax.random.categorical(key, logits, axis=-1).astype(jnp.int32)


def log_prob(logits: jax.Array, actions: jax.Array) -> jax.Array:
    """log pi(actions) f32[...] for logits f32[..., A] and integer actions [...]."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    actions = jnp.asarray(actions, jnp.int32)
    return jnp.take_along_axis(logp, actions[..., None], axis=-1)[..., 0]


def entropy(logits: jax.Array) -> jax.Array:
    """Entropy -sum_a p_a log p_a f32[...] of Categorical(softmax(logits f32[..., A]))."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.sum(jnp.exp(logp) * logp, axis=-1)


# --------------------------------------------------------------------------------------------
# Generalised advantage estimation (Schulman et al. 2016).


def gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    gamma: float = 0.99,
    lam: float = 0.95,
) -> tuple[jax.Array, jax.Array]:
    """Advantages and returns f32[T, N] of a time-major rollout.

    rewards[t]     r_t, reward of step t;
    values[t]      V(s_t), value of the observation the action of step t was taken in;
    next_values[t] V of the state step t reached before any auto-reset: V(final_obs) when the
                   episode was truncated at step t, else V(s_{t+1}) (unused on termination);
    terminated[t], truncated[t]  episode end flags of step t (bool or 0/1).

        delta_t = r_t + gamma * (1 - terminated_t) * next_values[t] - values[t]
        A_t     = delta_t + gamma * lam * (1 - done_t) * A_{t+1},  done_t = term_t | trunc_t
        A_T     = 0 (the rollout's last step bootstraps only through next_values[T-1])

    Returns (advantages, returns = advantages + values), computed with a reverse `lax.scan`.
    """
    rewards = jnp.asarray(rewards, jnp.float32)
    values = jnp.asarray(values, jnp.float32)
    next_values = jnp.asarray(next_values, jnp.float32)
    term = jnp.asarray(terminated).astype(jnp.float32)
    done = jnp.logical_or(jnp.asarray(terminated, bool), jnp.asarray(truncated, bool))
    done = done.astype(jnp.float32)
    deltas = rewards + gamma * (1.0 - term) * next_values - values

    def step(next_adv, x):
        delta, d = x
        adv = delta + gamma * lam * (1.0 - d) * next_adv
        return adv, adv

    _, advantages = jax.lax.scan(step, jnp.zeros_like(deltas[0]), (deltas, done), reverse=True)
    return advantages, advantages + values


# --------------------------------------------------------------------------------------------
# Clipped PPO objective.


def normalize(x: jax.Array, eps: float = 1e-8) -> jax.Array:
    """(x - mean) / (std + eps) over all elements (population std, ddof 0)."""
    return (x - jnp.mean(x)) / (jnp.std(x) + eps)


def ppo_loss(
    logits: jax.Array,
    values: jax.Array,
    actions: jax.Array,
    old_log_probs: jax.Array,
    old_values: jax.Array,
    advantages: jax.Array,
    returns: jax.Array,
    clip: float = 0.2,
    value_coef: float = 0.5,
    entropy_coef: float = 0.0,
    normalize_advantages: bool = True,
    clip_value: bool = False,
) -> tuple[jax.Array, dict]:
    """PPO loss of a minibatch (scalar, to minimise) and its metrics.

    logits f32[B, A] and values f32[B]: the current policy's outputs on the minibatch;
    actions [B], old_log_probs f32[B], old_values f32[B]: from the rollout;
    advantages, returns f32[B]: from `gae`.

        ratio        = exp(log pi(a) - old_log_prob)
        policy_loss  = -mean(min(ratio * A, clip(ratio, 1 - clip, 1 + clip) * A))
        value_loss   = mean((returns - values)^2)                 (SB3: F.mse_loss, no 1/2)
                       with clip_value: mean(max((R - V)^2, (R - V_clip)^2)),
                       V_clip = old_values + clip(values - old_values, -clip, clip)
                       (PPO2 / CleanRL pessimistic form, same clip range)
        loss         = policy_loss + value_coef * value_loss - entropy_coef * mean(entropy)

    A is normalised per minibatch ((A - mean) / (std + 1e-8), population std) when
    normalize_advantages. Metrics (f32 scalars, not differentiated): policy_loss, value_loss,
    entropy, approx_kl = mean((ratio - 1) - log ratio) (Schulman's k3 estimator, as SB3),
    clip_fraction = mean(|ratio - 1| > clip).
    """
    advantages = jnp.asarray(advantages, jnp.float32)
    if normalize_advantages:
        advantages = normalize(advantages)
    new_log_probs = log_prob(logits, actions)
    log_ratio = new_log_probs - old_log_probs
    ratio = jnp.exp(log_ratio)
    surrogate = ratio * advantages
    clipped = jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * advantages
    policy_loss = -jnp.mean(jnp.minimum(surrogate, clipped))

    if clip_value:
        v_clipped = old_values + jnp.clip(values - old_values, -clip, clip)
        value_loss = jnp.mean(jnp.maximum((returns - values) ** 2, (returns - v_clipped) ** 2))
    else:
        value_loss = jnp.mean((returns - values) ** 2)

    ent = jnp.mean(entropy(logits))
    loss = policy_loss + value_coef * value_loss - entropy_coef * ent
    metrics = {
        "policy_loss": policy_loss,
        "value_loss": value_loss,
        "entropy": ent,
        "approx_kl": jax.lax.stop_gradient(jnp.mean((ratio - 1.0) - log_ratio)),
        "clip_fraction": jax.lax.stop_gradient(
            jnp.mean((jnp.abs(ratio - 1.0) > clip).astype(jnp.float32))
        ),
    }
    return loss, metrics
