"""Checkpoints of a whole training state (params, Adam, normalisers, env state, RNG, counters)
plus JSON metadata (config, stage, step), saved atomically: written to a temporary file in the
same folder, then renamed over the old one, so a crash never leaves a half-written checkpoint.

The state is any pytree; loading needs a template of the same structure (e.g. `init(key)`), and
a checkpoint whose structure, shapes or dtypes differ gives a clear error, as does a corrupt file.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

__all__ = ["FORMAT_VERSION", "BackgroundWriter", "load", "read_meta", "save"]

FORMAT_VERSION = 1


def save(path, state: Any, meta: dict | None = None) -> Path:
    """Write `state` (a pytree of arrays) and `meta` (JSON-serialisable) to `path` (.npz)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    leaves, treedef = jax.tree.flatten(state)
    arrays = {f"leaf_{i:05d}": np.asarray(leaf) for i, leaf in enumerate(leaves)}
    header = {
        "version": FORMAT_VERSION,
        "treedef": str(treedef),
        "num_leaves": len(leaves),
        "meta": meta or {},
    }
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            # numpy's stub lets **arrays bind allow_pickle; the keys are all leaf_NNNNN
            np.savez(handle, header=np.asarray(json.dumps(header)), **arrays)  # pyright: ignore[reportArgumentType]
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_meta(path) -> dict:
    """The JSON metadata of a checkpoint, without reading its arrays (clear errors as `load`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint")
    try:
        with np.load(path) as data:
            return json.loads(str(data["header"]))["meta"]
    except Exception as error:
        raise ValueError(f"{path}: corrupt or unreadable checkpoint ({error})") from error


def load(path, like: Any) -> tuple[Any, dict]:
    """Read a checkpoint into the structure of `like`; returns (state, meta)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint")
    try:
        with np.load(path) as data:
            header = json.loads(str(data["header"]))
            arrays = [data[f"leaf_{i:05d}"] for i in range(header["num_leaves"])]
    except Exception as error:
        raise ValueError(f"{path}: corrupt or unreadable checkpoint ({error})") from error
    if header.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: checkpoint format {header.get('version')}, expected {FORMAT_VERSION}"
        )
    leaves, treedef = jax.tree.flatten(like)
    if header["treedef"] != str(treedef) or len(arrays) != len(leaves):
        raise ValueError(
            f"{path}: checkpoint structure differs from this run's training state "
            "(another config or code version?)"
        )
    for i, (saved, current) in enumerate(zip(arrays, leaves, strict=True)):
        if saved.shape != np.shape(current) or saved.dtype != np.asarray(current).dtype:
            raise ValueError(
                f"{path}: leaf {i} is {saved.dtype}{list(saved.shape)}, this run "
                f"expects {np.asarray(current).dtype}{list(np.shape(current))}"
            )
    return jax.tree.unflatten(treedef, [jax.numpy.asarray(a) for a in arrays]), header["meta"]


class BackgroundWriter:
    """Runs writes one at a time in a background thread, so that training goes on while a
    checkpoint is written (the caller copies the state to host memory first: the write must
    not read device buffers that later updates replace).

    submit(write) waits for the previous write, then starts `write`; wait() waits for the last
    one. A write that raised re-raises from the next submit() or wait(); close() waits without
    raising (for a `finally` whose own error should win)."""

    def __init__(self):
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def _run(self, write: Callable[[], Any]) -> None:
        try:
            write()
        except BaseException as error:  # handed to the training thread by wait()
            self._error = error

    def close(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def wait(self) -> None:
        self.close()
        error, self._error = self._error, None
        if error is not None:
            raise error

    def submit(self, write: Callable[[], Any]) -> None:
        self.wait()
        self._thread = threading.Thread(target=self._run, args=(write,), name="checkpoint")
        self._thread.start()
