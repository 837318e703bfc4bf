"""APEX's reward (paper eq. 5-7, section 3.4), computed from a map update's `UpdateInfo`.

R = attr_weight * R_attr + alpha * R_expl + R_sparse. The dense terms sum over the voxels visible
in this update (eq. 1) that lie closer than d_thresh, each weighted by the linear decay
(1 - |p_v - t| / d_thresh). The two-stage curriculum switches R_attr, the success reward and
the progress term off in stage 1 by scaling them with factors the env carries as array leaves
(`experiments.curriculum.stage_env`), not through these constants.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from apex_jax.core.maps import UpdateInfo

__all__ = [
    "attraction_reward",
    "exploration_reward",
    "progress_reward",
    "RewardParams",
    "sparse_reward",
    "total_reward",
]


@dataclasses.dataclass(frozen=True)
class RewardParams:
    """Reward constants; defaults are the paper's and the authors' code's.

    d_thresh: metres of the linear decay (30). epsilon: exploration saturation point (0.4).
    alpha: exploration weight (the paper's best, 0.2). attr_weight: attraction weight (1).
    success_reward / failure_penalty: sparse terms (+50 / -50; failure =
    collision or leaving the grid, nothing on truncation). key_bonus: the authors' code adds
    5 * decay for voxels scoring >= key_score; off (0) by default, as the paper has none.
    key_score: the score of a key object (0.9).
    saturate_expl: use (epsilon - min(M_expl, epsilon)) in eq. 6, so a voxel explored past the
    saturation point earns 0 instead of a penalty that grows with every look (eq. 6 as printed
    is unbounded below: re-seen voxels can outweigh the -50 crash penalty and make crashing
    early pay). False here (the paper's equation); the default training budget turns it on
    (`experiments.training.QUICK_REWARD`).
    attr_once: count in eq. 5 only the attraction a voxel gains in this update (its new score
    minus the old, at least 0), so that each voxel pays once instead of at every look: eq. 5 as
    printed pays for staring at an attractive object, step after step, more than reaching it
    (+50, which ends the episode) does. False here (the paper's equation); on in the default
    training budget.
    progress_weight: reward per metre the UAV comes closer to the goal instance's centre in a
    step (negative when it moves away): potential-based shaping with potential -distance (Ng,
    Harada and Russell 1999, which leaves the optimal policies unchanged; Habitat's ObjectNav
    reward has this form with geodesic distance). The paper has no such term: 0 here; the
    default training budget sets 1.
    """

    d_thresh: float = 30.0
    epsilon: float = 0.4
    alpha: float = 0.2
    attr_weight: float = 1.0
    success_reward: float = 50.0
    failure_penalty: float = -50.0
    key_bonus: float = 0.0
    key_score: float = 0.9
    saturate_expl: bool = False
    attr_once: bool = False
    progress_weight: float = 0.0


def _decay(info: UpdateInfo, params: RewardParams) -> jax.Array:
    """(1 - d / d_thresh) on visible voxels closer than d_thresh, 0 elsewhere (f32, grid shape)."""
    near = info.visible & (info.distance < params.d_thresh)
    return jnp.where(near, 1.0 - info.distance / params.d_thresh, 0.0)


def attraction_reward(
    attr: jax.Array, info: UpdateInfo, params: RewardParams, attr_before: jax.Array | None = None
) -> jax.Array:
    """Eq. 5: attr_weight * sum_v M_attr(v) (1 - d_v / d_thresh) over near visible voxels.

    attr: f32[X, Y, Z], the attraction map after the update; attr_before: the map before it
    (needed with params.attr_once, where M_attr(v) is replaced by the voxel's gain). Returns
    f32[].
    """
    if params.attr_once:
        if attr_before is None:
            raise ValueError("attraction_reward with attr_once needs attr_before")
        gain = jnp.maximum(attr - attr_before, 0.0)
        bonus = jnp.where((attr >= params.key_score) & (gain > 0), params.key_bonus, 0.0)
        return params.attr_weight * jnp.sum((gain + bonus) * _decay(info, params))
    bonus = jnp.where(attr >= params.key_score, params.key_bonus, 0.0)
    return params.attr_weight * jnp.sum((attr + bonus) * _decay(info, params))


def exploration_reward(expl_before: jax.Array, info: UpdateInfo, params: RewardParams) -> jax.Array:
    """Eq. 6: sum_v (epsilon - M_expl(v)) (1 - d_v / d_thresh) over near visible voxels.

    expl_before: f32[X, Y, Z], the exploration map before this update's gain. Returns f32[].
    With params.saturate_expl, M_expl is clipped at epsilon first (never negative per voxel).
    """
    if params.saturate_expl:
        expl_before = jnp.minimum(expl_before, params.epsilon)
    return jnp.sum((params.epsilon - expl_before) * _decay(info, params))


def progress_reward(before: jax.Array, after: jax.Array, params: RewardParams) -> jax.Array:
    """progress_weight * (before - after): metres gained on the goal (f32[] distances)."""
    return params.progress_weight * (before - after)


def sparse_reward(
    success: jax.Array,
    failure: jax.Array,
    params: RewardParams,
    success_scale: jax.Array | float = 1.0,
) -> jax.Array:
    """R_sparse: success_reward (times success_scale) on success, failure_penalty on collision /
    out of bounds, else 0."""
    failed = jnp.where(failure, params.failure_penalty, 0.0)
    return jnp.where(success, params.success_reward * success_scale, failed)


def total_reward(
    r_attr: jax.Array, r_expl: jax.Array, r_sparse: jax.Array | float, params: RewardParams
) -> jax.Array:
    """Eq. 7: R = R_attr + alpha R_expl + R_sparse (R_attr already carries attr_weight)."""
    return r_attr + params.alpha * r_expl + r_sparse
