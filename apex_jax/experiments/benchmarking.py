"""What the benchmarks (`python -m benchmarks.X` in a checkout) share: timing that threads state
through a loop, one provenance record for every result file, and where result files go.

It lives in the package, not in benchmarks/, so that a benchmark runs the same whether started as
`python -m benchmarks.X` or as `python benchmarks/X.py` (which does not put the checkout's root on
sys.path) with nothing but `pip install -e .`.
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.metadata
import importlib.util
import platform
import re
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

__all__ = ["REPO_ROOT", "RESULTS", "SCRATCH", "provenance", "result_path", "time_steps", "Timing"]

# The checkout this module was imported from (benchmarks need an editable install or PYTHONPATH).
REPO_ROOT = Path(__file__).resolve().parents[2]
RESULTS = REPO_ROOT / "benchmarks" / "results"
"""Where committed results live: pass `--out` there to replace one (the default is `SCRATCH`)."""
SCRATCH = REPO_ROOT / "runs" / "benchmarks"
"""Where a benchmark writes by default: ignored by git, so a run never overwrites a committed
result."""


class Timing(NamedTuple):
    """compile_s: the first call (compile + run); median_s: median of `times`, the later calls."""

    compile_s: float
    median_s: float
    times: list[float]


def time_steps(step: Callable[[Any], Any], state: Any, repeats: int) -> tuple[Timing, Any]:
    """Time `repeats` + 1 calls of step(state) -> state, each fed the previous call's output.

    Threading the output back in makes donated buffers and accumulating maps behave as in a real
    loop; work with constant arguments is `lambda _: fn(*args)`. Each call is waited for with
    `jax.block_until_ready` (NumPy steps pass through it unchanged). The first call, which
    compiles, is timed apart. Returns the timing and the last call's output.
    """
    start = time.perf_counter()
    state = jax.block_until_ready(step(state))
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        state = jax.block_until_ready(step(state))
        times.append(time.perf_counter() - start)
    return Timing(compile_s, float(np.median(times)), times), state


def _jsonable(value: Any) -> Any:
    """`value` as JSON values: dataclasses as dicts, tuples as lists, paths as strings."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


def _version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def _git_commit() -> str | None:
    """HEAD of the checkout, or None outside a git checkout or without git."""
    try:
        run = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return run.stdout.strip() or None


def provenance(config: Any = None, **extra: Any) -> dict:
    """The header of every result file: device, library versions, command, time and commit.

    Keys: device (kind of the first device), platform, device_count, jax_version,
    jaxlib_version, numpy_version, warp_version (None when warp-lang is not installed), python,
    command (as typed: `python -m benchmarks.X ...` or `python benchmarks/X.py ...`), utc,
    git_commit (None when unknown) and config (what configured the run: a dataclass, or dicts
    and lists of them, as nested JSON values with tuples as lists). `extra` keys follow them,
    JSON-ready likewise.
    """
    device = jax.devices()[0]
    return {
        "device": device.device_kind,
        "platform": device.platform,
        "device_count": jax.device_count(),
        "jax_version": jax.__version__,
        "jaxlib_version": _version("jaxlib"),
        "numpy_version": np.__version__,
        "warp_version": _version("warp-lang"),
        "python": platform.python_version(),
        # orig_argv keeps `-m module`, which sys.argv replaces by the module's path.
        "command": shlex.join(["python", *sys.orig_argv[1:]]),
        "utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "git_commit": _git_commit(),
        "config": _jsonable(config),
        **_jsonable(extra),
    }


def result_path(name: str, folder: Path = SCRATCH) -> Path:
    """folder/<name>-<device>.json (default runs/benchmarks/, ignored by git), the device kind
    as a lowercase slug."""
    slug = re.sub(r"[^a-z0-9]+", "-", jax.devices()[0].device_kind.lower()).strip("-")
    return folder / f"{name}-{slug}.json"
