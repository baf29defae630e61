"""On-disk cache of what a model file costs to turn into a planner: rasters and connectivity.

Both depend only on what the model computes, the raster cell and the step bound, so a restart (or
every `--workers` process after the first) loads them in a fraction of a second instead of
evaluating the model at a million raster corners. The mean raster's entries are keyed by the
model's weights and spec (common/modelfile.py, `function_digest`: the same weights in another
file, e.g. a round's uncalibrated checkpoint and then its calibrated model, share one raster),
a bound raster's by its file and confidence; a lock file makes concurrent workers wait for the
one that computes; only the newest KEEP entries stay.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import logging
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from uavfl.common import env
from uavfl.common.files import writable_dir
from uavfl.planner.connectivity import Connectivity
from uavfl.planner.outage_map import OutageFn, OutageMap

log = logging.getLogger("uavfl.planner")

FORMAT = 2  # bump when the raster or connectivity construction changes
KEEP = 4


def default_cache_dir() -> Path:
    """$UAVFL_CACHE (the project's cache folder), else ~/.cache/uavfl; the temporary folder when
    neither is writable (a non-root container without a home)."""
    base = env.cache_dir()
    if writable_dir(base):
        return base
    return Path(tempfile.gettempdir()) / f"uavfl-cache-{os.getuid()}"


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@contextlib.contextmanager
def _locked(lock: Path) -> Iterator[None]:
    with lock.open("a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def cached_map(
    cache_dir: Path | None,
    sha256: str,
    raster_m: float,
    step_m: float,
    fn: OutageFn,
    build: Callable[[], OutageMap],
) -> tuple[OutageMap, Connectivity, bool]:
    """(map, connectivity, hit): from the cache when there, else built and stored."""
    if cache_dir is None or not writable_dir(cache_dir / "planner"):
        omap = build()
        return omap, Connectivity(omap, step_m), False
    d = cache_dir / "planner"
    key = f"raster-v{FORMAT}-{sha256[:32]}-{raster_m:g}m-{step_m:g}m"
    entry = d / f"{key}.npz"
    with _locked(d / f"{key}.lock"):
        if entry.is_file():
            try:
                with np.load(entry) as z:
                    omap = OutageMap(
                        float(z["width_m"]), float(z["length_m"]), z["values"], z["upper"], fn
                    )
                    forest = tuple(z[k] for k in ("parent", "level", "tree", "depth"))
                    conn = Connectivity(omap, step_m, forest=forest)
                os.utime(entry)
                return omap, conn, True
            except (OSError, ValueError, KeyError) as err:
                log.warning("ignoring the unreadable raster cache %s: %s", entry, err)
        omap = build()
        conn = Connectivity(omap, step_m)
        tmp = d / f".{key}.{os.getpid()}.tmp.npz"
        try:
            parent, level, tree, depth = conn.forest
            np.savez(
                tmp,
                width_m=omap.width_m,
                length_m=omap.length_m,
                values=omap.values,
                upper=omap.upper,
                parent=parent,
                level=level,
                tree=tree,
                depth=depth,
            )
            os.replace(tmp, entry)
        except OSError as err:
            log.warning("cannot write the raster cache %s: %s", entry, err)
            tmp.unlink(missing_ok=True)
    _prune(d)
    return omap, conn, False


def _prune(d: Path) -> None:
    entries = sorted(d.glob("raster-*.npz"), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in entries[KEEP:]:
        with contextlib.suppress(OSError):
            old.unlink()
            old.with_suffix(".lock").unlink(missing_ok=True)
