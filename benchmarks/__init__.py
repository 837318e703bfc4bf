"""Benchmarks of apex_jax (run as `python -m benchmarks.X` from the checkout root)."""
