"""Eager argument checks shared by the public kernels: a clear ValueError naming the argument
instead of a shape error deep inside a jitted function."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core.geometry import Pose

_KINDS = {"f": "a floating-point", "i": "an integer", "b": "a bool", "u8": "a uint8"}


def check_array(name: str, x, shape: tuple, kind: str) -> None:
    """Raise ValueError unless `x` is an array of exactly `shape` whose dtype is of `kind`:
    "f" floating point, "i" integer, "b" bool, "u8" exactly uint8."""
    if not hasattr(x, "shape") or not hasattr(x, "dtype"):
        raise ValueError(f"{name} must be an array of shape {shape}, got {type(x).__name__}")
    if tuple(x.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(x.shape)}")
    ok = {"f": jnp.issubdtype(x.dtype, jnp.floating), "i": jnp.issubdtype(x.dtype, jnp.integer),
          "b": x.dtype == jnp.bool_, "u8": x.dtype == jnp.uint8}[kind]
    if not ok:
        raise ValueError(f"{name} must be {_KINDS[kind]} array, got dtype {x.dtype}")


def as_array(x):
    """`x` unchanged if it is a jax.Array, else as a NumPy array (shape and dtype to check)."""
    return x if isinstance(x, jax.Array) else np.asarray(x)


def check_key(name: str, key) -> None:
    """Raise ValueError unless `key` is None or one PRNG key (a typed key array of shape () or a
    raw uint32[2] key; under vmap, one per example)."""
    if key is None:
        return
    if not hasattr(key, "shape") or not hasattr(key, "dtype"):
        raise ValueError(f"{name} must be a PRNG key (jax.random.key / PRNGKey) or None, "
                         f"got {type(key).__name__}")
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        if tuple(key.shape) != ():
            raise ValueError(f"{name} must be a single PRNG key (vmap for batches), "
                             f"got shape {tuple(key.shape)}")
    elif key.dtype != jnp.uint32 or tuple(key.shape) != (2,):
        raise ValueError(f"{name} must be a PRNG key: a typed key or uint32[2], got "
                         f"dtype {key.dtype} shape {tuple(key.shape)}")


def check_pose(name: str, pose, batch: tuple = ()) -> None:
    """Raise ValueError unless `pose` is a `geometry.Pose` whose position is floating point of
    shape (*batch, 3) and whose yaw and pitch are floating point of shape batch."""
    if not isinstance(pose, Pose):
        raise ValueError(f"{name} must be a geometry.Pose (see geometry.make_pose)")
    for field, shape in (("position", (*batch, 3)), ("yaw", batch), ("pitch", batch)):
        check_array(f"{name}.{field}", as_array(getattr(pose, field)), shape, "f")
