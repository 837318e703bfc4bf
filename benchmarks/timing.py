"""Timing shared by the benchmarks: the first (compiling) call apart, then the median."""

from __future__ import annotations

import time

import jax
import numpy as np


def time_call(fn, args, repeats: int) -> tuple[float, float]:
    """(compile + first run seconds, median seconds of `repeats` further runs) of fn(*args),
    each run waited for with `block_until_ready`."""
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return first, float(np.median(times))
