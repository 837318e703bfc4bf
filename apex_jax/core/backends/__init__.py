"""Optional fast kernels behind the pure-JAX functions (held to them by the tests)."""
