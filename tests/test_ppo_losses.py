"""Tests of `apex_jax.ppo.losses`: categorical helpers, GAE, and the clipped PPO loss."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apex_jax.agent import policy
from apex_jax.ppo import losses

# NumPy randomness for the inputs: eager jax.random calls each compile and cost time on CPU.


def _gae_reference(rewards, values, next_values, terminated, truncated, gamma, lam):
    """Plain-Python GAE: per env, split the rollout into episode segments, then run each one
    backwards with its own trace (float64)."""
    T, N = rewards.shape
    adv = np.zeros((T, N))
    for n in range(N):
        # Segment boundaries: an episode ends after every done step (and at the rollout end).
        segments, start = [], 0
        for t in range(T):
            if terminated[t, n] or truncated[t, n]:
                segments.append((start, t + 1))
                start = t + 1
        if start < T:
            segments.append((start, T))
        for a, b in segments:
            running = 0.0
            for t in reversed(range(a, b)):
                bootstrap = 0.0 if terminated[t, n] else gamma * next_values[t, n]
                delta = rewards[t, n] + bootstrap - values[t, n]
                running = delta + (gamma * lam * running if t < b - 1 else 0.0)
                adv[t, n] = running
    return adv, adv + values


def test_gae_matches_reference_loop():
    rng = np.random.default_rng(0)
    T, N = 17, 5
    rewards = rng.normal(size=(T, N))
    values = rng.normal(size=(T, N))
    next_values = rng.normal(size=(T, N))
    # Where no episode ended, next_values[t] is V(s_{t+1}) = values[t+1].
    u = rng.random((T, N))
    terminated = u < 0.15
    truncated = (u >= 0.15) & (u < 0.3)
    terminated[0, 0], truncated[0, 0] = True, False  # termination on the first step
    truncated[-1, 1], terminated[-1, 1] = True, False  # truncation on the last step
    terminated[-1, 2], truncated[-1, 2] = True, False  # termination on the last step
    done = terminated | truncated
    next_values[:-1] = np.where(done[:-1], next_values[:-1], values[1:])
    assert terminated.any() and truncated.any()
    gamma, lam = 0.9, 0.8
    adv, ret = losses.gae(
        jnp.asarray(rewards, jnp.float32),
        jnp.asarray(values, jnp.float32),
        jnp.asarray(next_values, jnp.float32),
        jnp.asarray(terminated),
        jnp.asarray(truncated),
        gamma=gamma,
        lam=lam,
    )
    ref_adv, ref_ret = _gae_reference(
        rewards, values, next_values, terminated, truncated, gamma, lam
    )
    assert adv.shape == ret.shape == (T, N) and adv.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(adv), ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ret), ref_ret, rtol=1e-5, atol=1e-5)


def test_gae_hand_computed_three_steps():
    # gamma = lam = 0.5, one env, a termination at step 1.
    r = jnp.array([[1.0], [0.0], [2.0]])
    v = jnp.array([[0.5], [1.0], [1.5]])
    nv = jnp.array([[1.0], [1.5], [2.0]])
    term = jnp.array([[0], [1], [0]])
    trunc = jnp.zeros((3, 1), jnp.int32)
    adv, ret = losses.gae(r, v, nv, term, trunc, gamma=0.5, lam=0.5)
    # delta = [1 + 0.5 - 0.5, 0 - 1, 2 + 1 - 1.5] = [1, -1, 1.5]
    # A2 = 1.5; A1 = -1 (done cuts the trace); A0 = 1 + 0.25 * (-1) = 0.75
    np.testing.assert_allclose(np.asarray(adv)[:, 0], [0.75, -1.0, 1.5], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ret)[:, 0], [1.25, 0.0, 3.0], rtol=1e-6)


def test_gae_truncation_bootstraps_termination_does_not():
    T, N = 4, 2
    rng = np.random.default_rng(1)
    r = jnp.asarray(rng.normal(size=(T, N)), jnp.float32)
    v = jnp.asarray(rng.normal(size=(T, N)), jnp.float32)
    nv = jnp.asarray(rng.normal(size=(T, N)), jnp.float32)
    # env 0 truncated at step 2, env 1 terminated at step 2.
    term = jnp.zeros((T, N), bool).at[2, 1].set(True)
    trunc = jnp.zeros((T, N), bool).at[2, 0].set(True)
    adv, _ = losses.gae(r, v, nv, term, trunc, gamma=0.9, lam=0.9)
    adv2, _ = losses.gae(r, v, nv.at[2].add(10.0), term, trunc, gamma=0.9, lam=0.9)
    adv, adv2 = np.asarray(adv), np.asarray(adv2)
    # Truncated env: steps 0..2 of that episode change (by gamma * 10 at step 2); later don't.
    np.testing.assert_allclose(adv2[2, 0] - adv[2, 0], 9.0, rtol=1e-5)
    assert np.all(np.abs(adv2[:3, 0] - adv[:3, 0]) > 1.0)
    np.testing.assert_allclose(adv2[3, 0], adv[3, 0])
    # Terminated env: nothing changes.
    np.testing.assert_allclose(adv2[:, 1], adv[:, 1])


def _np_log_softmax(x):
    x = x - x.max(-1, keepdims=True)
    return x - np.log(np.exp(x).sum(-1, keepdims=True))


def test_log_prob_and_entropy_match_numpy():
    rng = np.random.default_rng(2)
    logits = rng.normal(size=(3, 4, 6)) * 3.0
    logits[0, 0] += 500.0  # large logits stay finite
    actions = rng.integers(0, 6, size=(3, 4))
    logp = _np_log_softmax(logits)
    ref_lp = np.take_along_axis(logp, actions[..., None], -1)[..., 0]
    ref_ent = -(np.exp(logp) * logp).sum(-1)
    lp = losses.log_prob(jnp.asarray(logits, jnp.float32), jnp.asarray(actions))
    ent = losses.entropy(jnp.asarray(logits, jnp.float32))
    assert lp.shape == ent.shape == (3, 4)
    np.testing.assert_allclose(np.asarray(lp), ref_lp, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ent), ref_ent, rtol=1e-5, atol=1e-5)
    # Uniform logits: entropy log A.
    np.testing.assert_allclose(float(losses.entropy(jnp.zeros(6))), np.log(6), rtol=1e-6)


def test_sample_frequencies_match_softmax():
    logits = jnp.array([1.0, 0.0, -1.0, 2.0, 0.5, -3.0])
    n = 20_000
    actions = losses.sample(jax.random.PRNGKey(0), jnp.broadcast_to(logits, (n, 6)))
    assert actions.shape == (n,) and actions.dtype == jnp.int32
    counts = np.bincount(np.asarray(actions), minlength=6)
    expected = n * np.exp(_np_log_softmax(np.asarray(logits, np.float64)))
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 25.0  # df 5: P(chi2 > 25) ~ 1e-4


def _batch(rng, b=16, a=6):
    logits = jnp.asarray(rng.normal(size=(b, a)), jnp.float32)
    actions = jnp.asarray(rng.integers(0, a, size=b))
    return {
        "logits": logits,
        "values": jnp.asarray(rng.normal(size=b), jnp.float32),
        "actions": actions,
        "old_values": jnp.asarray(rng.normal(size=b), jnp.float32),
        "advantages": jnp.asarray(rng.normal(size=b) * 3 + 1, jnp.float32),
        "returns": jnp.asarray(rng.normal(size=b), jnp.float32),
    }


def test_ppo_loss_ratio_one():
    rng = np.random.default_rng(3)
    d = _batch(rng)
    old_lp = losses.log_prob(d["logits"], d["actions"])
    loss, m = losses.ppo_loss(old_log_probs=old_lp, **d)
    np.testing.assert_allclose(float(m["policy_loss"]), 0.0, atol=1e-6)
    np.testing.assert_allclose(float(m["approx_kl"]), 0.0, atol=1e-7)
    assert float(m["clip_fraction"]) == 0.0
    vl = np.mean((np.asarray(d["returns"]) - np.asarray(d["values"])) ** 2)
    np.testing.assert_allclose(float(m["value_loss"]), vl, rtol=1e-5)
    np.testing.assert_allclose(float(loss), 0.5 * vl, rtol=1e-5, atol=1e-6)
    # Unnormalised: policy_loss = -mean(A).
    _, m = losses.ppo_loss(old_log_probs=old_lp, normalize_advantages=False, **d)
    np.testing.assert_allclose(
        float(m["policy_loss"]), -float(jnp.mean(d["advantages"])), rtol=1e-5
    )


def test_ppo_loss_hand_example_clipping():
    ratios = np.array([1.0, 1.3, 0.7, 1.1, 0.85])
    adv = np.array([1.0, 2.0, -1.0, -2.0, 3.0])
    logits = jnp.zeros((5, 2))
    actions = jnp.zeros(5, jnp.int32)
    old_lp = jnp.asarray(np.log(0.5) - np.log(ratios), jnp.float32)
    v = jnp.array([0.0, 1.0, 2.0, 3.0, 4.0])
    ret = jnp.array([1.0, 1.0, 1.0, 1.0, 1.0])
    loss, m = losses.ppo_loss(
        logits,
        v,
        actions,
        old_lp,
        v,
        jnp.asarray(adv, jnp.float32),
        ret,
        normalize_advantages=False,
        entropy_coef=0.01,
    )
    assert float(m["clip_fraction"]) == pytest.approx(2 / 5)
    # min(r A, clip(r) A): [1, 2.4 (clipped), -0.8 (clipped), -2.2, 2.55]
    pl = -np.mean([1.0, 2.4, -0.8, -2.2, 2.55])
    np.testing.assert_allclose(float(m["policy_loss"]), pl, rtol=1e-5)
    kl = np.mean((ratios - 1) - np.log(ratios))
    np.testing.assert_allclose(float(m["approx_kl"]), kl, rtol=1e-4)
    vl = np.mean((np.array([1.0, 1, 1, 1, 1]) - np.arange(5)) ** 2)  # = 3
    np.testing.assert_allclose(float(m["entropy"]), np.log(2), rtol=1e-6)
    np.testing.assert_allclose(float(loss), pl + 0.5 * vl - 0.01 * np.log(2), rtol=1e-5)
    # Value clipping: V_clip = old + clip(V - old) = V here (V == old), so no change; move V.
    v_new = v + 1.0
    _, mc = losses.ppo_loss(
        logits,
        v_new,
        actions,
        old_lp,
        v,
        jnp.asarray(adv, jnp.float32),
        ret,
        normalize_advantages=False,
        clip_value=True,
    )
    vc = np.asarray(v) + 0.2
    ref = np.mean(np.maximum((1.0 - np.asarray(v_new)) ** 2, (1.0 - vc) ** 2))
    np.testing.assert_allclose(float(mc["value_loss"]), ref, rtol=1e-5)


TINY = policy.PolicyConfig(
    attr_shape=(2, 8, 8),
    expl_shape=(2, 8, 8),
    obst_shape=(2, 4, 4),
    map_channels=(4, 4, 4),
    map_features=8,
    obst_channels=(4, 4),
    obst_features=8,
    hidden=(8, 8),
)


def test_ppo_loss_gradient_finite_through_policy():
    rng = np.random.default_rng(4)
    b = 8
    params = policy.init_policy(jax.random.PRNGKey(0), TINY)
    obs = {
        "attr": rng.random((b, *TINY.attr_shape)),
        "expl": rng.random((b, *TINY.expl_shape)),
        "obst": rng.random((b, *TINY.obst_shape)),
        "state": rng.normal(size=(b, 6)),
    }
    obs = {k: jnp.asarray(x, jnp.float32) for k, x in obs.items()}
    actions = jnp.asarray(rng.integers(0, 6, size=b))
    old_lp = jnp.asarray(np.log(1 / 6) + rng.normal(size=b) * 0.3, jnp.float32)
    old_v = jnp.asarray(rng.normal(size=b), jnp.float32)
    adv = jnp.asarray(rng.normal(size=b), jnp.float32)
    ret = jnp.asarray(rng.normal(size=b), jnp.float32)

    def loss_fn(p, clip_value):
        logits, value = policy.apply_policy(p, obs, TINY)
        return losses.ppo_loss(
            logits,
            value,
            actions,
            old_lp,
            old_v,
            adv,
            ret,
            entropy_coef=0.01,
            clip_value=clip_value,
        )

    grad_fn = jax.jit(jax.grad(loss_fn, has_aux=True), static_argnums=1)
    for clip_value in (False, True):
        grads, metrics = grad_fn(params, clip_value)
        leaves = jax.tree_util.tree_leaves(grads)
        assert all(bool(jnp.all(jnp.isfinite(g))) for g in leaves)
        assert any(float(jnp.abs(g).max()) > 0 for g in leaves)
        assert all(np.isfinite(float(x)) for x in metrics.values())
