"""Minimal neural-network layers as init/apply pairs over plain pytrees.

Conventions:
    dense kernel  w: f32[in, out],            bias b: f32[out]
    conv kernel   w: f32[kh, kw, cin, cout] (HWIO), bias b: f32[cout]
    conv inputs/outputs are NCHW: f32[B, C, H, W] (or unbatched f32[C, H, W]).
Initialisation follows PPO practice (PureJaxRL / SB3): orthogonal kernels, zero biases.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp

__all__ = [
    "CONV_IMPLS",
    "SQRT2",
    "conv",
    "conv_init",
    "conv_out_size",
    "dense",
    "dense_init",
    "orthogonal",
    "relu",
    "tanh",
]

SQRT2 = math.sqrt(2.0)


def orthogonal(
    key: jax.Array, shape: Sequence[int], scale: float = 1.0, dtype=jnp.float32
) -> jax.Array:
    """Orthogonal initialiser (QR of a Gaussian matrix, sign-corrected; Saxe et al. 2014).

    The kernel is viewed as a matrix f32[prod(shape[:-1]), shape[-1]] (dense [in, out]; conv
    [kh, kw, cin, cout] -> [kh*kw*cin, cout]). If it is tall or square the columns are
    orthonormal (W^T W = scale^2 I), if it is wide the rows are (W W^T = scale^2 I).
    Returns f32[*shape].
    """
    shape = tuple(int(s) for s in shape)
    if len(shape) < 2:
        raise ValueError(f"orthogonal needs a kernel of rank >= 2, got shape {shape}")
    n_rows, n_cols = math.prod(shape[:-1]), shape[-1]
    big, small = max(n_rows, n_cols), min(n_rows, n_cols)
    a = jax.random.normal(key, (big, small), jnp.float32)
    q, r = jnp.linalg.qr(a)  # q: [big, small], orthonormal columns
    q = q * jnp.sign(jnp.diagonal(r))[None, :]  # make the distribution uniform (Haar)
    if n_rows < n_cols:
        q = q.T
    return (scale * q).reshape(shape).astype(dtype)


def dense_init(key: jax.Array, n_in: int, n_out: int, scale: float = SQRT2) -> dict:
    """Dense layer parameters {"w": f32[n_in, n_out] orthogonal(scale), "b": f32[n_out] zeros}."""
    return {"w": orthogonal(key, (n_in, n_out), scale), "b": jnp.zeros((n_out,), jnp.float32)}


def dense(params: dict, x: jax.Array) -> jax.Array:
    """Affine map: x f32[..., n_in] -> f32[..., n_out] = x @ w + b."""
    return x @ params["w"] + params["b"]


def conv_init(key: jax.Array, c_in: int, c_out: int, kernel: int = 3, scale: float = SQRT2) -> dict:
    """Conv parameters {"w": f32[kernel, kernel, c_in, c_out] (HWIO), "b": f32[c_out] zeros}.

    The kernel is orthogonal as the matrix [kernel*kernel*c_in, c_out].
    """
    return {
        "w": orthogonal(key, (kernel, kernel, c_in, c_out), scale),
        "b": jnp.zeros((c_out,), jnp.float32),
    }


CONV_IMPLS = ("auto", "xla", "im2col")


def conv(
    params: dict, x: jax.Array, stride: int = 1, padding: str = "SAME", impl: str = "auto"
) -> jax.Array:
    """2-D cross-correlation (no kernel flip) plus bias on NCHW inputs.

    x: f32[B, C_in, H, W] or unbatched f32[C_in, H, W].
    Returns f32[B, C_out, H', W'] (or f32[C_out, H', W']), with H' = ceil(H / stride) for
    "SAME" (XLA/TensorFlow padding: the odd extra pad goes after) and
    H' = floor((H - k) / stride) + 1 for "VALID".

    impl: "xla" (`lax.conv_general_dilated`), "im2col" (k*k strided slices contracted with the
    kernel in one einsum) or "auto" (im2col on CPU, xla elsewhere). Same result either way; on
    XLA:CPU a convolution inside a while loop (PPO's scans) ran 11x slower than at top level in
    our measurement, while the einsum form runs at full speed there.
    """
    if impl not in CONV_IMPLS:
        raise ValueError(f"impl must be one of {CONV_IMPLS}, got {impl!r}")
    unbatched = x.ndim == 3
    if unbatched:
        x = x[None]
    if x.ndim != 4:
        raise ValueError(f"conv expects x of shape [B, C, H, W] or [C, H, W], got {x.shape}")
    if impl == "auto":
        impl = "im2col" if jax.default_backend() == "cpu" else "xla"
    if impl == "xla":
        y = jax.lax.conv_general_dilated(
            x,
            params["w"],
            window_strides=(stride, stride),
            padding=padding,
            dimension_numbers=("NCHW", "HWIO", "NCHW"),
        )
    else:
        y = _conv_im2col(x, params["w"], stride, padding)
    y = y + params["b"][None, :, None, None]
    return y[0] if unbatched else y


def _conv_im2col(x: jax.Array, w: jax.Array, stride: int, padding: str) -> jax.Array:
    kernel = w.shape[0]
    out_h, out_w = (conv_out_size(n, kernel, stride, padding) for n in x.shape[2:])
    if padding == "SAME":  # XLA's split: the odd extra pad goes after
        pad_h, pad_w = (
            max((o - 1) * stride + kernel - n, 0)
            for o, n in zip((out_h, out_w), x.shape[2:], strict=True)
        )
        x = jnp.pad(
            x, ((0, 0), (0, 0), (pad_h // 2, pad_h - pad_h // 2), (pad_w // 2, pad_w - pad_w // 2))
        )
    patches = jnp.stack(
        [
            x[
                :,
                :,
                i : i + (out_h - 1) * stride + 1 : stride,
                j : j + (out_w - 1) * stride + 1 : stride,
            ]
            for i in range(kernel)
            for j in range(kernel)
        ],
        axis=2,
    )
    return jnp.einsum("bckhw,kco->bohw", patches, w.reshape(kernel * kernel, *w.shape[2:]))


def conv_out_size(size: int, kernel: int, stride: int, padding: str = "SAME") -> int:
    """Spatial output size of `conv` along one axis."""
    if padding == "SAME":
        return -(-size // stride)
    if padding == "VALID":
        return (size - kernel) // stride + 1
    raise ValueError(f"padding must be 'SAME' or 'VALID', got {padding!r}")


def relu(x: jax.Array) -> jax.Array:
    """max(x, 0), elementwise (any shape)."""
    return jax.nn.relu(x)


def tanh(x: jax.Array) -> jax.Array:
    """tanh(x), elementwise (any shape)."""
    return jnp.tanh(x)
