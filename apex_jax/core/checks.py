"""Eager argument checks shared by the public kernels: a clear ValueError naming the argument
instead of a shape error deep inside a jitted function."""

from __future__ import annotations

import math
from collections.abc import Iterable

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core.geometry import Pose

__all__ = [
    "as_array",
    "bad_indices",
    "check_array",
    "check_choice",
    "check_fields",
    "check_finite",
    "check_ids",
    "check_key",
    "check_pose",
]

_KINDS = {
    "f": "a floating-point",
    "i": "an integer",
    "b": "a bool",
    "u8": "a uint8",
    "n": "a numeric (integer or floating-point)",
}


def _shape_text(shape: tuple) -> str:
    return (
        "("
        + ", ".join("N" if size is None else str(size) for size in shape)
        + ("," if len(shape) == 1 else "")
        + ")"
    )


def check_array(name: str, x, shape: tuple, kind: str) -> None:
    """Raise ValueError unless `x` is an array of `shape` (a None entry matches any size)
    whose dtype is of `kind`: "f" floating point, "i" integer, "b" bool, "u8" exactly uint8,
    "n" numeric (integer or floating point, not bool)."""
    if not hasattr(x, "shape") or not hasattr(x, "dtype"):
        raise ValueError(
            f"{name} must be an array of shape {_shape_text(shape)}, got {type(x).__name__}"
        )
    if len(x.shape) != len(shape) or any(
        want is not None and got != want for got, want in zip(x.shape, shape, strict=True)
    ):
        raise ValueError(f"{name} must have shape {_shape_text(shape)}, got {tuple(x.shape)}")
    floating, integer = jnp.issubdtype(x.dtype, jnp.floating), jnp.issubdtype(x.dtype, jnp.integer)
    ok = {
        "f": floating,
        "i": integer,
        "b": x.dtype == jnp.bool_,
        "u8": x.dtype == jnp.uint8,
        "n": floating or integer,
    }[kind]
    if not ok:
        raise ValueError(f"{name} must be {_KINDS[kind]} array, got dtype {x.dtype}")


def bad_indices(bad) -> str:
    """The indices where bool[N] `bad` is true, as text (the first ten, then the count)."""
    where = np.flatnonzero(np.asarray(bad))
    shown = ", ".join(str(i) for i in where[:10])
    return shown + (f", ... ({where.size} in all)" if where.size > 10 else "")


def check_finite(name: str, x, low: float | None = None, what: str = "entries") -> None:
    """Raise ValueError unless every value of the NumPy array `x` is finite (and >= `low`);
    the message lists the offending indices along the first axis, called `what`."""
    x = np.asarray(x)
    bad = ~np.isfinite(x)
    if low is not None:
        bad |= x < low
    if x.ndim > 1:
        bad = bad.reshape(x.shape[0], -1).any(axis=1)
    if np.any(bad):
        bound = "" if low is None else f" and >= {low:g}"
        raise ValueError(
            f"{name} must be finite{bound}; {what} {bad_indices(np.atleast_1d(bad))} are not"
        )


def check_choice(name: str, value, allowed) -> None:
    """Raise ValueError unless `value` is one of `allowed`."""
    if value not in tuple(allowed):
        raise ValueError(f"{name} must be one of {tuple(allowed)}, got {value!r}")


def check_fields(
    config, names: Iterable[str], low: float = 0.0, high: float = math.inf, *, above: bool = False
) -> None:
    """Raise ValueError unless every field in `names` of the dataclass `config` is a finite
    number in [low, high] (low itself excluded with `above`); the message names Class.field.
    For the range checks of the configuration dataclasses' `__post_init__`."""
    for name in names:
        value = getattr(config, name)
        in_range = (value > low if above else value >= low) and value <= high
        if not (math.isfinite(value) and in_range):
            bound = (
                f"in [{low:g}, {high:g}]"
                if math.isfinite(high)
                else f"finite and {'>' if above else '>='} {low:g}"
            )
            raise ValueError(f"{type(config).__name__}.{name} must be {bound}, got {value!r}")


def check_ids(name: str, ids, count: int, shape: tuple) -> np.ndarray:
    """`ids` as i32 NumPy of `shape`, or a ValueError unless they are integers in [0, count)."""
    ids = np.asarray(ids)
    check_array(name, ids, shape, "i")
    if ids.size and (ids.min() < 0 or ids.max() >= count):
        raise ValueError(f"{name} must be in [0, {count}), got {ids}")
    return ids.astype(np.int32)


def as_array(x):
    """`x` unchanged if it is a jax.Array, else as a NumPy array (shape and dtype to check)."""
    return x if isinstance(x, jax.Array) else np.asarray(x)


def check_key(name: str, key) -> None:
    """Raise ValueError unless `key` is None or one PRNG key (a typed key array of shape () or a
    raw uint32[2] key; under vmap, one per example)."""
    if key is None:
        return
    if not hasattr(key, "shape") or not hasattr(key, "dtype"):
        raise ValueError(
            f"{name} must be a PRNG key (jax.random.key / PRNGKey) or None, "
            f"got {type(key).__name__}"
        )
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):  # jax.dtypes.issubdtype is not exported
        if tuple(key.shape) != ():
            raise ValueError(
                f"{name} must be a single PRNG key (vmap for batches), got shape {tuple(key.shape)}"
            )
    elif key.dtype != jnp.uint32 or tuple(key.shape) != (2,):
        raise ValueError(
            f"{name} must be a PRNG key: a typed key or uint32[2], got "
            f"dtype {key.dtype} shape {tuple(key.shape)}"
        )


def check_pose(name: str, pose, batch: tuple = ()) -> None:
    """Raise ValueError unless `pose` is a `geometry.Pose` whose position is floating point of
    shape (*batch, 3) and whose yaw and pitch are floating point of shape batch."""
    if not isinstance(pose, Pose):
        raise ValueError(f"{name} must be a geometry.Pose (see geometry.make_pose)")
    for field, shape in (("position", (*batch, 3)), ("yaw", batch), ("pitch", batch)):
        check_array(f"{name}.{field}", as_array(getattr(pose, field)), shape, "f")
