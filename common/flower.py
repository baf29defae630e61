"""Where the Flower executables are, the environment uavfl starts them in, and its executors."""

from __future__ import annotations

import os
import shutil
import sys
from importlib import metadata
from pathlib import Path

from uavfl.common.errors import LaunchError

# Who runs a UAV's ClientApp: uavfl's warm executor (one long-lived process per UAV) or
# Flower's own SuperExec (a new flwr-clientapp process per message).
EXECUTORS = ("warm", "flower")

# The one Flower release whose internals uavfl borrows (client/flower_internals.py, the
# SuperLink's middleware in server/superlink.py); under any other those are left alone.
MIRRORED_FLOWER_VERSION = "1.42.0"


def installed_flower_version() -> str:
    """The installed `flwr` distribution's version ('' if it is not installed)."""
    try:
        return metadata.version("flwr")
    except metadata.PackageNotFoundError:
        return ""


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
