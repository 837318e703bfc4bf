"""Shared test setup: import paths, float32 JAX, and the hypothesis profile."""

from __future__ import annotations

import sys
from pathlib import Path

import jax
from hypothesis import HealthCheck, settings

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
