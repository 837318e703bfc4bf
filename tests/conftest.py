"""Shared test setup: import paths, float32 JAX, the hypothesis profile, the `slow` marker, the
tiny on-disk dataset fixtures, a compilation cache of the session's own (train.py and eval.py
turn JAX's persistent cache on; tests must not fill the user's), and XLA's quick CPU compiles."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

# Tests are compile-bound (tiny shapes, hundreds of programs): XLA's CPU backend without LLVM's
# optimisation passes compiles them about a quarter faster. Set before JAX starts; subprocesses
# (the four-device tests) inherit it.
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = " ".join(
        [os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0"]
    ).strip()
os.environ["APEX_JAX_COMPILE_CACHE"] = tempfile.mkdtemp(prefix="apex-jax-test-cache-")
os.environ["APEX_JAX_ACCEL_CACHE"] = tempfile.mkdtemp(prefix="apex-jax-test-accel-")

import jax  # noqa: E402  (after the cache directory is chosen)
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

_TESTS = Path(__file__).resolve().parent
for _path in (_TESTS, _TESTS.parent):  # `import reference` and `import apex_jax` without install
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

# The implementation is float32 throughout; the references are float64 NumPy.
jax.config.update("jax_enable_x64", False)

# JAX calls are slow to start (tracing), so no per-example deadline; keep the health check on
# data generation but allow the slow first example.
settings.register_profile(
    "apex", deadline=None, suppress_health_check=[HealthCheck.too_slow], print_blob=True
)
settings.load_profile("apex")


@pytest.fixture(scope="session")
def tiny_dir(tmp_path_factory) -> Path:
    """A dataset directory of `tiny.TINY` (no offline maps), built once per test session (per
    xdist worker). Read-only: a test that adds files copies it first."""
    from tiny import TINY, small_dataset

    from apex_jax.sim.tasks import save_dataset

    path = tmp_path_factory.mktemp("tiny") / "data"
    save_dataset(small_dataset(**TINY), path)
    return path


@pytest.fixture(scope="module")
def trainable_dir(tiny_dir, tmp_path_factory) -> Path:
    """A copy of `tiny_dir` with random offline attraction maps for its training tasks: what
    training (offline attraction) needs. Built once per test module."""
    import shutil

    import numpy as np

    from apex_jax.core.geometry import GridSpec
    from apex_jax.sim import offline
    from apex_jax.sim.tasks import load_dataset

    path = tmp_path_factory.mktemp("trainable") / "data"
    shutil.copytree(tiny_dir, path)
    rng = np.random.default_rng(0)
    attr = rng.uniform(0.1, 1.0, (load_dataset(path).train_tasks.num_tasks, *GridSpec().shape))
    offline.save_offline_maps(path, "train", attr, offline.CoverageConfig())
    return path
