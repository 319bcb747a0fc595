"""Atomic file writes: write to a temporary file in the target's folder, then rename it onto the target."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[str]:
    """Yield a temporary path beside `path`; on a clean exit it replaces `path`, on an error it is removed.

    A reader therefore sees the old file or the whole new one, never a partial write, even after kill -9.
    `suffix` keeps an extension for writers that choose the format by it (matplotlib).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix, dir=target.parent)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
