"""Warp kernels behind the JAX functions: `warp_raycast` (`raycast.mark_frame`: what a frame
marks in the map grid), `warp_render` (`sim.render`'s march) and `warp_observe` (the two in one
pass over a frame's rays, `sim.observe`).

Importing a backend module initialises Warp quietly (`init_warp`); `jax_launcher` wraps a kernel
for `jax.jit`.
"""

from __future__ import annotations

import functools
import inspect
import itertools
import os
import shutil
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import jax
import warp as wp

__all__ = ["init_warp", "jax_launcher"]


def _has_nvidia_driver() -> bool:
    return os.path.exists("/proc/driver/nvidia") or shutil.which("nvidia-smi") is not None


def init_warp() -> None:
    """Initialise Warp without its greeting and, on a machine with no NVIDIA driver, without the
    "could not find the CUDA driver" line its native library writes to stderr (expected on a
    CPU-only machine: the kernels run on the CPU). Idempotent."""
    if hasattr(wp, "LOG_WARNING"):
        wp.config.log_level = wp.LOG_WARNING
    else:  # Warp before 1.10
        wp.config.quiet = True  # pyright: ignore[reportAttributeAccessIssue]
    if _has_nvidia_driver():
        wp.init()
        return
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


_CPU_THREADS = (
    len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
)


@functools.cache
def _cpu_pool() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(_CPU_THREADS, thread_name_prefix="warp-cpu-launch")


def _threaded_cpu_callable(
    kernel, num_outputs: int, in_out_argnames: tuple, shared: tuple, dims_from: str
):
    """`wp.jax_callable` that launches `kernel` in slices of its first (environment) launch
    dimension, one slice per CPU thread: Warp runs one CPU launch serially on one core.

    Every array argument except those named in `shared` is sliced along its first axis, so each
    slice's environments write only their own rows (the kernels' atomics are not atomic across
    CPU threads; rows are never shared). The launch has the shape of argument `dims_from`
    (environments, rays), vmapped axes folded into the first (as `jax_callable` does)."""
    signature = inspect.signature(kernel.func)
    params = list(signature.parameters.values())

    def launch(*args):
        bound = dict(zip((p.name for p in params), args, strict=True))
        # Array arguments by their values: the kernels' annotations may be unresolved strings.
        sliced = {name for name, x in bound.items() if isinstance(x, wp.array)} - set(shared)
        envs, rays = bound[dims_from].shape
        pieces = max(1, min(envs, _CPU_THREADS))
        bounds = [envs * i // pieces for i in range(pieces + 1)]
        # Loaded here, once, so that the threads never race to load the module themselves.
        wp.load_module(kernel.module, device="cpu")

        def run(lo: int, hi: int) -> None:
            piece = [bound[p.name][lo:hi] if p.name in sliced else bound[p.name] for p in params]
            wp.launch(kernel, dim=(hi - lo, rays), inputs=piece, device="cpu")

        futures = [_cpu_pool().submit(run, lo, hi) for lo, hi in itertools.pairwise(bounds)]
        for future in futures:
            future.result()

    launch.__signature__ = signature  # pyright: ignore[reportFunctionMemberAccess]
    launch.__annotations__ = {p.name: p.annotation for p in params} | {"return": None}
    return wp.jax_callable(launch, num_outputs=num_outputs, in_out_argnames=list(in_out_argnames))


def jax_launcher(
    kernel,
    *,
    num_outputs: int,
    dims_from: str,
    in_out_argnames: tuple = (),
    shared: tuple = (),
    threaded: bool | None = None,
) -> Any:
    """A `jax.jit`-able call of a Warp kernel launched over (environments, rays): called as
    f(*kernel_args, dims=(envs, rays)) (dims None: the shape of the first array argument), it
    returns the kernel's outputs (in-out arrays included).

    On a GPU this is `wp.jax_kernel`. On the CPU, where Warp runs a launch serially on one core,
    the environments are split over the CPU's threads (`shared`: array arguments every slice
    reads whole, such as a scene stack; `dims_from`: the argument shaped like the launch); the
    outputs are the same, each environment computed by the same code in one thread. threaded:
    force either form (None: threaded exactly when JAX's default backend is the CPU)."""
    if threaded if threaded is not None else jax.default_backend() == "cpu":
        call = _threaded_cpu_callable(kernel, num_outputs, in_out_argnames, shared, dims_from)
        pure_outputs = num_outputs - len(in_out_argnames)
        return lambda *args, dims=None: call(*args, output_dims=dims if pure_outputs else None)
    call = wp.jax_kernel(kernel, num_outputs=num_outputs, in_out_argnames=list(in_out_argnames))
    return lambda *args, dims=None: call(*args, launch_dims=dims)
