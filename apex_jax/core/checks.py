"""Eager argument checks shared by the public kernels: a clear ValueError naming the argument
instead of a shape error deep inside a jitted function."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_KINDS = {"f": "a floating-point", "i": "an integer", "b": "a bool"}


def check_array(name: str, x, shape: tuple, kind: str) -> None:
    """Raise ValueError unless `x` is an array of exactly `shape` whose dtype is of `kind`:
    "f" floating point, "i" integer, "b" bool."""
    if not hasattr(x, "shape") or not hasattr(x, "dtype"):
        raise ValueError(f"{name} must be an array of shape {shape}, got {type(x).__name__}")
    if tuple(x.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(x.shape)}")
    ok = {"f": jnp.issubdtype(x.dtype, jnp.floating), "i": jnp.issubdtype(x.dtype, jnp.integer),
          "b": x.dtype == jnp.bool_}[kind]
    if not ok:
        raise ValueError(f"{name} must be {_KINDS[kind]} array, got dtype {x.dtype}")


def as_array(x):
    """`x` unchanged if it is a jax.Array, else as a NumPy array (shape and dtype to check)."""
    return x if isinstance(x, jax.Array) else np.asarray(x)
