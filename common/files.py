"""Files: whether a folder takes new files, and writing one so that a reader sees the old content
or the new, never a torn one."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def writable_dir(d: Path) -> bool:
    """Whether files can be created in folder d (made if missing): tried, not guessed from
    permission bits (a read-only mount or a full disk says no as well)."""
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=d):
            return True
    except OSError:
        return False


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write a temporary file in the same folder, fsync, rename over the target, fsync the folder.

    Imports no torch, so a UAV worker can open its data log before torch is loaded.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
