"""The shared memory of the asynchronous framework (paper sec. 3.6): one writer publishes
versions, any number of readers take the newest.

A version is an immutable snapshot: JAX arrays are immutable, and NumPy arrays are made
read-only on publish, so a writer can never change a version a reader holds. Publishing swaps
one reference (atomic in CPython), so a reader always gets a complete version, never waits on
the writer, and nothing is copied or pickled: the maps stay where they are (on the device for
JAX arrays). Threads, not processes: the map updates are JAX calls that release the GIL.
"""

from __future__ import annotations

import dataclasses
import threading
from typing import Generic, TypeVar

import jax
import numpy as np

__all__ = ["Latest", "Version"]

T = TypeVar("T")


@dataclasses.dataclass(frozen=True)
class Version(Generic[T]):
    """number: 0 for the initial value, then 1, 2, ... per publish. value: the snapshot.
    stamp: what the writer attached (e.g. the frame index the maps include)."""

    number: int
    value: T
    stamp: object = None


def _freeze(leaf):
    if isinstance(leaf, np.ndarray):
        leaf.setflags(write=False)
    return leaf


class Latest(Generic[T]):
    """Single-writer, many-reader holder of the newest `Version`.

    `publish` may be called from one thread only (the first that calls it; another raises
    RuntimeError): the maps have one owner, as in algorithm 1 where only the map-updating
    process writes the attraction and exploration maps. `latest` is wait-free."""

    def __init__(self, initial: T, stamp: object = None):
        jax.tree.map(_freeze, initial)
        self._current: Version[T] = Version(0, initial, stamp)
        self._writer: int | None = None

    def publish(self, value: T, stamp: object = None) -> int:
        """Make `value` (a pytree; NumPy leaves become read-only) the newest version; returns
        its number."""
        me = threading.get_ident()
        if self._writer is None:
            self._writer = me
        elif self._writer != me:
            raise RuntimeError("Latest has one writer; publish was called from another thread")
        jax.tree.map(_freeze, value)
        version = Version(self._current.number + 1, value, stamp)
        self._current = version
        return version.number

    def latest(self) -> Version[T]:
        """The newest complete version (wait-free)."""
        return self._current
