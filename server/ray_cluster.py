"""The Ray cluster the simulation engine runs on: the run's own, or an existing one, checked."""

from __future__ import annotations

import socket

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
    'auto' is resolved here, once, by Ray's own lookup, so the run joins the cluster that was
    checked.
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
    """Ray's 'auto': RAY_ADDRESS, else the latest `ray start` here, else any local GCS."""
    from ray._private.services import get_ray_address_from_environment

    try:
        found = get_ray_address_from_environment("auto", None)
    except ConnectionError as err:
        raise LaunchError(
            f"--ray-address auto: {err} (start one with `ray start --head`, or give HOST:PORT)"
        ) from None
    if found is None or found in ("auto", "local") or not ray_address_ok(found):
        raise LaunchError(f"--ray-address auto found {found!r}, not a HOST:PORT of a Ray head")
    return str(found)
