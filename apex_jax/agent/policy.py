"""APEX actor-critic policy network (paper appendix, "Policy Network Architecture").

Three CNN encoders, one per map, each seeing only its own map with the z levels as channels;
their features are concatenated with the self-state vector and shared by an actor MLP (logits
over the 6 discrete actions) and a critic MLP (state value). The paper builds on SB3's
MultiInputPolicy; SB3's NatureCNN (8x8/4, 4x4/2, 3x3/1) does not fit 20x20 / 8x8 maps, so we
use a NatureCNN-like stack of 3x3 convolutions with "SAME" padding whose strides shrink as in
NatureCNN (our choice, documented in `PolicyConfig`):

    attr  f32[B,10,20,20] -conv3x3/2-> 32x10x10 -relu-conv3x3/2-> 64x5x5 -relu-conv3x3/1->
          64x5x5 -relu-flatten(1600)-dense-> 128 -relu
    expl  same architecture, separate weights                                  -> 128
    obst  f32[B,4,8,8]   -conv3x3/1-> 32x8x8 -relu-conv3x3/2-> 64x4x4 -relu-flatten(1024)-dense
          -> 64 -relu
    state f32[B,6] used as is
    features = concat(attr 128, expl 128, obst 64, state 6) = f32[B, 326]
    actor  = dense 64 tanh, dense 64 tanh, dense 6  (final orthogonal scale 0.01) -> logits
    critic = dense 64 tanh, dense 64 tanh, dense 1  (final orthogonal scale 1.0)  -> value

As SB3's default for PPO, actor and critic share the encoders but have separate MLPs; hidden
kernels are orthogonal(sqrt 2), biases zero (PureJaxRL / SB3 `ortho_init`).

The "w/o 3D map" ablation (paper Table 4; `PolicyConfig.image_shape` set, the env's "images"
observation) replaces the three map encoders by one encoder of the frame's depth and attraction
images, with the attraction / exploration encoders' architecture:

    image f32[B,2,32,32] -conv3x3/2-> 32x16x16 -relu-conv3x3/2-> 64x8x8 -relu-conv3x3/1->
          64x8x8 -relu-flatten(4096)-dense-> 128 -relu
    features = concat(image 128, state 6) = f32[B, 134], into the same actor and critic MLPs
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from apex_jax.ppo import checkpoint, nn, normalize

__all__ = [
    "COMPUTE_DTYPES",
    "MAPS",
    "apply_policy",
    "check_obs",
    "encode",
    "init_policy",
    "load_policy",
    "num_params",
    "PolicyConfig",
    "save_policy",
    "saved_config",
]

MAPS = ("attr", "expl", "obst")


COMPUTE_DTYPES = ("float32", "bfloat16")


@dataclass(frozen=True)
class PolicyConfig:
    """Static (hashable) network configuration.

    attr_shape, expl_shape: (Z levels, side, side) of the attraction / exploration crops
        (env default (10, 20, 20)); obst_shape: the obstacle crop (4, 8, 8); state_size: length
        of the self-state vector (6). These must match `AerialObjectNav.observation_size`.
    map_channels / map_strides: conv stack of the attraction and exploration encoders
        (32, 64, 64) with strides (2, 2, 1); map_features: their output width (128).
        Downsampling first, as NatureCNN does, costs 3.8 MFLOP per map and sample instead of
        8.2 for strides (1, 2, 2), and a PPO minibatch gradient step ran 1.85x faster on an
        H100 (benchmarks/results/policy-grad-nvidia-h100-80gb-hbm3.json) while a CPU run
        learned as well (benchmarks/results/learning-cpu-paper-reward-strides221.json).
    obst_channels / obst_strides: conv stack of the obstacle encoder (32, 64), strides (1, 2);
        obst_features: its output width (64).
    kernel: conv kernel size (3, "SAME" padding).
    hidden: widths of the tanh layers of both the actor and the critic MLP (64, 64).
    num_actions: number of discrete actions (6); actor_scale / critic_scale: orthogonal scale
        of the final actor (0.01) and critic (1.0) layers.
    compute_dtype: dtype of the forward pass ("float32"; "bfloat16" runs convolutions and
        matmuls in bf16 on f32 master weights: parameters are cast inside `apply_policy`,
        gradients come back in f32, logits and values are returned as f32).
    fuse_maps: run the attraction and exploration encoders (same architecture, own weights)
        as one vmapped encoder over the two maps instead of two (False: two).
    conv_impl: how the convolutions run (`ppo.nn.conv`'s impl: "auto", the default, is the
        k*k-slice einsum ("im2col") on CPU and `lax.conv_general_dilated` elsewhere; "xla" or
        "im2col" force one). The result is the same up to rounding.
    image_shape: None (APEX: the map crops) or (channels, side, side) of the env's "images"
        observation ((2, 32, 32): depth and attraction, the "w/o 3D map" ablation). When set,
        the inputs are {"image", "state"}: one encoder with map_channels, map_strides and
        map_features reads the image (attr_shape, expl_shape, obst_shape and the obstacle
        encoder's fields are unused; fuse_maps must be False).
    """

    attr_shape: tuple[int, int, int] = (10, 20, 20)
    expl_shape: tuple[int, int, int] = (10, 20, 20)
    obst_shape: tuple[int, int, int] = (4, 8, 8)
    state_size: int = 6
    map_channels: tuple[int, ...] = (32, 64, 64)
    map_strides: tuple[int, ...] = (2, 2, 1)
    map_features: int = 128
    obst_channels: tuple[int, ...] = (32, 64)
    obst_strides: tuple[int, ...] = (1, 2)
    obst_features: int = 64
    kernel: int = 3
    hidden: tuple[int, ...] = (64, 64)
    num_actions: int = 6
    actor_scale: float = 0.01
    critic_scale: float = 1.0
    compute_dtype: str = "float32"
    fuse_maps: bool = False
    conv_impl: str = "auto"
    image_shape: tuple[int, int, int] | None = None

    def __post_init__(self):
        if self.compute_dtype not in COMPUTE_DTYPES:
            raise ValueError(
                f"compute_dtype must be one of {COMPUTE_DTYPES}, got {self.compute_dtype!r}"
            )
        if self.conv_impl not in nn.CONV_IMPLS:
            raise ValueError(f"conv_impl must be one of {nn.CONV_IMPLS}, got {self.conv_impl!r}")
        if len(self.map_channels) != len(self.map_strides):
            raise ValueError("map_channels and map_strides must have the same length")
        if len(self.obst_channels) != len(self.obst_strides):
            raise ValueError("obst_channels and obst_strides must have the same length")
        if self.image_shape is not None and self.fuse_maps:
            raise ValueError("fuse_maps fuses the map encoders; an image policy has none")

    @property
    def inputs(self) -> tuple[str, ...]:
        """The encoded observation keys, in feature order: MAPS, or ("image",)."""
        return MAPS if self.image_shape is None else ("image",)

    @property
    def obs_shapes(self) -> dict[str, tuple[int, ...]]:
        """{key: shape} of one observation (no batch axis): the inputs and "state"."""
        shapes = {name: self.encoder_spec(name)[0] for name in self.inputs}
        return {**shapes, "state": (self.state_size,)}

    def encoder_spec(self, name: str):
        """(input shape (C, H, W), conv channels, conv strides, output features) of an input."""
        if name not in self.inputs:
            raise ValueError(f"unknown input {name!r}; expected one of {self.inputs}")
        if name == "obst":
            return self.obst_shape, self.obst_channels, self.obst_strides, self.obst_features
        shape = {"attr": self.attr_shape, "expl": self.expl_shape, "image": self.image_shape}[name]
        return shape, self.map_channels, self.map_strides, self.map_features

    @property
    def feature_size(self) -> int:
        """Width of the concatenated features fed to the actor and critic."""
        return sum(self.encoder_spec(name)[3] for name in self.inputs) + self.state_size


def _flat_size(shape, channels, strides, kernel) -> int:
    _, h, w = shape
    for s in strides:
        h, w = nn.conv_out_size(h, kernel, s), nn.conv_out_size(w, kernel, s)
    return channels[-1] * h * w


def _encoder_init(key, shape, channels, strides, features, kernel) -> dict:
    keys = jax.random.split(key, len(channels) + 1)
    convs, c_in = [], shape[0]
    for k, c_out in zip(keys[:-1], channels, strict=True):
        convs.append(nn.conv_init(k, c_in, c_out, kernel))
        c_in = c_out
    flat = _flat_size(shape, channels, strides, kernel)
    return {"convs": convs, "dense": nn.dense_init(keys[-1], flat, features)}


def _encoder_apply(params, x, strides, impl) -> jax.Array:
    """x f32[B, C, H, W] -> features f32[B, F] (ReLU after every conv and the dense layer)."""
    for p, s in zip(params["convs"], strides, strict=True):
        x = nn.relu(nn.conv(p, x, stride=s, padding="SAME", impl=impl))
    x = x.reshape(x.shape[0], -1)
    return nn.relu(nn.dense(params["dense"], x))


def _mlp_init(key, n_in, hidden, n_out, final_scale) -> list:
    sizes = (n_in, *hidden)
    keys = jax.random.split(key, len(hidden) + 1)
    layers = [
        nn.dense_init(k, a, b) for k, a, b in zip(keys[:-1], sizes[:-1], sizes[1:], strict=True)
    ]
    layers.append(nn.dense_init(keys[-1], sizes[-1], n_out, scale=final_scale))
    return layers


def _mlp_apply(layers, x) -> jax.Array:
    for p in layers[:-1]:
        x = nn.tanh(nn.dense(p, x))
    return nn.dense(layers[-1], x)


def init_policy(key: jax.Array, config: PolicyConfig = PolicyConfig()) -> dict:
    """Parameters: {"attr", "expl", "obst" (or "image"): {"convs": [conv...], "dense": dense},
    "actor": [dense...], "critic": [dense...]} (plain pytree of f32 arrays).

    Jitted as one program (config static): op-by-op the ~13 QR initialisations compile one by
    one and take tens of seconds on CPU.
    """
    return _init_policy_jit(key, config)


@partial(jax.jit, static_argnums=1)
def _init_policy_jit(key: jax.Array, config: PolicyConfig) -> dict:
    *k_inputs, k_actor, k_critic = jax.random.split(key, len(config.inputs) + 2)
    params = {}
    for name, k in zip(config.inputs, k_inputs, strict=True):
        shape, channels, strides, features = config.encoder_spec(name)
        params[name] = _encoder_init(k, shape, channels, strides, features, config.kernel)
    n = config.feature_size
    params["actor"] = _mlp_init(k_actor, n, config.hidden, config.num_actions, config.actor_scale)
    params["critic"] = _mlp_init(k_critic, n, config.hidden, 1, config.critic_scale)
    return params


def check_obs(obs: dict, config: PolicyConfig = PolicyConfig()) -> int:
    """Check a batched observation dict eagerly (also at trace time); return the batch size B.

    Expected (`PolicyConfig.obs_shapes`): attr f32[B, *attr_shape], expl f32[B, *expl_shape],
    obst f32[B, *obst_shape] (or image f32[B, *image_shape]), state f32[B, state_size].
    """
    expected = config.obs_shapes
    missing = set(expected) - set(obs)
    if missing:
        raise ValueError(f"obs is missing keys {sorted(missing)}; expected {sorted(expected)}")
    batch = None
    for name, shape in expected.items():
        got = tuple(jnp.shape(obs[name]))
        if len(got) != len(shape) + 1 or got[1:] != tuple(shape):
            raise ValueError(
                f"obs[{name!r}] must have shape [B, {', '.join(map(str, shape))}]"
                f" (batched), got {got}"
            )
        if batch is None:
            batch = got[0]
        elif got[0] != batch:
            raise ValueError(f"obs[{name!r}] has batch size {got[0]}, expected {batch}")
    assert batch is not None  # expected has "state" at least
    return batch


def encode(params: dict, obs: dict, config: PolicyConfig = PolicyConfig()) -> dict:
    """Per-block features of a batched observation dict.

    Returns {"attr": f32[B, map_features], "expl": f32[B, map_features],
    "obst": f32[B, obst_features] (or "image": f32[B, map_features]), "state": f32[B,
    state_size]} (config.compute_dtype); each block depends only on its own input.
    """
    check_obs(obs, config)
    dtype = jnp.dtype(config.compute_dtype)

    def cast(tree):
        return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32).astype(dtype), tree)

    feats = {}
    separate = ("obst",) if config.fuse_maps else config.inputs
    if config.fuse_maps:
        pair = ("attr", "expl")
        stacked = jax.tree.map(lambda *p: jnp.stack(p), *(params[n] for n in pair))
        maps_in = jnp.stack([jnp.asarray(obs[n], jnp.float32) for n in pair])
        apply = partial(_encoder_apply, strides=config.map_strides, impl=config.conv_impl)
        both = jax.vmap(apply)(cast(stacked), cast(maps_in))
        feats.update(zip(pair, both, strict=True))
    for name in separate:
        _, _, strides, _ = config.encoder_spec(name)
        feats[name] = _encoder_apply(cast(params[name]), cast(obs[name]), strides, config.conv_impl)
    feats["state"] = cast(obs["state"])
    return feats


def apply_policy(
    params: dict, obs: dict, config: PolicyConfig = PolicyConfig()
) -> tuple[jax.Array, jax.Array]:
    """Batched forward pass: obs dict (see `check_obs`) -> (logits f32[B, A], value f32[B]).

    Jit with config static: `jax.jit(apply_policy, static_argnames="config")`.
    """
    feats = encode(params, obs, config)
    x = jnp.concatenate([feats[name] for name in (*config.inputs, "state")], axis=-1)
    dtype = x.dtype
    heads = jax.tree.map(lambda p: p.astype(dtype), (params["actor"], params["critic"]))
    logits = _mlp_apply(heads[0], x).astype(jnp.float32)
    value = _mlp_apply(heads[1], x)[:, 0].astype(jnp.float32)
    return logits, value


def num_params(params: dict) -> int:
    """Total number of scalars in a parameter pytree."""
    return sum(math.prod(x.shape) for x in jax.tree_util.tree_leaves(params))


def save_policy(path, params, obs_stats, policy: PolicyConfig, normalize_obs: bool, **meta) -> Path:
    """The deployable part of a run (params + observation statistics, `ppo.checkpoint` format)
    that evaluation loads without rebuilding the training env's state. meta: JSON-able facts
    saved beside them (the run's update and configuration)."""
    return checkpoint.save(
        path,
        (params, obs_stats),
        {"policy": dataclasses.asdict(policy), "normalize_obs": normalize_obs, **meta},
    )


@functools.cache
def _saved_apply(policy: PolicyConfig, normalize_obs: bool) -> Callable:
    """apply(params, obs_stats, obs) of a saved policy; one function per configuration, so that
    policies of the same network share compiled code (`jax.tree_util.Partial` treedefs)."""

    def apply(params, obs_stats, obs):
        obs = normalize.normalize(obs_stats, obs) if normalize_obs else obs
        return apply_policy(params, obs, policy)

    return apply


def saved_config(meta: dict) -> PolicyConfig:
    """The `PolicyConfig` of a saved policy's meta (`load_policy`'s; JSON lists back to
    tuples, fields saved before they existed at their defaults)."""
    fields: dict[str, Any] = {
        name: tuple(v) if isinstance(v, list) else v for name, v in meta["policy"].items()
    }
    return PolicyConfig(**fields)


def load_policy(run_dir) -> tuple[Callable, dict]:
    """act(obs) -> (logits f32[B, A], value f32[B]) from `run_dir/policy.npz` (or a policy file
    itself), with the run's observation normalisation applied (as in training), and the saved
    meta. act is a `jax.tree_util.Partial` whose leaves are the parameters: pass it into jitted
    functions as an argument and policies of the same network compile once. A missing file or
    a file that is not a policy (e.g. a training checkpoint) is a clear error naming it."""
    path = Path(run_dir)
    path = path if path.suffix == ".npz" else path / "policy.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no trained policy (run train.py --out {path.parent})")
    meta = checkpoint.read_meta(path)
    if "policy" not in meta:
        raise ValueError(
            f"{path}: not a policy file (a training checkpoint?); pass the run directory, "
            "whose policy.npz holds the policy"
        )
    policy = saved_config(meta)
    example = {name: np.zeros(shape, np.float32) for name, shape in policy.obs_shapes.items()}
    like = (init_policy(jax.random.PRNGKey(0), policy), normalize.stats_init(example))
    (params, obs_stats), meta = checkpoint.load(path, like)
    return Partial(_saved_apply(policy, bool(meta["normalize_obs"])), params, obs_stats), meta
