"""The numba decorator of every kernel (planner, channel): cached on disk where writable."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba
from numba.core import config

from uavfl.common.files import writable_dir


def _cache_enabled() -> bool:
    # numba caches in NUMBA_CACHE_DIR, else next to the source; in a container with a read-only
    # site-packages (or a NUMBA_CACHE_DIR it cannot write) it would refuse to import the kernels
    # at all, so point it at a private temporary folder instead, and compile without a cache if
    # even that fails.
    configured = getattr(config, "CACHE_DIR", "")
    if writable_dir(Path(configured) if configured else Path(__file__).parent / "__pycache__"):
        return True
    fallback = Path(tempfile.gettempdir()) / f"uavfl-numba-{os.getuid()}"
    if writable_dir(fallback):
        os.environ["NUMBA_CACHE_DIR"] = str(fallback)
        config.reload_config()
        return True
    return False


CACHE = _cache_enabled()


def njit(fn: Callable[..., Any]) -> Any:
    """numba.njit(cache=..., nogil=True): kernels release the GIL so requests run in parallel."""
    return numba.njit(cache=CACHE, nogil=True)(fn)
