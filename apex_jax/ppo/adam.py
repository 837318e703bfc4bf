"""Adam (Kingma & Ba 2015, Algorithm 1) and global-norm gradient clipping over pytrees.

All functions are pure and jittable; parameters, gradients and moments are pytrees of the
same structure.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "adam_init",
    "adam_update",
    "AdamState",
    "clip_by_global_norm",
    "global_norm",
    "linear_schedule",
    "PyTree",
]

PyTree = Any


class AdamState(NamedTuple):
    """Adam optimiser state.

    step: i32[] number of updates applied so far (t - 1 for the next update).
    mu:   pytree like params, first-moment estimate m.
    nu:   pytree like params, second-moment estimate v.
    """

    step: jax.Array
    mu: PyTree
    nu: PyTree


def adam_init(params: PyTree) -> AdamState:
    """Zero moments, step 0."""
    return AdamState(
        step=jnp.zeros((), jnp.int32),
        mu=jax.tree_util.tree_map(jnp.zeros_like, params),
        nu=jax.tree_util.tree_map(jnp.zeros_like, params),
    )


def global_norm(tree: PyTree) -> jax.Array:
    """sqrt of the sum of squares of every leaf: f32[]."""
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in leaves))


def clip_by_global_norm(grads: PyTree, max_norm: float) -> tuple[PyTree, jax.Array]:
    """Rescale grads so their global norm is at most max_norm.

    Returns (clipped, norm) with norm the global norm *before* clipping. Below or at the
    threshold the gradients are returned unchanged; above it every leaf is multiplied by
    max_norm / norm (as optax.clip_by_global_norm / torch.nn.utils.clip_grad_norm_).
    """
    norm = global_norm(grads)
    factor = jnp.where(norm <= max_norm, 1.0, max_norm / jnp.maximum(norm, 1e-30))
    clipped = jax.tree_util.tree_map(lambda g: (g * factor).astype(g.dtype), grads)
    return clipped, norm


def adam_update(
    grads: PyTree,
    state: AdamState,
    params: PyTree,
    lr: float | jax.Array | Callable[[jax.Array], jax.Array],
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
) -> tuple[PyTree, AdamState]:
    """One Adam step with bias correction exactly as Kingma & Ba:

        t = step + 1
        m = b1 m + (1 - b1) g,        v = b2 v + (1 - b2) g^2
        m_hat = m / (1 - b1^t),       v_hat = v / (1 - b2^t)
        p = p - lr * m_hat / (sqrt(v_hat) + eps)

    lr: a scalar, or a function of the update index (state.step, i32[]) such as
    `linear_schedule(...)`. Returns (new_params, new_state).
    """
    if callable(lr):
        lr = lr(state.step)
    t = (state.step + 1).astype(jnp.float32)
    mu = jax.tree_util.tree_map(lambda m, g: b1 * m + (1.0 - b1) * g, state.mu, grads)
    nu = jax.tree_util.tree_map(lambda v, g: b2 * v + (1.0 - b2) * jnp.square(g), state.nu, grads)
    c1 = 1.0 - b1**t
    c2 = 1.0 - b2**t

    def step(p, m, v):
        return (p - lr * (m / c1) / (jnp.sqrt(v / c2) + eps)).astype(p.dtype)

    new_params = jax.tree_util.tree_map(step, params, mu, nu)
    return new_params, AdamState(step=state.step + 1, mu=mu, nu=nu)


def linear_schedule(lr: float, total_updates: int) -> Callable[[jax.Array], jax.Array]:
    """Learning rate decaying linearly from lr at update 0 to 0 at update total_updates.

    Returns f(i) = lr * max(1 - i / total_updates, 0) for an update index i (int or i32[]).
    """
    if total_updates <= 0:
        raise ValueError(f"total_updates must be positive, got {total_updates}")

    def schedule(i):
        frac = 1.0 - jnp.asarray(i, jnp.float32) / float(total_updates)
        return lr * jnp.clip(frac, 0.0, 1.0)

    return schedule
