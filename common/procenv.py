"""Environment for the Flower processes uavfl starts: this interpreter's bin folder first."""

from __future__ import annotations

import os
import sys
from pathlib import Path


def flower_env(**extra: str) -> dict[str, str]:
    """os.environ plus `extra`, with this venv's bin folder at the front of PATH.

    Flower's SuperLink, SuperNode and SuperExec start `flower-superexec`, `flwr-serverapp` and
    `flwr-clientapp` by name; from a venv that is not activated those names are not on PATH.
    """
    env = {**os.environ, **extra}
    bin_dir = str(Path(sys.executable).parent)
    parts = [p for p in env.get("PATH", "").split(os.pathsep) if p and p != bin_dir]
    env["PATH"] = os.pathsep.join([bin_dir, *parts])
    return env
