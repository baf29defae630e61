"""The one gate to Flower's internals: which Flower uavfl was tested on, and what it borrows.

uavfl runs on Flower's public API everywhere it can. Four speed-ups need Flower internals that
no public API offers; this module is the only one that imports them, and the one place that
answers "are the internals usable?" (`internals_usable`). They are usable only under a Flower
release in `TESTED_FLOWER`: a release the whole test suite passed on. The check compares
releases (major.minor.patch), so a post-release or a local build of a tested release
(1.42.0.post1, 1.42.0+cpu) counts, a pre-release does not. A new patch release (1.42.1) is
added here only after the suite has passed on it: Flower's patch releases may move internals
(tests/server/test_flower_compat.py checks every borrowed name exists; test_executor.py and
test_superlink.py check the behaviour uavfl relies on).

Under any other Flower, uavfl runs on Flower's public path, says so in one warning line
(`use_public_path`), and borrows nothing: the SuperLink is Flower's own `flower-superlink`,
every UAV node runs `--executor flower` (Flower's SuperExec, a new `flwr-clientapp` process
per message) instead of the warm executor, and nothing below is patched.

What uavfl borrows (BORROWED: name -> Flower 1.42.0 module; PATCHED: module attributes that
uavfl replaces in its own processes, through `patch`):

- client/executor.py, the warm executor: the steps of Flower's `flwr-clientapp` process
  (flwr/supernode/runtime/run_clientapp.py) for task after task in one process: the Runtime
  API client, its retry policy and interceptors, AcquireTask, the task heartbeat, pulling a
  task's input, pushing its reply and status, installing a FAB and loading its ClientApp, and
  the error codes `run_clientapp` reports.
- client/zygote.py `run_supernode`: Flower's `flower-supernode` entry point run in a forked
  process, with `start_client_internal.time` replaced (its fixed 3 s / 0.5 s waits shortened)
  and `start_client_internal._push_messages` wrapped to ring the executor's doorbell.
- server/superlink.py: the SuperLink's app factory (`flwr.superlink.main._get_middleware`
  replaced so that its six one-API middlewares act on their API's paths only) and its
  middleware classes, to recognise Flower's own list.
- server/flower_pull.py: `flwr.superlink.grid.http_grid.pull_objects` wrapped with a time
  bound in the ServerApp (Flower retries a missing reply object for up to 2 h).

server/exchange.py `NodeSnapshot` works around a behaviour of Flower's FedAvg (it reads
`get_node_ids` twice while sampling) with the public Grid API only, so it stays on under any
Flower.
"""

from __future__ import annotations

import importlib
import logging
import re
from collections.abc import Callable
from importlib import metadata
from types import ModuleType
from typing import Any

from uavfl.common.errors import UnsupportedFlowerError

# The Flower releases uavfl's test suite passed on (see the module docstring for what counts).
TESTED_FLOWER = ("1.42.0",)

_LOG = logging.getLogger("uavfl.flower")

_SUPERNODE_RUNTIME = "flwr.supernode.runtime.run_clientapp"
_CONTROL_MW = "flwr.superlink.routers.control.middlewares"

BORROWED: dict[str, str] = {
    # client/executor.py: flwr-clientapp's steps, task after task
    "RuntimeHttpClient": "flwr.supercore.runtime",
    "make_simple_http_retry_invoker": "flwr.supercore.retry",
    "RetryInvoker": "flwr.supercore.retry",
    "exponential": "flwr.supercore.retry",
    "RuntimeVersionHttpInterceptor": "flwr.supercore.interceptors",
    "RuntimeTokenHttpInterceptor": "flwr.supercore.interceptors",
    "AcquireTaskRequest": "flwr.proto.runtime_pb2",
    "SendTaskHeartbeatRequest": "flwr.proto.runtime_pb2",
    "TaskType": "flwr.supercore.constant",
    "HeartbeatSender": "flwr.supercore.heartbeat",
    "pull_task_input": _SUPERNODE_RUNTIME,
    "push_message": _SUPERNODE_RUNTIME,
    "push_task_output": _SUPERNODE_RUNTIME,
    "install_from_fab": "flwr.cli.install",
    "get_project_dir": "flwr.common.config",
    "get_load_client_app_fn": "flwr.clientapp.utils",
    "LoadClientAppError": "flwr.clientapp.client_app",
    "ErrorCode": "flwr.common.constant",
    "SubStatus": "flwr.common.constant",
    # client/zygote.py: the SuperNode's entry point, run in a forked process
    "flower_supernode": "flwr.supernode.cli",
    # server/superlink.py: the SuperLink's entry point, app factory and middleware classes
    "flower_superlink": "flwr.superlink.cli",
    "create_app": "flwr.superlink.main",
    "ControlSensitiveResponseMiddleware": _CONTROL_MW,
    "ControlAuthenticationMiddleware": _CONTROL_MW,
    "ControlLicenseMiddleware": _CONTROL_MW,
    "ControlEventLogMiddleware": _CONTROL_MW,
    "FleetEventLogMiddleware": "flwr.superlink.routers.fleet.middlewares",
    "NodeAuthMiddleware": "flwr.superlink.routers.fleet.node_auth",
    "ProtobufTranslationMiddleware": "flwr.supercore.protobuf.translation",
}

PATCHED: dict[str, tuple[str, ...]] = {
    "flwr.supernode.start_client_internal": ("time", "_push_messages"),  # client/zygote.py
    "flwr.superlink.main": ("_get_middleware",),  # server/superlink.py
    "flwr.superlink.grid.http_grid": ("pull_objects",),  # server/flower_pull.py
}

_warned = False


def installed_flower_version() -> str:
    """The installed `flwr` distribution's version ('' if it is not installed)."""
    try:
        return metadata.version("flwr")
    except metadata.PackageNotFoundError:
        return ""


def _release(version: str) -> tuple[int, ...] | None:
    """major.minor.patch of a final, post or local release; None for a pre/dev release."""
    found = re.fullmatch(r"(\d+)\.(\d+)\.(\d+)(\.post\d+)?(\+[\w.]+)?", version.strip())
    return tuple(int(g) for g in found.groups()[:3]) if found else None


def is_tested(version: str) -> bool:
    """Whether `version` is (a post or local build of) a release in TESTED_FLOWER."""
    release = _release(version)
    return release is not None and release in {_release(v) for v in TESTED_FLOWER}


def internals_usable() -> bool:
    """The one answer: may uavfl borrow and patch Flower's internals in this environment?"""
    return is_tested(installed_flower_version())


def unsupported_message(what: str) -> str:
    """One line: `what` needs the internals of a tested Flower, which this one is not."""
    found = installed_flower_version() or "(not installed)"
    return (
        f"{what} is built on the internals of Flower {', '.join(TESTED_FLOWER)}, but Flower "
        f"{found} is installed: use `--executor flower` (Flower's public path) or install "
        f"flwr=={TESTED_FLOWER[-1]}"
    )


def require_internals(what: str = "uavfl's warm executor") -> None:
    """Raise UnsupportedFlowerError (one line naming `--executor flower`) unless usable."""
    if not internals_usable():
        raise UnsupportedFlowerError(unsupported_message(what))


def use_public_path() -> bool:
    """True when uavfl must stay on Flower's public path; says so in one warning line, once
    per process (the launcher, a node or the SuperLink each decide for their own part)."""
    global _warned
    if internals_usable():
        return False
    if not _warned:
        _warned = True
        _LOG.warning(
            "uavfl: Flower %s is not a release uavfl was tested on (%s): running on Flower's "
            "public path (flower-superlink, --executor flower; no warm executor, paced "
            "SuperNode or SuperLink middleware scoping)",
            installed_flower_version() or "(not installed)",
            ", ".join(TESTED_FLOWER),
        )
    return True


def borrowed_module(module: str) -> ModuleType:
    """A Flower module uavfl borrows from or patches (only when the internals are usable)."""
    if module not in set(BORROWED.values()) | set(PATCHED):
        raise KeyError(f"{module} is not in flower_compat.BORROWED or PATCHED")
    require_internals(f"uavfl's use of {module}")
    return importlib.import_module(module)


def __getattr__(name: str) -> Any:
    """`flower_compat.NAME` for a NAME in BORROWED: Flower's object, after the gate."""
    if name not in BORROWED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(borrowed_module(BORROWED[name]), name)


def patch(module: str, attr: str, replace: Callable[[Any], Any]) -> Any:
    """Set Flower's `module.attr` to `replace(current)` in this process; returns the current
    value (to put back). Only the attributes listed in PATCHED, only when usable."""
    if attr not in PATCHED.get(module, ()):
        raise KeyError(f"{module}.{attr} is not in flower_compat.PATCHED")
    mod = borrowed_module(module)
    current = getattr(mod, attr)
    setattr(mod, attr, replace(current))
    return current


def restore(module: str, attr: str, value: Any) -> None:
    """Put back what `patch` returned."""
    setattr(borrowed_module(module), attr, value)


def preload_client() -> bool:
    """Import the borrowed and patched modules a UAV node's processes use (the SuperLink's
    left out), once, in the zygote before it forks; False, and nothing imported, when the
    internals are not usable."""
    if not internals_usable():
        return False
    for module in sorted(set(BORROWED.values()) | set(PATCHED)):
        if not module.startswith("flwr.superlink."):
            importlib.import_module(module)
    return True
