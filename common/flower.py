"""Where the Flower executables are, the environment uavfl starts them in, and its executors."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

from uavfl.common.errors import LaunchError

# Who runs a UAV's ClientApp: uavfl's warm executor (one long-lived process per UAV) or
# Flower's own SuperExec (a new flwr-clientapp process per message). "warm" needs Flower
# internals: under a Flower release uavfl was not tested on it becomes "flower"
# (`executor_for`, common/flower_compat.py).
EXECUTORS = ("warm", "flower")


def executor_for(requested: str) -> str:
    """The executor a node runs: `requested`, except "warm" under an untested Flower, which
    runs Flower's own ("flower") after one warning line (common/flower_compat.py)."""
    from uavfl.common.flower_compat import use_public_path

    if requested == "warm" and use_public_path():
        return "flower"
    return requested


def flower_bin(name: str) -> str:
    """The Flower executable `name` (flwr, flower-superlink, ...): this venv's first, then PATH.

    A venv that is not activated has its executables next to the interpreter, not on PATH.
    """
    local = Path(sys.executable).with_name(name)
    if local.exists():
        return str(local)
    found = shutil.which(name)
    if found is None:
        raise LaunchError(
            f"cannot find the Flower executable {name!r}: install uavfl (it brings flwr) into "
            "this Python environment"
        )
    return found


def flower_env(**extra: str) -> dict[str, str]:
    """os.environ plus `extra`, with this venv's bin folder at the front of PATH.

    Flower's SuperLink, SuperNode and SuperExec start `flower-superexec`, `flwr-serverapp` and
    `flwr-clientapp` by name; from a venv that is not activated those names are not on PATH.
    """
    env = {**os.environ, **extra}
    env.setdefault("FLWR_TELEMETRY_ENABLED", "0")
    bin_dir = str(Path(sys.executable).parent)
    parts = [p for p in env.get("PATH", "").split(os.pathsep) if p and p != bin_dir]
    env["PATH"] = os.pathsep.join([bin_dir, *parts])
    return env
