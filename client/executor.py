"""A warm ClientApp executor: a SuperNode's ClientApp tasks, run one after another in one process.

Flower 1.42's SuperExec (`flower-superexec`) starts a new `flwr-clientapp` process for every
message; each one imports flwr (~1 CPU-s) before it does any work, which on 2 cores and 10 UAVs
is most of a round. This executor speaks the same Runtime API to a SuperNode started with
`--isolation process` (Flower's mode for an externally run executor) and performs the steps
of `flwr-clientapp` for each task, but stays alive between tasks, keeping the installed FAB
and the loaded ClientApp. Flower's own functions do the protocol work (acquire task, pull task
input, push reply, push task output, heartbeats); no Flower code is modified. Those functions
are Flower internals: all of them come through common/flower_compat.py, which hands them out
only under a Flower release uavfl was tested on (`main` exits 2 with a one-line message naming
`--executor flower` otherwise, and the launcher and `uavfl node` never start the executor
then); this module imports them only when it runs.

The Runtime API is plain HTTP on 127.0.0.1 by default; with `--root-certificates CA` the
executor speaks HTTPS to a SuperNode started with `--ssl-certfile/--ssl-keyfile/--ssl-ca-certfile`
(a certificate valid for the Runtime API address) and verifies it against CA.

Deviations from `flwr-clientapp`, on purpose: no runtime dependency installation (uavfl runs
with it disabled), no telemetry event, and a failing ClientApp is reported as a failed task
(an Error reply, as Flower does) while the executor keeps serving the next task. The task
heartbeat (`task_heartbeat_fn`) is a copy of Flower 1.42.0's
`flwr.supercore.heartbeat.make_task_heartbeat_fn_http`, changed in two places: a refused
heartbeat is logged instead of raising SIGINT (which would kill the warm process), and so is a
401/403 (the task's token is void once its output is pushed). It runs on its own client whose
retry policy (`heartbeat_retry_invoker`) retries transport errors only: Flower's simple invoker
SIGINTs its own process on a 401, which a heartbeat racing the final push got at U = 50.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

from uavfl.client.doorbell import DOORBELL_ENV, Doorbell
from uavfl.common import env
from uavfl.common import flower_compat as fc

_LOG = logging.getLogger("uavfl.executor")

# An idle executor asks its SuperNode for a task at most this often. Each ask is an HTTP request
# the SuperNode serves (uvicorn + FastAPI + protobuf): at 0.25 s, 10 idle executors kept the
# SuperNodes busier than the UAVs' training. `python -m bench.fl_scale --demo --rounds 6`
# (H = 20), back to back on 2026-12-21 (a slow hour): 0.25 s 17.5 / 20.8 s a round (SuperNodes
# 51 / 61 CPU-s, executors 20 / 23), 0.5 s 16.0, 1.0 s 11.3 / 12.7 (SuperNodes 33 / 38,
# executors 12.5 / 14.4), 2.0 s 12.8. A task waits for its SuperNode's own pull anyway (~1 s
# when idle, client/zygote.py `run_supernode`).
POLL_MAX_S = 1.0
# With a doorbell (client/doorbell.py) the executor polls when its SuperNode rings, and on its
# own only this often: the short polls after each task were ~13 requests a round per UAV, each
# served by its SuperNode (measured 2026-12-22: ~90 acquire-task calls per UAV in 7 tasks).
DOORBELL_FALLBACK_S = 5.0


def heartbeat_retry_invoker() -> Any:
    """The task heartbeat client's retry policy: transport errors only, a few tries, never a
    signal (an HTTP error status reaches `task_heartbeat_fn`, which decides)."""
    import httpx

    return fc.RetryInvoker(
        wait_gen_factory=lambda: fc.exponential(max_delay=2),
        recoverable_exceptions=(httpx.TransportError,),
        max_tries=3,
        max_time=10.0,
    )


def task_heartbeat_fn(client: Any) -> Callable[[], bool]:
    """Flower 1.42.0's `make_task_heartbeat_fn_http`, but a refused heartbeat is only logged."""
    import httpx

    req = fc.SendTaskHeartbeatRequest()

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


class WarmExecutor:
    """Acquire ClientApp tasks from a SuperNode's Runtime API and run them in this process."""

    def __init__(
        self,
        runtime_api_address: str,
        *,
        root_certificates: Path | None = None,
        poll_min_s: float = 0.02,
        poll_max_s: float = POLL_MAX_S,
        doorbell: str | None = None,
    ) -> None:
        if not 0 < poll_min_s <= poll_max_s:
            raise ValueError("need 0 < poll_min_s <= poll_max_s")
        # bound before the first poll: a ring from then on is queued, none is missed
        self.doorbell: Doorbell | None = None
        if doorbell:
            try:
                self.doorbell = Doorbell(doorbell)
            except OSError as err:  # polling alone still serves every task
                _LOG.warning("doorbell %s unusable (%s): polling only", doorbell, err)
        self.address = runtime_api_address
        self._certs = root_certificates.read_bytes() if root_certificates else None
        self.poll_min_s = poll_min_s
        self.poll_max_s = poll_max_s
        self.stop_event = threading.Event()
        self.tasks = self.failed = 0
        self._apps: dict[tuple[str, str, str], Any] = {}
        self._invokers: set[Any] = set()  # retry invokers of the open clients
        self._control, _ = self._client(token=None, component="SuperExec")

    # -- Runtime API clients -------------------------------------------------------------
    def _client(
        self, token: str | None, component: str, *, heartbeat: bool = False
    ) -> tuple[Any, Any]:
        """A Runtime API client (and its retry invoker) as Flower's own processes build it; a
        heartbeat's client retries transport errors only and never signals this process."""
        interceptors: list[Any] = [fc.RuntimeVersionHttpInterceptor(component_name=component)]
        if token is not None:
            interceptors.append(fc.RuntimeTokenHttpInterceptor(token))
        invoker = heartbeat_retry_invoker() if heartbeat else fc.make_simple_http_retry_invoker()
        if self.stop_event.is_set():
            invoker.max_tries = 1
        self._invokers.add(invoker)
        client = fc.RuntimeHttpClient.from_server_address(
            server_address=self.address,
            insecure=self._certs is None,
            root_certificates=self._certs,
            interceptors=interceptors,
            retry_invoker=invoker,
        )
        return client, invoker

    def request_stop(self) -> None:
        """Finish the task in hand (its HTTP calls stop retrying), then leave `serve`."""
        self.stop_event.set()
        for invoker in list(self._invokers):
            invoker.max_tries = 1
        if self.doorbell is not None:
            self.doorbell.interrupt()

    # -- main loop -----------------------------------------------------------------------
    def poll_once(self) -> bool:
        """Ask the SuperNode for one ClientApp task and run it; True if there was one."""
        res = self._control.AcquireTask(
            fc.AcquireTaskRequest(supported_task_types=[fc.TaskType.CLIENT_APP.value])
        )
        if not (res.HasField("task") and res.token):
            return False
        self.run_task(res.token)
        return True

    def serve(self) -> None:
        """Poll until stopped. Without a doorbell, polls back off from poll_min to poll_max
        while nothing comes; with one, the executor polls when it rings (the SuperNode has
        stored a task), after each task, and every DOORBELL_FALLBACK_S in case a ring was lost."""
        delay = self.poll_min_s
        while not self.stop_event.is_set():
            if self.poll_once():
                delay = self.poll_min_s
                continue
            if self.doorbell is not None:
                self.doorbell.wait(max(self.poll_max_s, DOORBELL_FALLBACK_S))
                continue
            self.stop_event.wait(delay)
            delay = min(self.poll_max_s, delay * 1.5)

    def close(self) -> None:
        self._control.close()
        if self.doorbell is not None:
            self.doorbell.close()

    # -- one task: the steps of flwr-clientapp ----------------------------------------------
    def run_task(self, token: str) -> None:
        """Pull the task's message, run the ClientApp, push its reply and the task's status."""
        from flwr.app import Error, Message

        client, invoker = self._client(token=token, component="flwr-clientapp")
        # Its own client: a heartbeat that races the final push gets a 401, and on the task's
        # client Flower's retry policy would answer that by SIGINTing this process.
        hb_client, hb_invoker = self._client(
            token=token, component="flwr-clientapp", heartbeat=True
        )
        heartbeat = fc.HeartbeatSender(task_heartbeat_fn(hb_client))
        message = reply = context = None
        sub_status, details = fc.SubStatus.FAILED, "ClientApp task failed due to unknown reason"
        try:
            heartbeat.start()
            message, context, run, fab = fc.pull_task_input(client)
            app = self._load_app(run.fab_id, run.fab_version, fab.hash_str, fab.content)
            reply = app(message=message, context=context)
            sub_status, details = fc.SubStatus.COMPLETED, ""
        except Exception as ex:  # the task fails, the executor keeps serving
            code = fc.ErrorCode.CLIENT_APP_RAISED_EXCEPTION
            reason = f"{type(ex)}:<'{ex}'>"
            if isinstance(ex, fc.LoadClientAppError):
                code = fc.ErrorCode.LOAD_CLIENT_APP_EXCEPTION
                reason = "An exception was raised when attempting to load `ClientApp`"
            _LOG.error("ClientApp raised an exception", exc_info=ex)
            details = reason
            if message is not None:
                reply = Message(Error(code=code, reason=reason), reply_to=message)
        finally:
            try:
                if reply is not None and context is not None:
                    fc.push_message(client, reply, context)
            except Exception as ex:
                _LOG.error("failed to push the reply message", exc_info=ex)
                sub_status, details = fc.SubStatus.FAILED, f"push failed: {ex}"
            fc.push_task_output(
                client=client, context=context, sub_status=sub_status, details=details
            )
            if heartbeat.is_running:
                heartbeat.stop()
            client.close()
            hb_client.close()
            self._invokers.discard(invoker)
            self._invokers.discard(hb_invoker)
        self.tasks += 1
        self.failed += sub_status != fc.SubStatus.COMPLETED

    def _load_app(self, fab_id: str, fab_version: str, fab_hash: str, content: bytes) -> Any:
        """Install the FAB and load its ClientApp once per FAB; later tasks reuse the object."""
        key = (fab_id, fab_version, fab_hash)
        if key not in self._apps:
            if not fc.get_project_dir(fab_id, fab_version, fab_hash).is_dir():
                fc.install_from_fab(content, skip_prompt=True)
            load = fc.get_load_client_app_fn(default_app_ref="", app_path=None, multi_app=True)
            self._apps[key] = load(fab_id, fab_version, fab_hash)
        return self._apps[key]


def main(argv: list[str] | None = None) -> int:
    """`python -m uavfl.client.executor --runtime-api-address HOST:PORT`: serve until SIGTERM."""
    ap = argparse.ArgumentParser(
        prog="python -m uavfl.client.executor",
        description="Warm ClientApp executor for a SuperNode started with --isolation process.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument("--runtime-api-address", required=True, help="SuperNode's Runtime API")
    ap.add_argument(
        "--root-certificates",
        type=Path,
        default=None,
        help="CA certificate of a TLS Runtime API (SuperNode started with --ssl-certfile)",
    )
    ap.add_argument("--poll-min", type=float, default=0.02, help="first poll delay after a task, s")
    ap.add_argument(
        "--poll-max", type=float, default=POLL_MAX_S, help="longest poll delay when idle, s"
    )
    ap.add_argument("--parent-pid", type=int, default=None, help="exit when this process exits")
    ap.add_argument(
        "--doorbell",
        default=None,
        help="name of the doorbell its SuperNode rings when it has a task (client/doorbell.py; "
        f"default: ${DOORBELL_ENV}, else none: polling only)",
    )
    args = ap.parse_args(argv)
    if args.doorbell is None:
        args.doorbell = env.task_doorbell()
    if not fc.internals_usable():  # checked before any Flower internal is imported
        print("executor:", fc.unsupported_message("uavfl's warm executor"), file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    # httpx logs every request at INFO: ~4 polls a second, ~1,400 lines per UAV in a demo
    logging.getLogger("httpx").setLevel(logging.WARNING)
    try:
        ex = WarmExecutor(
            args.runtime_api_address,
            root_certificates=args.root_certificates,
            poll_min_s=args.poll_min,
            poll_max_s=args.poll_max,
            doorbell=args.doorbell,
        )
    except (ValueError, OSError) as err:
        print(f"executor: {err}", file=sys.stderr)
        return 2

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        ex.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if args.parent_pid is not None:
        _watch_parent(args.parent_pid, ex)
    try:
        ex.serve()
    finally:
        ex.close()
        _LOG.info("executor stopped after %d tasks (%d failed)", ex.tasks, ex.failed)
    return 0


# After its node is gone, how long the executor may take to finish the task in hand before it
# exits hard: nobody is left to take the task's output, and a task blocked on a lock or a dead
# connection must not keep the process alive (the launcher's SIGKILL test allows 10 s in all).
ORPHAN_GRACE_S = 3.0


def _watch_parent(pid: int, ex: WarmExecutor) -> None:
    """Stop when the parent is gone (we get re-parented), so no executor outlives its node:
    first as a request (the task in hand finishes), then, after ORPHAN_GRACE_S, by `_exit`.
    It watches on after a stop request too: a node told to stop may die before it reaps us.
    Forked by the zygote (client/zygote.py), the node is not our parent: then it watches the PID."""
    from uavfl.common.processes import alive, exit_once_gone

    forked = os.getppid() != pid
    exit_once_gone(
        (lambda: not alive(pid)) if forked else (lambda: os.getppid() != pid),
        ex.request_stop,
        ORPHAN_GRACE_S,
        "executor: node gone, the task in hand not done in time: exit",
    )


if __name__ == "__main__":
    raise SystemExit(main())
