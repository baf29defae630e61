"""Bound the ServerApp's wait for a reply's objects (Flower 1.42.0 retries them for up to 2 h).

`HttpGrid.pull_messages` fetches each reply's objects with `pull_objects`, whose defaults
(`PULL_MAX_TIME` 7,200 s, 500 tries per object, backoff up to 10 s) are bound when Flower is
imported. A UAV killed while uploading its reply leaves objects that never arrive, and the
ServerApp then sits in that one pull for minutes (measured: ~180 s) while every other reply of
the round waits behind it. With the bound, the missing reply becomes the error message Flower
itself makes for an unavailable object (`ObjectPullError`), the round counts that UAV as not
answering, and it goes on. Only the module attribute `http_grid.pull_objects` is wrapped, through
common/flower_compat.py; under a Flower release uavfl was not tested on nothing is patched (the
one public-path warning says so).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from uavfl.common import flower_compat as fc

_HTTP_GRID = "flwr.superlink.grid.http_grid"


def reply_pull_limit_s(round_timeout_s: float) -> float:
    """How long one reply's objects may take: a quarter of the round's timeout, 5-30 s."""
    return min(30.0, max(5.0, round_timeout_s / 4.0))


def bound_reply_pulls(max_s: float) -> bool:
    """Wrap Flower's object pull in the ServerApp's grid with max_time = max_s; True if done."""
    if fc.use_public_path():
        return False
    fc.patch(_HTTP_GRID, "pull_objects", lambda current: _bounded(current, max_s))
    return True


def _bounded(current: Callable[..., Any], max_s: float) -> Callable[..., Any]:
    """Flower's pull_objects (unwrapped, if bound before) with max_time at most max_s."""
    original = getattr(current, "__wrapped__", current)

    def bounded(*args: Any, **kwargs: Any) -> Any:
        given = kwargs.get("max_time")
        kwargs["max_time"] = min(math.inf if given is None else float(given), max_s)
        return original(*args, **kwargs)

    bounded.__wrapped__ = original  # type: ignore[attr-defined]
    return bounded
