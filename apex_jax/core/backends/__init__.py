"""Warp kernels behind the JAX functions (`raycast.visible_mask`, `render`'s march).

Importing a backend module initialises Warp quietly (`init_warp`).
"""

from __future__ import annotations

import os
import shutil

import warp as wp

__all__ = ["init_warp"]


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
