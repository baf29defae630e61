"""The Ray cluster the simulation engine runs on: the run's own, or an existing one, checked."""

from __future__ import annotations

import os
import socket
import sys
from pathlib import Path

from uavfl.common.errors import LaunchError
from uavfl.common.runconfig import ray_address_ok

# Flower 1.42's RayBackend calls `ray.init()` without an address (its backend config carries
# only num_cpus, num_gpus, logging_level and log_to_driver), so Ray reads RAY_ADDRESS from the
# environment. The SuperLink's `flwr-simulation` process inherits it from the SuperLink.
RAY_ADDRESS = "RAY_ADDRESS"


def ray_address_env(address: str, timeout_s: float = 3.0) -> dict[str, str]:
    """RAY_ADDRESS for the SuperLink's environment; LaunchError if no cluster answers there.

    '' is a Ray instance of the run's own ("local"): without it, Ray would join a cluster named
    by a RAY_ADDRESS in the caller's environment or by the last `ray start` on this machine.
    'auto' is resolved here, once, in the order Ray's own lookup takes (`_resolve_auto`), so
    the run joins the cluster that was checked.
    """
    if address == "":
        return {RAY_ADDRESS: "local"}
    resolved = _resolve_auto() if address == "auto" else address
    host, _, port = resolved.rpartition(":")
    host = host.strip("[]")  # an IPv6 literal may come bracketed
    try:
        with socket.create_connection((host, int(port)), timeout_s):
            pass
    except (OSError, ValueError) as err:
        given = resolved if address == resolved else f"{resolved} (from 'auto')"
        raise LaunchError(
            f"--ray-address {given}: no Ray cluster answers there ({err.__class__.__name__}: "
            f"{err}); start one with `ray start --head --port {port}` on that host, or fix "
            "the address"
        ) from None
    return {RAY_ADDRESS: resolved}


def _resolve_auto() -> str:
    """Ray's 'auto', read as Ray reads it (Ray 2.x `ray.init(address="auto")`): RAY_ADDRESS,
    else the head address the latest `ray start` on this machine wrote, else the GCS address
    of a raylet running here (the order `ray.init`'s docstring gives). uavfl's own code, on
    the file and the process Ray leaves, so no private Ray module is imported."""
    found = os.environ.get(RAY_ADDRESS, "")
    if found in ("", "auto"):
        found = _latest_ray_start() or _local_raylet_gcs()
    if not found:
        raise LaunchError(
            "--ray-address auto: could not find any running Ray instance (start one with "
            "`ray start --head`, or give HOST:PORT)"
        )
    if found in ("auto", "local") or not ray_address_ok(found):
        raise LaunchError(f"--ray-address auto found {found!r}, not a HOST:PORT of a Ray head")
    return found


def ray_temp_dir() -> Path:
    """Ray's default temp dir: $RAY_TMPDIR, else $TMPDIR (Linux), else /tmp; then ray/."""
    base = os.environ.get("RAY_TMPDIR") or (
        os.environ.get("TMPDIR") if sys.platform.startswith("linux") else None
    )
    return Path(base or "/tmp") / "ray"


def _latest_ray_start() -> str:
    """The address `ray start` (default temp dir) keeps in ray_current_cluster, '' if none."""
    try:
        return (ray_temp_dir() / "ray_current_cluster").read_text().strip()
    except OSError:
        return ""


def _local_raylet_gcs() -> str:
    """The GCS address of a raylet running on this machine ('' if none runs)."""
    found = local_raylet_gcs_addresses()
    return found[0] if found else ""


def local_raylet_gcs_addresses() -> list[str]:
    """The `--gcs-address=` of every raylet process on this machine, sorted (Linux /proc).

    As Ray's own lookup does, each argument is also split on spaces: a process that set its
    title may carry its whole command line in its first argument."""
    proc = Path("/proc")
    found: set[str] = set()
    if not proc.is_dir():
        return []
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        if not argv or "raylet" not in Path(argv[0].split(" ")[0]).name:
            continue
        for arg in (part for a in argv for part in a.split(" ")):
            if arg.startswith("--gcs-address="):
                address = arg.split("=", 1)[1]
                if address not in ("", "None"):
                    found.add(address)
    return sorted(found)
