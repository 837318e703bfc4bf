"""Tests of the PPO building blocks: nn layers, Adam / clipping, and the APEX policy network."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apex_jax.agent import policy
from apex_jax.ppo import adam, nn, normalize

# ---------------------------------------------------------------------------------------------
# nn (calls are jitted or shape-only: eager op-by-op dispatch compiles every op and is slow)

orthogonal_jit = jax.jit(nn.orthogonal, static_argnums=(1, 2))


@pytest.mark.parametrize("shape", [(8, 8), (16, 4), (3, 3, 4, 8)])
def test_orthogonal_tall_and_square(shape):
    scale = 1.7
    w = np.asarray(orthogonal_jit(jax.random.PRNGKey(0), shape, scale), np.float64)
    assert w.shape == shape
    m = w.reshape(-1, shape[-1])
    np.testing.assert_allclose(m.T @ m, scale**2 * np.eye(shape[-1]), atol=1e-5)


def test_orthogonal_wide_rows():
    w = np.asarray(orthogonal_jit(jax.random.PRNGKey(1), (4, 16), 1.0), np.float64)
    np.testing.assert_allclose(w @ w.T, np.eye(4), atol=1e-5)


def test_dense_shapes_and_values():
    p = jax.jit(nn.dense_init, static_argnums=(1, 2))(jax.random.PRNGKey(0), 5, 3)
    assert p["w"].shape == (5, 3) and p["b"].shape == (3,)
    assert np.all(np.asarray(p["b"]) == 0)
    p = {"w": p["w"], "b": jnp.arange(3.0)}
    x = np.random.default_rng(1).normal(size=(2, 7, 5)).astype(np.float32)
    y = jax.jit(nn.dense)(p, x)
    assert y.shape == (2, 7, 3)
    np.testing.assert_allclose(
        y, np.asarray(x) @ np.asarray(p["w"]) + np.arange(3.0), rtol=1e-5, atol=1e-5
    )


def _conv_reference(x, w, b, stride):
    """Direct loop cross-correlation with XLA 'SAME' padding. x [B,C,H,W], w [kh,kw,C,O]."""
    bsz, c_in, h, wd = x.shape
    kh, kw, _, c_out = w.shape
    out_h, out_w = math.ceil(h / stride), math.ceil(wd / stride)
    pad_h = max((out_h - 1) * stride + kh - h, 0)
    pad_w = max((out_w - 1) * stride + kw - wd, 0)
    top, left = pad_h // 2, pad_w // 2  # the odd extra pad goes at the bottom / right
    y = np.zeros((bsz, c_out, out_h, out_w))
    for n in range(bsz):
        for o in range(c_out):
            for i in range(out_h):
                for j in range(out_w):
                    acc = b[o]
                    for c in range(c_in):
                        for di in range(kh):
                            for dj in range(kw):
                                r, s = i * stride + di - top, j * stride + dj - left
                                if 0 <= r < h and 0 <= s < wd:
                                    acc += x[n, c, r, s] * w[di, dj, c, o]
                    y[n, o, i, j] = acc
    return y


@pytest.mark.parametrize("impl", ["xla", "im2col"])
@pytest.mark.parametrize("stride,size", [(1, 5), (2, 5), (2, 6)])
def test_conv_matches_numpy_loop(stride, size, impl):
    rng = np.random.default_rng(stride * 10 + size)
    p = {
        "w": rng.normal(size=(3, 3, 2, 3)).astype(np.float32),
        "b": rng.normal(size=3).astype(np.float32),
    }
    x = rng.normal(size=(2, 2, size, size)).astype(np.float32)
    y = jax.jit(nn.conv, static_argnames=("stride", "padding", "impl"))(
        p, x, stride=stride, impl=impl
    )
    ref = _conv_reference(
        np.asarray(x, np.float64),
        np.asarray(p["w"], np.float64),
        np.asarray(p["b"], np.float64),
        stride,
    )
    assert y.shape == ref.shape == (2, 3, math.ceil(size / stride), math.ceil(size / stride))
    np.testing.assert_allclose(y, ref, rtol=1e-4, atol=1e-4)
    # unbatched input gives the same result without the batch axis
    np.testing.assert_allclose(
        nn.conv(p, x[1], stride=stride, impl=impl), y[1], rtol=1e-5, atol=1e-5
    )
    valid = [nn.conv(p, x, stride=stride, padding="VALID", impl=i) for i in ("xla", "im2col")]
    np.testing.assert_allclose(valid[0], valid[1], rtol=1e-5, atol=1e-5)


def test_conv_shapes():
    p = jax.eval_shape(lambda k: nn.conv_init(k, 10, 32), jax.random.PRNGKey(0))
    assert p["w"].shape == (3, 3, 10, 32) and p["b"].shape == (32,)
    x = jax.ShapeDtypeStruct((4, 10, 20, 20), jnp.float32)
    assert jax.eval_shape(nn.conv, p, x).shape == (4, 32, 20, 20)
    assert jax.eval_shape(lambda p, x: nn.conv(p, x, stride=2), p, x).shape == (4, 32, 10, 10)
    assert jax.eval_shape(lambda p, x: nn.conv(p, x, padding="VALID"), p, x).shape == (
        4,
        32,
        18,
        18,
    )
    assert nn.conv_out_size(20, 3, 1, "VALID") == 18 and nn.conv_out_size(5, 3, 2) == 3
    with pytest.raises(ValueError, match="conv expects"):
        nn.conv(p, jax.ShapeDtypeStruct((10, 20), jnp.float32))
    with pytest.raises(ValueError, match="impl"):
        nn.conv(p, jax.ShapeDtypeStruct((4, 10, 20, 20), jnp.float32), impl="cudnn")


def test_activations():
    x = jnp.array([-2.0, 0.0, 3.0])
    np.testing.assert_allclose(nn.relu(x), [0.0, 0.0, 3.0])
    np.testing.assert_allclose(nn.tanh(x), np.tanh([-2.0, 0.0, 3.0]), rtol=1e-6)


# ---------------------------------------------------------------------------------------------
# adam


def _adam_by_hand(p, grads, lr, b1=0.9, b2=0.999, eps=1e-8):
    """Kingma & Ba Algorithm 1 for one scalar, written out with Python floats."""
    m = v = 0.0
    out = []
    for t, g in enumerate(grads, start=1):
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        m_hat = m / (1 - b1**t)
        v_hat = v / (1 - b2**t)
        p = p - lr * m_hat / (math.sqrt(v_hat) + eps)
        out.append(p)
    return out


def test_adam_scalar_hand_computed():
    # Step 1 by hand: m = 0.05, v = 0.00025, m_hat = 0.5, v_hat = 0.25 -> p = 1 - 0.1 = 0.9.
    # Step 2: m = 0.025, v = 0.00028975, m_hat = 0.025 / 0.19, v_hat = 0.00028975 / 0.001999
    #   -> p = 0.9 - 0.1 * 0.1315789 / 0.3807194 = 0.8654397.
    grads = [0.5, -0.2, 0.3]
    expected = _adam_by_hand(1.0, grads, lr=0.1)
    assert expected[0] == pytest.approx(0.9, abs=1e-7)
    assert expected[1] == pytest.approx(0.8654397, abs=1e-6)
    params = jnp.float32(1.0)
    state = adam.adam_init(params)
    update = jax.jit(adam.adam_update)
    for g, want in zip(grads, expected, strict=True):
        params, state = update(jnp.float32(g), state, params, 0.1)
        assert float(params) == pytest.approx(want, abs=1e-5)
    assert int(state.step) == 3 and state.step.dtype == jnp.int32


def test_adam_vector_pytree_hand_computed():
    p0 = {"w": [1.0, -2.0, 0.5], "b": 0.25}
    grads = [{"w": [0.1, 0.2, -0.3], "b": 1.0}, {"w": [-0.4, 0.0, 0.3], "b": 2.0}]
    lr, b1, b2 = 0.01, 0.8, 0.99
    params = {"w": jnp.array(p0["w"]), "b": jnp.float32(p0["b"])}
    state = adam.adam_init(params)
    update = jax.jit(lambda g, s, p: adam.adam_update(g, s, p, lr, b1=b1, b2=b2))
    for g in grads:
        params, state = update({"w": jnp.array(g["w"]), "b": jnp.float32(g["b"])}, state, params)
    for i in range(3):
        want = _adam_by_hand(p0["w"][i], [g["w"][i] for g in grads], lr, b1, b2)[-1]
        assert float(params["w"][i]) == pytest.approx(want, abs=1e-6)
    # w[1] has zero gradient at step 2: m = 0.8 * 0.04 = 0.032, v = 0.99 * 0.0004 = 0.000396
    want_w1 = -2.0 - 0.01 - lr * (0.032 / 0.36) / (math.sqrt(0.000396 / 0.0199) + 1e-8)
    assert float(params["w"][1]) == pytest.approx(want_w1, abs=1e-6)
    want_b = _adam_by_hand(p0["b"], [g["b"] for g in grads], lr, b1, b2)[-1]
    assert float(params["b"]) == pytest.approx(want_b, abs=1e-6)


def test_adam_with_schedule_jits_and_descends():
    sched = adam.linear_schedule(0.1, 10)
    assert float(sched(0)) == pytest.approx(0.1) and float(sched(5)) == pytest.approx(0.05)
    assert float(sched(10)) == 0.0 and float(sched(20)) == 0.0

    loss = lambda p: jnp.sum(jnp.square(p["x"] - 3.0))  # noqa: E731

    @jax.jit
    def train(p):
        def body(carry, _):
            p, s = carry
            g = jax.grad(loss)(p)
            g, _ = adam.clip_by_global_norm(g, 1.0)
            return adam.adam_update(g, s, p, sched), None

        (p, s), _ = jax.lax.scan(body, (p, adam.adam_init(p)), None, length=10)
        return p, s

    p0 = {"x": jnp.zeros(4)}
    p, s = train(p0)
    assert int(s.step) == 10 and float(loss(p)) < float(loss(p0))


def test_clip_by_global_norm():
    grads = {"a": jnp.array([3.0, 0.0]), "b": [jnp.array([[4.0]]), jnp.array(12.0)]}
    norm_by_hand = math.sqrt(3.0**2 + 4.0**2 + 12.0**2)  # = 13
    clip = jax.jit(adam.clip_by_global_norm)
    same, norm = clip(grads, 20.0)  # below the threshold: unchanged
    assert float(norm) == pytest.approx(norm_by_hand)
    for x, y in zip(jax.tree_util.tree_leaves(same), jax.tree_util.tree_leaves(grads), strict=True):
        np.testing.assert_allclose(x, y)
    clipped, norm = clip(grads, 6.5)  # above: scaled by 6.5 / 13 = 0.5
    assert float(norm) == pytest.approx(13.0)
    np.testing.assert_allclose(clipped["a"], [1.5, 0.0], rtol=1e-6)
    np.testing.assert_allclose(clipped["b"][0], [[2.0]], rtol=1e-6)
    np.testing.assert_allclose(clipped["b"][1], 6.0, rtol=1e-6)
    assert float(adam.global_norm(clipped)) == pytest.approx(6.5, rel=1e-6)
    zeros, norm = clip({"z": jnp.zeros(3)}, 1.0)  # zero gradients stay finite
    assert float(norm) == 0.0 and np.all(np.asarray(zeros["z"]) == 0.0)


# ---------------------------------------------------------------------------------------------
# policy

CONFIG = policy.PolicyConfig()


# NumPy randomness for the inputs: eager jax.random calls each compile and cost seconds on CPU.


def _random_obs(seed, batch, config=CONFIG):
    rng = np.random.default_rng(seed)
    return {
        name: rng.uniform(size=(batch, *shape)).astype(np.float32)
        for name, shape in config.obs_shapes.items()
    }


apply_jit = jax.jit(policy.apply_policy, static_argnames="config")
encode_jit = jax.jit(policy.encode, static_argnames="config")


@pytest.fixture(scope="module")
def params():
    return policy.init_policy(jax.random.PRNGKey(0), CONFIG)


def test_policy_structure(params):
    assert params["attr"]["dense"]["w"].shape == (64 * 5 * 5, 128)
    assert params["obst"]["dense"]["w"].shape == (64 * 4 * 4, 64)
    assert [c["w"].shape for c in params["attr"]["convs"]] == [
        (3, 3, 10, 32),
        (3, 3, 32, 64),
        (3, 3, 64, 64),
    ]
    assert [c["w"].shape for c in params["obst"]["convs"]] == [(3, 3, 4, 32), (3, 3, 32, 64)]
    assert CONFIG.feature_size == 326
    assert [layer["w"].shape for layer in params["actor"]] == [(326, 64), (64, 64), (64, 6)]
    assert [layer["w"].shape for layer in params["critic"]] == [(326, 64), (64, 64), (64, 1)]
    # final layers: orthogonal with scale 0.01 (actor) and 1.0 (critic); columns orthonormal
    wa = np.asarray(params["actor"][-1]["w"], np.float64)
    np.testing.assert_allclose(wa.T @ wa, 1e-4 * np.eye(6), atol=1e-8)
    wc = np.asarray(params["critic"][-1]["w"], np.float64)
    assert np.linalg.norm(wc) == pytest.approx(1.0, abs=1e-5)
    assert not np.allclose(params["attr"]["convs"][0]["w"], params["expl"]["convs"][0]["w"])


def test_policy_outputs_batch_of_three(params):
    obs = _random_obs(1, 3)
    logits, value = apply_jit(params, obs, CONFIG)
    assert logits.shape == (3, 6) and value.shape == (3,)
    assert logits.dtype == jnp.float32 and value.dtype == jnp.float32
    assert np.all(np.isfinite(logits)) and np.all(np.isfinite(value))
    # small actor init -> nearly uniform policy
    assert np.max(np.abs(np.asarray(logits))) < 1.0
    # each sample is processed independently of the rest of the batch (same shape: no recompile)
    lr, vr = apply_jit(params, {k: v[::-1] for k, v in obs.items()}, CONFIG)
    np.testing.assert_allclose(lr[::-1], logits, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(vr[::-1], value, rtol=1e-4, atol=1e-6)


def test_encoders_see_only_their_own_map(params):
    obs = _random_obs(1, 3)
    enc = encode_jit
    base = enc(params, obs, CONFIG)
    assert {k: v.shape for k, v in base.items()} == {
        "attr": (3, 128),
        "expl": (3, 128),
        "obst": (3, 64),
        "state": (3, 6),
    }
    for name in ("attr", "expl", "obst", "state"):
        noise = np.random.default_rng(3).normal(size=obs[name].shape).astype(np.float32)
        perturbed = dict(obs, **{name: obs[name] + noise})
        feats = enc(params, perturbed, CONFIG)
        for block in base:
            if block == name:
                assert not np.allclose(feats[block], base[block]), f"{name} had no effect"
            else:
                np.testing.assert_array_equal(
                    feats[block], base[block], err_msg=f"perturbing {name} changed {block}"
                )


def test_policy_rejects_bad_obs(params):
    obs = _random_obs(4, 2)
    with pytest.raises(ValueError, match=r"obs\['obst'\] must have shape \[B, 4, 8, 8\]"):
        policy.apply_policy(params, dict(obs, obst=obs["obst"][0]), CONFIG)
    with pytest.raises(ValueError, match="missing keys"):
        policy.apply_policy(params, {k: v for k, v in obs.items() if k != "state"}, CONFIG)
    with pytest.raises(ValueError, match="batch size"):
        policy.apply_policy(params, dict(obs, state=obs["state"][:1]), CONFIG)


def test_policy_grad_jits(params):
    obs = _random_obs(5, 3)

    @jax.jit
    def loss(p):
        logits, value = policy.apply_policy(p, obs, CONFIG)
        return jnp.sum(jax.nn.log_softmax(logits)[:, 0]) + jnp.sum(value**2)

    g = jax.grad(loss)(params)
    assert jax.tree_util.tree_structure(g) == jax.tree_util.tree_structure(params)
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(g))


def test_config_defaults_match_env_crops():
    # sim.env (SELF_STATE_SIZE = 6, Discrete(6)) is slow to import; its crops come from here
    from apex_jax.core.maps import CropSpec

    spec = CropSpec()
    assert (
        CONFIG.attr_shape == CONFIG.expl_shape == (spec.attr_levels, spec.attr_side, spec.attr_side)
    )
    assert CONFIG.obst_shape == (spec.obst_levels, spec.obst_side, spec.obst_side)
    assert CONFIG.state_size == 6 and CONFIG.num_actions == 6
    hash(CONFIG)  # usable as a static jit argument


@pytest.mark.parametrize(
    "change", [{"fuse_maps": True}, {"conv_impl": "xla"}, {"conv_impl": "im2col"}]
)
def test_how_the_encoders_run_leaves_what_they_compute(params, change):
    """fuse_maps and conv_impl change how the encoders run, not what they compute."""
    obs = _random_obs(2, 5)
    other = dataclasses.replace(CONFIG, **change)
    for a, b in zip(apply_jit(params, obs, CONFIG), apply_jit(params, obs, other), strict=True):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-6)


def test_bfloat16_forward_pass_on_float32_weights(params):
    """bf16 compute: outputs and gradients f32, close to the f32 pass (bf16 keeps 8 bits)."""
    obs = _random_obs(3, 16)
    half = dataclasses.replace(CONFIG, compute_dtype="bfloat16", fuse_maps=True)
    logits, value = apply_jit(params, obs, half)
    assert logits.dtype == jnp.float32 and value.dtype == jnp.float32
    exact = apply_jit(params, obs, CONFIG)
    np.testing.assert_allclose(np.asarray(logits), np.asarray(exact[0]), atol=0.02)
    np.testing.assert_allclose(np.asarray(value), np.asarray(exact[1]), rtol=0.05, atol=0.05)

    def loss(p, config):
        return jnp.sum(policy.apply_policy(p, obs, config)[1])

    grad = jax.jit(jax.grad(loss), static_argnums=1)
    grads, exact_grads = grad(params, half), grad(params, CONFIG)
    for g, e in zip(jax.tree.leaves(grads), jax.tree.leaves(exact_grads), strict=True):
        assert g.dtype == jnp.float32 and g.shape == e.shape
        assert np.all(np.isfinite(np.asarray(g)))
    flat = np.concatenate([np.ravel(g) for g in jax.tree.leaves(grads)])
    flat_exact = np.concatenate([np.ravel(e) for e in jax.tree.leaves(exact_grads)])
    cosine = flat @ flat_exact / (np.linalg.norm(flat) * np.linalg.norm(flat_exact))
    assert cosine > 0.99


def test_unknown_compute_dtype_or_conv_impl_is_refused():
    with pytest.raises(ValueError, match="compute_dtype"):
        policy.PolicyConfig(compute_dtype="float16")
    with pytest.raises(ValueError, match="conv_impl"):
        policy.PolicyConfig(conv_impl="cudnn")


IMAGE_CONFIG = policy.PolicyConfig(image_shape=(2, 32, 32))  # the env's "images" default


def test_image_policy_shapes_and_a_save_load_round_trip(tmp_path):
    """The "w/o 3D map" policy: one image encoder (the map encoders' stack) and the state into
    the same heads; a saved policy loads back to the same network and identical logits."""
    params = policy.init_policy(jax.random.PRNGKey(0), IMAGE_CONFIG)
    assert set(params) == {"image", "actor", "critic"}
    assert [c["w"].shape for c in params["image"]["convs"]] == [
        (3, 3, 2, 32),
        (3, 3, 32, 64),
        (3, 3, 64, 64),
    ]
    assert params["image"]["dense"]["w"].shape == (64 * 8 * 8, 128)
    assert IMAGE_CONFIG.feature_size == 134 and params["actor"][0]["w"].shape == (134, 64)
    obs = _random_obs(2, 3, IMAGE_CONFIG)
    logits, value = apply_jit(params, obs, IMAGE_CONFIG)
    assert logits.shape == (3, 6) and value.shape == (3,)
    assert np.all(np.isfinite(logits)) and np.all(np.isfinite(value))
    with pytest.raises(ValueError, match="missing keys"):
        policy.check_obs(_random_obs(2, 3), IMAGE_CONFIG)
    with pytest.raises(ValueError, match="fuse_maps"):
        policy.PolicyConfig(image_shape=(2, 32, 32), fuse_maps=True)

    example = jax.tree.map(lambda x: x[0], obs)
    stats = normalize.stats_update(normalize.stats_init(example), obs)
    policy.save_policy(tmp_path / "policy.npz", params, stats, IMAGE_CONFIG, normalize_obs=True)
    act, meta = policy.load_policy(tmp_path)
    assert policy.saved_config(meta) == IMAGE_CONFIG
    saved_leaves, loaded_leaves = jax.tree.leaves((params, stats)), jax.tree.leaves(act.args)
    for saved, loaded in zip(saved_leaves, loaded_leaves, strict=True):
        np.testing.assert_array_equal(np.asarray(saved), np.asarray(loaded))
    run = jax.jit(lambda a, o: a(o)[0])
    np.testing.assert_array_equal(
        run(act, obs), run(jax.tree_util.Partial(act.func, params, stats), obs)
    )
