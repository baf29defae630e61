"""Every non-public Flower piece uavfl uses, in one place; mirrors Flower 1.42.0 exactly.

The warm ClientApp executor (client/executor.py) performs the steps of Flower's
`flwr-clientapp` process (flwr/supernode/runtime/run_clientapp.py, `run_clientapp`) for task
after task in one process. Flower has no public API for that, so it borrows these internals of
Flower 1.42.0; their names, signatures and protocol may change in any other release, which is
why importing this module under another Flower version raises
`uavfl.common.errors.UnsupportedFlowerError` before any of them is touched. A UAV node can
always run with `--executor flower` (Flower's own SuperExec), which uses none of this.

Borrowed pieces (module in Flower 1.42.0 -> what the executor does with it):

- `flwr.supercore.runtime.RuntimeHttpClient`: the HTTP client of the SuperNode's Runtime
  API (AcquireTask, PullMessage, PushMessage, SendTaskHeartbeat, ...).
- `flwr.supercore.retry.make_simple_http_retry_invoker`: the retry policy Flower's own
  processes give that client (its `max_tries` is lowered to 1 to stop quickly).
- `flwr.supercore.interceptors.RuntimeVersionHttpInterceptor` / `RuntimeTokenHttpInterceptor`:
  the headers every Runtime API call carries (component name + Flower version; task token).
- `flwr.proto.runtime_pb2.AcquireTaskRequest` and `flwr.supercore.constant.TaskType`: ask
  the SuperNode for the next ClientApp task, as `flower-superexec` does.
- `flwr.supernode.runtime.run_clientapp.pull_task_input` / `push_message` /
  `push_task_output`: pull a task's Message, Context, Run and FAB; push the reply; report the
  task's final status (the same calls `run_clientapp` makes).
- `flwr.supernode.cli.flower_supernode`: the `flower-supernode` command's entry point, which
  client/zygote.py runs in a process it forks for a UAV node (`run_supernode`), with
  `flwr.supernode.start_client_internal`'s module attribute `time` replaced by `_PacedTime`:
  its fixed waits of 3 s (idle pull) and 0.5 s (looking for the reply) become 1 s and 0.05 s;
  and, given a doorbell name (client/doorbell.py), its `_push_messages` (called once per
  stored message, before it waits for the reply) is wrapped to ring the executor first.
- `flwr.supercore.heartbeat.HeartbeatSender` and `flwr.proto.runtime_pb2.SendTaskHeartbeatRequest`:
  the task heartbeat thread and its request. `task_heartbeat_fn` below is a copy of
  `flwr.supercore.heartbeat.make_task_heartbeat_fn_http`, changed in two places: a refused
  heartbeat is logged instead of raising SIGINT (which would kill the warm process), and so is
  a 401/403 (the task's token is void once its output is pushed). The heartbeat runs on its own
  client whose retry policy (`heartbeat_retry_invoker`, built from Flower's public
  `flwr.supercore.retry.RetryInvoker`) retries transport errors only: Flower's simple invoker
  SIGINTs its own process on a 401, which a heartbeat racing the final push got at U = 50.
- `flwr.cli.install.install_from_fab`, `flwr.common.config.get_project_dir`,
  `flwr.clientapp.utils.get_load_client_app_fn`: install a FAB once and load its ClientApp.
- `flwr.clientapp.client_app.LoadClientAppError`, `flwr.common.constant.ErrorCode` /
  `SubStatus`: classify a failed task the way `run_clientapp` does.

`flwr.app.Error` and `flwr.app.Message` are public API and are imported from `flwr.app`.
"""

from __future__ import annotations

import logging
import time as _time
from collections.abc import Callable
from typing import Any

from uavfl.common.errors import UnsupportedFlowerError
from uavfl.common.flower import MIRRORED_FLOWER_VERSION, installed_flower_version

_LOG = logging.getLogger("uavfl.executor")


def require_supported_flower() -> None:
    """Raise UnsupportedFlowerError (a one-line message) unless Flower 1.42.0 is installed."""
    found = installed_flower_version()
    if found != MIRRORED_FLOWER_VERSION:
        raise UnsupportedFlowerError(
            f"uavfl's warm executor is built on Flower {MIRRORED_FLOWER_VERSION} internals, but "
            f"Flower {found or '(not installed)'} is installed: start the node with "
            f"`--executor flower` or install flwr=={MIRRORED_FLOWER_VERSION}"
        )


# Nothing below may be imported under another Flower version.
require_supported_flower()

import httpx  # noqa: E402
from flwr.cli.install import install_from_fab  # noqa: E402
from flwr.clientapp.client_app import LoadClientAppError  # noqa: E402
from flwr.clientapp.utils import get_load_client_app_fn  # noqa: E402
from flwr.common.config import get_project_dir  # noqa: E402
from flwr.common.constant import ErrorCode, SubStatus  # noqa: E402
from flwr.proto.runtime_pb2 import AcquireTaskRequest, SendTaskHeartbeatRequest  # noqa: E402
from flwr.supercore.constant import TaskType  # noqa: E402
from flwr.supercore.heartbeat import HeartbeatSender  # noqa: E402
from flwr.supercore.interceptors import (  # noqa: E402
    RuntimeTokenHttpInterceptor,
    RuntimeVersionHttpInterceptor,
)
from flwr.supercore.retry import (  # noqa: E402
    RetryInvoker,
    exponential,
    make_simple_http_retry_invoker,
)
from flwr.supercore.runtime import RuntimeHttpClient  # noqa: E402
from flwr.supernode import start_client_internal  # noqa: E402
from flwr.supernode.cli import flower_supernode  # noqa: E402
from flwr.supernode.runtime.run_clientapp import (  # noqa: E402
    pull_task_input,
    push_message,
    push_task_output,
)

__all__ = [
    "MIRRORED_FLOWER_VERSION",
    "AcquireTaskRequest",
    "ErrorCode",
    "HeartbeatSender",
    "LoadClientAppError",
    "RuntimeHttpClient",
    "RuntimeTokenHttpInterceptor",
    "RuntimeVersionHttpInterceptor",
    "SubStatus",
    "TaskType",
    "UnsupportedFlowerError",
    "get_load_client_app_fn",
    "heartbeat_retry_invoker",
    "get_project_dir",
    "install_from_fab",
    "installed_flower_version",
    "make_simple_http_retry_invoker",
    "pull_task_input",
    "push_message",
    "push_task_output",
    "require_supported_flower",
    "run_supernode",
    "task_heartbeat_fn",
]


# The SuperNode's fixed waits (flwr/supernode/start_client_internal.py): 3 s between pulls
# when the SuperLink had no message, 0.5 s between looks into its own in-memory state for the
# ClientApp's reply (and for an object's content). Between rounds every node is idle, so a
# round's message waited up to 3 s before its node saw it, and the UAV that replied last in
# one round was likely the one that waited longest in the next; on 2 cores that put ~2 s on
# each round's critical path (docs/bench/demo.txt). An idle pull is one HTTP request to the
# SuperLink (~4 ms of CPU on each side); a look into the state is local and cheap.
SUPERNODE_IDLE_PULL_S = 1.0
SUPERNODE_STATE_POLL_S = 0.05


class _PacedTime:
    """`time` for flwr.supernode.start_client_internal, with shorter fixed waits."""

    real_sleep = staticmethod(_time.sleep)

    def __getattr__(self, name: str) -> Any:
        return getattr(_time, name)

    def sleep(self, seconds: float) -> None:
        if seconds == 3:
            seconds = SUPERNODE_IDLE_PULL_S
        elif seconds == 0.5:
            seconds = SUPERNODE_STATE_POLL_S
        self.real_sleep(seconds)


def run_supernode(args: list[str], doorbell: str | None = None) -> None:
    """Run `flower-supernode ARGS` in this process (Flower's entry point, as its script does),
    with the shorter waits above (the waits' module attribute `time` is replaced); with a
    `doorbell` name, it rings the executor that waits on it for every message it stores."""
    import sys

    start_client_internal.time = _PacedTime()  # type: ignore[assignment]
    if doorbell:
        start_client_internal._push_messages = _ringing(  # type: ignore[attr-defined]
            start_client_internal._push_messages, doorbell
        )
    sys.argv = ["flower-supernode", *args]
    flower_supernode()


def _ringing(push_messages: Callable[..., None], doorbell: str) -> Callable[..., None]:
    """Flower's `_push_messages`, ringing the doorbell first: the SuperNode's loop calls it right
    after a message and its objects are stored (the task can be acquired), and it then waits
    for the ClientApp's reply."""
    from uavfl.client.doorbell import Ringer

    ringer = Ringer(doorbell)

    def ringing_push_messages(*args: Any, **kwargs: Any) -> None:
        ringer.ring()
        push_messages(*args, **kwargs)

    return ringing_push_messages


def heartbeat_retry_invoker() -> Any:
    """The task heartbeat client's retry policy: transport errors only, a few tries, never a
    signal (an HTTP error status reaches `task_heartbeat_fn`, which decides)."""
    return RetryInvoker(
        wait_gen_factory=lambda: exponential(max_delay=2),
        recoverable_exceptions=(httpx.TransportError,),
        max_tries=3,
        max_time=10.0,
    )


def task_heartbeat_fn(client: Any) -> Callable[[], bool]:
    """Flower 1.42.0's `make_task_heartbeat_fn_http`, but a refused heartbeat is only logged."""
    req = SendTaskHeartbeatRequest()

    def fn() -> bool:
        try:
            res = client.SendTaskHeartbeat(req)
        except httpx.TransportError:
            return False
        except httpx.HTTPStatusError as err:
            if err.response.status_code in (503, 504):
                return False
            if err.response.status_code in (401, 403):  # the task is over: its token is void
                _LOG.info(
                    "task heartbeat refused (%d): the task has ended", err.response.status_code
                )
                return True
            raise
        if not res.success:  # Flower: signal.raise_signal(SIGINT), ending flwr-clientapp
            _LOG.warning("the SuperNode no longer knows this task (heartbeat refused)")
        return True

    return fn
