"""The kernels' compile cache: where numba may write it, or the temporary folder instead."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

CODE = """
from numba.core import config
from uavfl.common import jit
from uavfl.planner import rrt
rrt._seed(3)  # compiled and cached
print(jit.CACHE, config.CACHE_DIR, rrt._seed.stats.cache_path, sep="\\n")
"""


def _run(cache_dir: str) -> list[str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    r = subprocess.run(
        [sys.executable, "-c", CODE], capture_output=True, text=True, timeout=300, env=env
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout.split()


def test_cache_goes_to_numba_cache_dir_when_writable(tmp_path: Path) -> None:
    enabled, configured, used = _run(str(tmp_path / "numba"))
    assert enabled == "True" and configured == str(tmp_path / "numba")
    assert Path(used).parent == tmp_path / "numba" and any(Path(used).glob("rrt._seed-*.nbi"))


def test_unwritable_numba_cache_dir_falls_back_to_the_temporary_folder(tmp_path: Path) -> None:
    # A cache folder that cannot be created (under a file; as root, permissions would not stop
    # it): the kernels still import and cache, in the private temporary folder.
    blocker = tmp_path / "file"
    blocker.write_text("")
    enabled, configured, used = _run(str(blocker / "numba"))
    fallback = Path(tempfile.gettempdir()) / f"uavfl-numba-{os.getuid()}"
    assert enabled == "True" and configured == str(fallback)
    assert Path(used).parent == fallback
