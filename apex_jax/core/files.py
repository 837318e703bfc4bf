"""Files written whole or not at all, for folders that several processes may share."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

__all__ = ["write_atomic"]


def write_atomic(path: Path, write: Callable[[IO[Any]], object], mode: str = "wb") -> Path:
    """Call write(file) on a temporary file beside `path` (opened with `mode`), then rename it
    over `path`: readers see the old file or the whole new one, never a part. The temporary file
    is removed if `write` fails. Creates the parent folder."""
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
