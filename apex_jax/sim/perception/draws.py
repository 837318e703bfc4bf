"""Random draws shared by the simulated perception models.

Every model draws its uniforms in one call per key (`uniform_blocks`: compile time grows with the
number of random calls), per-object and per-pixel draws by integer hashing (`hashed_uniform`),
and normals by Box-Muller. `score_noise` is the noise both text-scoring models (CAP's relevance
scores, GD's text scores) add to a score's centre: a persistent per-identity offset (drawn once
an episode: POPE (Li et al., 2023) finds hallucinations tied to image content, i.e. repeatable),
a per-frame jitter, and a confusion flag of each kind.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp


def uniform_blocks(key: jax.Array, tag: int, shapes: list[tuple[int, ...]]) -> list[jax.Array]:
    """Uniforms f32 in [0, 1), one array per shape, from disjoint slices of ONE draw from
    fold_in(key, tag). The tag decorrelates modules given the same key; one draw (two threefry
    calls in all) keeps compile time low, which is dominated by the number of random calls."""
    sizes = [math.prod(shape) for shape in shapes]
    flat = jax.random.uniform(jax.random.fold_in(key, tag), (sum(sizes),))
    out, start = [], 0
    for shape, size in zip(shapes, sizes, strict=True):
        out.append(flat[start : start + size].reshape(shape))
        start += size
    return out


def _fmix32(x: jax.Array) -> jax.Array:
    """MurmurHash3's 32-bit finaliser (uint32 arithmetic wraps): a full-avalanche bijection."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x85EBCA6B)
    x = x ^ (x >> 13)
    x = x * jnp.uint32(0xC2B2AE35)
    return x ^ (x >> 16)


def hashed_uniform(seed: jax.Array, ids: jax.Array) -> jax.Array:
    """U[0, 1) f32[...] per integer id, a pure function of (seed, id): every pixel of an object
    gets the same value without a random table over all ids. seed: f32[2] uniforms (a 32-bit
    seed from two 16-bit halves); ids: non-negative integer [...]."""
    halves = jnp.floor(seed * 65536.0).astype(jnp.uint32)
    key = (halves[0] << 16) | halves[1]
    h = _fmix32(_fmix32(ids.astype(jnp.uint32) + jnp.uint32(0x9E3779B9)) ^ key)
    return (h >> 8).astype(jnp.float32) * (1.0 / (1 << 24))


def box_muller(u1: jax.Array, u2: jax.Array) -> jax.Array:
    """Standard normals from two independent U[0, 1) arrays (Box-Muller; log1p(-u1) is finite
    because 1 - u1 > 0)."""
    return jnp.sqrt(-2.0 * jnp.log1p(-u1)) * jnp.cos(2.0 * math.pi * u2)


def score_noise(
    parts: Sequence[tuple[jax.Array | None, float, jax.typing.ArrayLike]], flag_row: int
) -> tuple[jax.Array, jax.Array]:
    """Offset and confusion flag of text-like scores, summed over noise parts (persistent, then
    per frame). Each part is (u, std, p): u f32[R, ...] uniforms (rows 0 and 1 give a normal, row
    `flag_row` the flag) or None (that part off), std the normal's standard deviation, p the
    flag's probability (scalar or broadcasting to u[0]). Returns (sum of std * normal, OR of the
    parts' u[flag_row] < p), shaped as u[0]; (0., False) scalars when every part is off."""
    offset, fired = jnp.zeros(()), jnp.zeros((), bool)
    for u, std, p in parts:
        if u is None:
            continue
        offset = offset + std * box_muller(u[0], u[1])
        fired = fired | (u[flag_row] < p)
    return offset, fired


__all__ = ["box_muller", "hashed_uniform", "score_noise", "uniform_blocks"]
