"""Every UAVFL_* environment variable uavfl reads, in one place, with typed accessors.

Python code reads these only through this module (imports nothing but the standard library, so
any process can use it before torch or Flower is loaded):

- UAVFL_CACHE, `cache_dir()`: the cache folder (truth grids, rasters, numba kernels); unset or
  empty: ~/.cache/uavfl.
- UAVFL_ZYGOTE_SOCKET, `zygote_socket()`: set by the launcher for a node the zygote forks, the
  zygote's socket, so that the node's SuperNode and executor are forked by it too.
- UAVFL_TASK_DOORBELL, `task_doorbell()`: the doorbell's name, for the forked SuperNode and the
  executor beside it (client/doorbell.py).
- UAVFL_NODE_FOLLOW_PARENT, `follows_parent()`: "1", `uavfl node` stops once its parent is gone
  (set by the launcher for the nodes it starts).
- UAVFL_UAV_ID, `uav_id()`: set by `python -m uavfl.client.claim` to the id it claimed, in the
  environment of the command it runs.
- UAVFL_API_KEY, `api_key()`: `uavfl plan`'s API key when there is no --api-key-file.
- UAVFL_LOG_LEVEL, `log_level()`: the log level of each `uavfl serve --workers N` worker
  (handed over by serve); default info.
- UAVFL_LOAD_QUERIES, `load_queries()`: bench/locustfile.py's queries (written by bench.load).
- UAVFL_CITY_FIGURE_DUMP, `city_figure_dump()`: scripts/city_figure.py dumps its inputs there.
- UAVFL_<SETTING>: `uavfl serve`'s settings, read by planner/settings.py (pydantic-settings,
  prefix SETTINGS_PREFIX), e.g. UAVFL_MODEL, UAVFL_PORT.

Read by the shell, not by Python: UAVFL_CLAIM_DIR, UAVFL_UAVS, UAVFL_SCENARIO, UAVFL_ROUNDS,
UAVFL_LOCAL_STEPS, UAVFL_PLANNER_PORT, UAVFL_BASE_IMAGE (docker/entrypoint.sh, the compose files).
Writers use the name constants below (`{env.NODE_FOLLOW_PARENT: "1"}`), never a spelled-out name
(tests/common/test_env.py checks both: no read by hand, no UAVFL_ name outside this module).
"""

from __future__ import annotations

import os
from pathlib import Path

from uavfl.common.errors import ConfigError

CACHE = "UAVFL_CACHE"
ZYGOTE_SOCKET = "UAVFL_ZYGOTE_SOCKET"
TASK_DOORBELL = "UAVFL_TASK_DOORBELL"
NODE_FOLLOW_PARENT = "UAVFL_NODE_FOLLOW_PARENT"
UAV_ID = "UAVFL_UAV_ID"
API_KEY = "UAVFL_API_KEY"
LOG_LEVEL = "UAVFL_LOG_LEVEL"
LOAD_QUERIES = "UAVFL_LOAD_QUERIES"
CITY_FIGURE_DUMP = "UAVFL_CITY_FIGURE_DUMP"
SETTINGS_PREFIX = "UAVFL_"


def _get(name: str) -> str | None:
    """The variable's value; None when it is unset or empty (an empty value means 'not set')."""
    return os.environ.get(name) or None


def cache_dir() -> Path:
    """$UAVFL_CACHE, else ~/.cache/uavfl (not created here)."""
    return Path(_get(CACHE) or Path.home() / ".cache" / "uavfl")


def zygote_socket() -> str | None:
    return _get(ZYGOTE_SOCKET)


def task_doorbell() -> str | None:
    return _get(TASK_DOORBELL)


def follows_parent() -> bool:
    return _get(NODE_FOLLOW_PARENT) == "1"


def uav_id() -> int | None:
    """The claimed UAV id; ConfigError if it is not a whole number."""
    raw = _get(UAV_ID)
    if raw is None:
        return None
    try:
        return int(raw)
    except ValueError:
        raise ConfigError(f"{UAV_ID}={raw!r}: not a UAV id (a whole number)") from None


def api_key() -> str:
    """The API key, '' when unset."""
    return _get(API_KEY) or ""


def log_level() -> str:
    """The log level name in upper case (logging's spelling), INFO when unset."""
    return (_get(LOG_LEVEL) or "info").upper()


def load_queries() -> Path:
    """bench.load's queries file for its locust users; ConfigError when unset."""
    raw = _get(LOAD_QUERIES)
    if raw is None:
        raise ConfigError(f"{LOAD_QUERIES} is not set: run the load test with python -m bench.load")
    return Path(raw)


def city_figure_dump() -> Path | None:
    raw = _get(CITY_FIGURE_DUMP)
    return None if raw is None else Path(raw)
