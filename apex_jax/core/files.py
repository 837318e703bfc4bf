"""Files written whole or not at all, for folders that several processes may share, and the
lock that keeps a second writer out of a folder."""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["InUseError", "exclusive_lock", "remove_stale_temporaries", "write_atomic"]


class InUseError(RuntimeError):
    """Another process holds the lock (`exclusive_lock`)."""


def write_atomic(path: Path, write: Callable[[IO[Any]], object], mode: str = "wb") -> Path:
    """Call write(file) on a temporary file beside `path` (opened with `mode`), then rename it
    over `path`: readers see the old file or the whole new one, never a part, also when the
    writer is killed. The temporary file is removed if `write` fails (a killed writer leaves
    it: `remove_stale_temporaries`). Creates the parent folder. (Not synced to disk: whole
    against a dying process, not against a power cut.)"""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as handle:
            write(handle)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


_TEMPORARY_TAIL = re.compile(r"[a-z0-9_]{8}\.tmp")
"""What `tempfile.mkstemp(prefix=name, suffix=".tmp")` appends to name: CPython's 8 random
characters of a-z, 0-9 and _, then the suffix."""


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Delete the temporary files that writers killed mid-write left beside `path`
    (`write_atomic`'s and `ppo.checkpoint.save`'s: `path`'s name, 8 random characters, ".tmp";
    plain files only, so another target whose name starts with this one keeps its own); returns
    them, sorted. Call it only while no other writer of `path` can run (under
    `exclusive_lock`)."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    stale = sorted(
        entry
        for entry in path.parent.iterdir()
        if entry.name.startswith(path.name)
        and _TEMPORARY_TAIL.fullmatch(entry.name[len(path.name) :])
        and entry.is_file()
    )
    for leftover in stale:
        leftover.unlink(missing_ok=True)
    return stale


@contextlib.contextmanager
def exclusive_lock(path: Path, what: str) -> Iterator[None]:
    """Hold an exclusive `fcntl.flock` on `path` (created, with its folder) while the block
    runs; raises `InUseError` naming `what` and the holder's pid when another process holds
    it. The kernel releases a flock when its holder's file closes, and so when the holder
    dies, even by SIGKILL: a killed run leaves no stale lock. The file stays (deleting it would
    let a third process lock a new file while a second still holds the old one)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            raise InUseError(
                f"{what} is in use by another process (pid {holder}; lock file {path})"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)
