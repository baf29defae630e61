"""A fork server for `uavfl node`: torch and the UAV worker imported once, each UAV forked from it.

Why: a UAV worker's own memory is mostly what its imports build, not its data: `import torch`
alone is ~140 MiB of private heap per process (its operator registry, Python objects), and a
UAV worker peaked at ~260 MiB of anonymous memory (measured in docs/bench/fl_scale.txt). A
forked child shares those pages with the zygote copy-on-write, so each UAV pays only for
what it changes (its flight, data log and model).

Every UAV stays its own OS process with its own data folder: the zygote forks one `uavfl node`
per request and then runs exactly what `python -m uavfl node ARGS` runs (the `uavfl` command's
entry point, in the child). The child gets its own session, log file and environment, and
SIGTERM when the zygote dies; the zygote exits when the process that started it dies.

A node forked so also asks the zygote for its two other processes (`supernode`: Flower's own
`flower-supernode` entry point, its two fixed waits shortened (`run_supernode`);
`executor`: client/executor.py, which that SuperNode rings when it has a task,
client/doorbell.py), which import flwr (~1-1.5 CPU-s each as new interpreters: for 10 UAVs
~25 CPU-s before round 1 on 2 cores) and hold ~180 MiB of private heap between them. The
SuperNode follows its node (`follow_pid`): it is SIGTERMed once the node is gone and leaves
ORPHAN_GRACE_S later at the latest; the executor watches its node itself (its --parent-pid).
Both use Flower internals (common/flower_compat.py): a node asks for them only with the warm
executor, which it runs only under a Flower release uavfl was tested on.

Protocol (Unix socket in a private folder, same user only): a JSON line
{"argv": ["node", ...], "env": {...}, "log": PATH}, answered by {"pid": N}; the connection stays
open and gets {"exit": code} when that child exits (common/processes.py: ZygoteChild).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import os
import runpy
import selectors
import signal
import socket
import struct
import sys
import time as _time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavfl.common import env
from uavfl.common import flower_compat as fc
from uavfl.common.processes import alive, die_with_parent, exit_once_gone, set_name

# What the zygote forks (the request's argv[0]) and the name each child takes (/proc/PID/comm)
FORKED = {"node": "uavfl-node", "supernode": "flwr-supernode", "executor": "uavfl-executor"}

_PRELOAD = (
    "numpy",
    "torch",
    "uavfl.client.executor",
    "uavfl.client.cli_node",
    "uavfl.client.worker",
    "uavfl.client.uav",
    "uavfl.client.trainer",
    "uavfl.client.holdout",
    "uavfl.common.model",
    "uavfl.common.runconfig",
    "uavfl.common.scenario",
)


def preload() -> None:
    """Import what every UAV worker imports, and pay torch's first-use cost, in one process."""
    import importlib

    import numpy as np

    for name in _PRELOAD:
        importlib.import_module(name)
    # Flower's SuperNode and what the warm executor borrows (not under an untested Flower:
    # then no node asks for either, common/flower_compat.py)
    fc.preload_client()
    from uavfl.client.trainer import Trainer
    from uavfl.common.flight import Flight
    from uavfl.common.model import ModelSpec, build_model, get_weights
    from uavfl.common.runconfig import TrainConfig
    from uavfl.common.scenario import load_scenario

    # the flight's kernel compiled (or loaded from numba's cache) once, not in every UAV
    Flight.start(load_scenario(None), 0, 1, 0).fly(2)

    spec = ModelSpec()
    xy = np.random.default_rng(0).uniform(0, 1000, size=(64, 2))
    labels = np.zeros(64, dtype=np.int64)
    trainer = Trainer()  # one torch thread: no thread pool exists to be lost in a fork
    trainer.train(
        spec,
        get_weights(build_model(spec)),
        xy,
        labels,
        TrainConfig(local_steps=1),
        np.random.default_rng(0),
    )


def _same_user(conn: socket.socket) -> bool:
    creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    _pid, uid, _gid = struct.unpack("3i", creds)
    return uid == os.getuid()


def _child(
    request: dict[str, Any], zygote: int, closing: list[socket.socket], sel: selectors.BaseSelector
) -> int:
    """In the forked child: become `uavfl node ARGS` with the request's log and environment."""
    sel.close()
    for sock in closing:
        sock.close()
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGCHLD):
        signal.signal(sig, signal.SIG_DFL)
    os.setsid()  # its own process group, like a process the launcher starts itself
    die_with_parent()
    if os.getppid() != zygote:  # the zygote died during the fork
        return 1
    what, args = request["argv"][0], list(request["argv"][1:])
    set_name(FORKED[what])
    log = os.open(request["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(log)
    os.close(null)
    os.environ.clear()
    os.environ.update(request["env"])
    follow = request.get("follow_pid")
    if follow is not None:
        _follow(int(follow))
    try:
        if what == "supernode":
            run_supernode(args, doorbell=env.task_doorbell())
        elif what == "executor":
            from uavfl.client.executor import main as executor_main

            sys.argv = ["uavfl.client.executor", *args]
            return executor_main(args)
        else:
            sys.argv = ["uavfl", *request["argv"]]
            runpy.run_module("uavfl", run_name="__main__", alter_sys=True)
    except SystemExit as done:
        code = done.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except BaseException:
        traceback.print_exc()
        return 1
    return 0


# The SuperNode's fixed waits (flwr/supernode/start_client_internal.py): 3 s between pulls
# when the SuperLink had no message, 0.5 s between looks into its own in-memory state for the
# ClientApp's reply (and for an object's content). Between rounds every node is idle, so a
# round's message waited up to 3 s before its node saw it, and the UAV that replied last in
# one round was likely the one that waited longest in the next; on 2 cores that put ~2 s on
# each round's critical path (docs/bench/demo.txt). An idle pull is one HTTP request to the
# SuperLink (~4 ms of CPU on each side); a look into the state is local and cheap.
SUPERNODE_IDLE_PULL_S = 1.0
SUPERNODE_STATE_POLL_S = 0.05
_START_CLIENT = "flwr.supernode.start_client_internal"


class PacedTime:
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
    `doorbell` name, it rings the executor that waits on it for every message it stores.
    Flower internals: UnsupportedFlowerError under an untested Flower."""
    fc.patch(_START_CLIENT, "time", lambda _time_module: PacedTime())
    if doorbell:
        fc.patch(_START_CLIENT, "_push_messages", lambda push: _ringing(push, doorbell))
    sys.argv = ["flower-supernode", *args]
    fc.flower_supernode()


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


def _follow(pid: int) -> None:
    """In a forked SuperNode: once its node (`pid`) is gone, stop, as its own child would
    (PR_SET_PDEATHSIG follows the zygote here, not the node); the executor's grace, then exit."""
    from uavfl.client.executor import ORPHAN_GRACE_S

    exit_once_gone(
        lambda: not alive(pid),
        lambda: os.kill(os.getpid(), signal.SIGTERM),  # Flower's own shutdown, normally enough
        ORPHAN_GRACE_S,
        f"{FORKED['supernode']}: node {pid} gone, exiting",
    )


def serve(socket_path: Path, parent_pid: int) -> None:
    """Fork one `uavfl node` per request until the parent is gone or SIGTERM."""
    me = os.getpid()
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    socket_path.unlink(missing_ok=True)
    # bound and listening under a temporary name, then renamed: the launcher waits for the
    # path to exist, and a connect between bind and listen would be refused (seen under load)
    staging = socket_path.with_name(socket_path.name + ".new")
    staging.unlink(missing_ok=True)
    listener.bind(str(staging))
    listener.listen(64)
    os.replace(staging, socket_path)
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ)
    waiting: dict[int, socket.socket] = {}  # child PID -> the connection that asked for it

    def stop(_sig: int = 0, _frame: Any = None) -> None:
        # At once, not through interpreter shutdown (tearing down torch's heap took seconds
        # under load): SIGTERM to every node (they stop their own SuperNode and executor).
        for pid in waiting:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGTERM)
        with contextlib.suppress(OSError):
            socket_path.unlink(missing_ok=True)
        os._exit(0)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(f"zygote {me} ready at {socket_path}", flush=True)
    try:
        while os.getppid() == parent_pid:
            if sel.select(timeout=0.2):
                conn, _ = listener.accept()
                conn.settimeout(30.0)
                try:
                    if not _same_user(conn):
                        raise ValueError("a connection from another user")
                    request = json.loads(conn.makefile("rb").readline())
                    if not request.get("argv") or request["argv"][0] not in FORKED:
                        raise ValueError(
                            f"only {', '.join(FORKED)} are forked, not {request.get('argv')}"
                        )
                    sys.stdout.flush()
                    sys.stderr.flush()
                    pid = os.fork()
                    if pid == 0:
                        code = 1
                        try:
                            code = _child(request, me, [listener, conn, *waiting.values()], sel)
                        finally:
                            sys.stdout.flush()
                            sys.stderr.flush()
                            os._exit(code)
                    conn.sendall(json.dumps({"pid": pid}).encode() + b"\n")
                    waiting[pid] = conn
                except (OSError, ValueError) as err:  # one bad request, keep serving
                    print(f"zygote: refused a request: {err}", flush=True)
                    with contextlib.suppress(OSError):
                        conn.sendall(json.dumps({"error": str(err)}).encode() + b"\n")
                    conn.close()
            _reap(waiting)
    finally:
        stop()  # the parent is gone (or an error): the nodes go with the zygote


def _reap(waiting: dict[int, socket.socket]) -> None:
    """Tell each exited child's requester its exit code."""
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        conn = waiting.pop(pid, None)
        if conn is not None:
            with contextlib.suppress(OSError):  # the requester may be gone
                code = os.waitstatus_to_exitcode(status)
                conn.sendall(json.dumps({"exit": code}).encode() + b"\n")
            conn.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m uavfl.client.zygote", description=__doc__)
    ap.add_argument("--socket", type=Path, required=True, help="Unix socket to listen on")
    ap.add_argument("--parent-pid", type=int, required=True, help="exit when this process exits")
    args = ap.parse_args(argv)
    set_name("uavfl-zygote")
    preload()
    # Copy-on-write stays shared only if the children's cyclic GC does not write to the
    # preloaded objects' GC headers: freeze them into the permanent generation first.
    gc.freeze()
    serve(args.socket, args.parent_pid)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
