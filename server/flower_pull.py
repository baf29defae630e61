"""Bound the ServerApp's wait for a reply's objects (Flower 1.42.0 retries them for up to 2 h).

`HttpGrid.pull_messages` fetches each reply's objects with `pull_objects`, whose defaults
(`PULL_MAX_TIME` 7,200 s, 500 tries per object, backoff up to 10 s) are bound when Flower is
imported. A UAV killed while uploading its reply leaves objects that never arrive, and the
ServerApp then sits in that one pull for minutes (measured: ~180 s) while every other reply of
the round waits behind it. With the bound, the missing reply becomes the error message Flower
itself makes for an unavailable object (`ObjectPullError`), the round counts that UAV as not
answering, and it goes on. Only the module attribute `http_grid.pull_objects` is wrapped; under
another Flower version nothing is patched (a warning says so).
"""

from __future__ import annotations

import logging
import math
from typing import Any

log = logging.getLogger("uavfl.server")
FLOWER_VERSION = "1.42.0"


def reply_pull_limit_s(round_timeout_s: float) -> float:
    """How long one reply's objects may take: a quarter of the round's timeout, 5-30 s."""
    return min(30.0, max(5.0, round_timeout_s / 4.0))


def bound_reply_pulls(max_s: float) -> bool:
    """Wrap Flower's object pull in the ServerApp's grid with max_time = max_s; True if done."""
    import flwr

    if flwr.__version__ != FLOWER_VERSION:
        log.warning(
            "Flower %s (not %s): a UAV killed mid-upload may stall a round for minutes",
            flwr.__version__,
            FLOWER_VERSION,
        )
        return False
    from flwr.superlink.grid import http_grid

    current = http_grid.pull_objects
    original = getattr(current, "__wrapped__", current)

    def bounded(*args: Any, **kwargs: Any) -> Any:
        given = kwargs.get("max_time")
        kwargs["max_time"] = min(math.inf if given is None else float(given), max_s)
        return original(*args, **kwargs)

    bounded.__wrapped__ = original  # type: ignore[attr-defined]
    http_grid.pull_objects = bounded
    return True
