"""Shared by the benchmarks: timing (the first, compiling call apart, then the median) and
where a result file goes by default."""

from __future__ import annotations

import re
import time
from pathlib import Path

import jax
import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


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


def result_path(name: str) -> Path:
    """benchmarks/results/<name>-<device>.json, the device kind as a lowercase slug."""
    slug = re.sub(r"[^a-z0-9]+", "-", jax.devices()[0].device_kind.lower()).strip("-")
    return RESULTS / f"{name}-{slug}.json"
