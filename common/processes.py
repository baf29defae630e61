"""Process trees on Linux: dying with the parent, descendants from /proc, stop, kill, reap, fork."""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from uavfl.common import env


def _load_libc() -> Any:
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None


_LIBC = _load_libc()  # loaded before any fork: a preexec_fn may only make the prctl call
CAN_DIE_WITH_PARENT = _LIBC is not None
# Set by the launcher for a node the zygote forks: the zygote's socket, so that the node's
# SuperNode and executor are forked by it too (client/zygote.py).
ZYGOTE_SOCKET_ENV = env.ZYGOTE_SOCKET


def die_with_parent() -> None:
    """preexec_fn: the child gets SIGTERM when the process that started it dies (Linux).

    So a launcher killed with SIGKILL orphans nothing: each SuperLink and `uavfl node` stops
    on its own (they stop their own children: Flower's SuperExec and ClientApps watch their
    parent, and `uavfl node` stops its SuperNode and executor).
    """
    if _LIBC is not None:
        _LIBC.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def descendants(pid: int) -> set[int]:
    """All live descendants of pid, from /proc (children first found by parent PID)."""
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError, ValueError, IndexError):
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {c for c, p in parent.items() if p in frontier and c not in found}
        found |= frontier
    return found


def start_time(pid: int) -> str:
    """A process's start time (field 22 of /proc/PID/stat), '' if it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return ""


def kill_and_reap(pids: set[int], timeout: float = 10.0) -> None:
    """SIGKILL the given PIDs (if still alive) and wait until they are gone."""
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + timeout
    for pid in pids:
        while time.monotonic() < deadline and alive(pid):
            time.sleep(0.05)


class Stoppable(Protocol):
    """A child process as `stop` sees it: subprocess.Popen, or a ZygoteChild."""

    def poll(self) -> int | None: ...
    def terminate(self) -> None: ...
    def kill(self) -> None: ...
    def wait(self, timeout: float | None = None) -> int: ...


def stop(*procs: Stoppable, grace_s: float = 15.0, kill_wait_s: float = 10.0) -> None:
    """Stop child processes: SIGTERM to each one still running, then wait for all of them
    together up to `grace_s`; SIGKILL whichever is still there and reap it (up to
    `kill_wait_s`). Raises subprocess.TimeoutExpired only if a SIGKILLed process outlives that.
    """
    for p in procs:
        if p.poll() is None:
            p.terminate()
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=kill_wait_s)


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def exit_once_gone(
    gone: Callable[[], bool], stop: Callable[[], None], grace_s: float, last_words: str
) -> None:
    """Watch until `gone()` (polled every 0.5 s), then `stop()` and, if this process is still
    here `grace_s` later, `os._exit(3)` after writing `last_words` to stderr (os.write, not
    logging: the thread in hand may hold the logging lock). Runs in a daemon thread of its own:
    a process whose owner died must not outlive it, even when its normal stop hangs."""

    def watch() -> None:
        while not gone():
            time.sleep(0.5)
        stop()
        time.sleep(grace_s)  # a normal stop ends the process (and this thread) before
        os.write(2, last_words.encode() + b"\n")
        os._exit(3)

    threading.Thread(target=watch, name="uavfl-owner-watch", daemon=True).start()


def set_name(name: str) -> None:
    """Set this process's name (/proc/PID/comm, 15 bytes): a forked child has no own cmdline."""
    if _LIBC is not None:
        _LIBC.prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME


class ZygoteChild:
    """A process forked by a zygote (client/zygote.py) on request, seen like a Popen.

    The zygote is its parent, not this process: the zygote reports its exit code over the
    connection that asked for it (one JSON line {"exit": code}). If the zygote is gone first,
    the code is unknown (-1) once the process itself is gone.
    """

    def __init__(
        self,
        socket_path: str,
        argv: list[str],
        env: dict[str, str],
        log: Path,
        follow_pid: int | None = None,
    ) -> None:
        self.args = argv
        self.returncode: int | None = None
        self._buf = b""
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(60.0)
        try:
            self._sock.connect(socket_path)
            request: dict[str, Any] = {"argv": argv, "env": env, "log": str(log)}
            if follow_pid is not None:  # the child stops once this process is gone
                request["follow_pid"] = follow_pid
            self._sock.sendall(json.dumps(request).encode() + b"\n")
            reply = self._line(60.0)
        except OSError:
            self._sock.close()
            raise
        if reply is None or "pid" not in reply:
            self._sock.close()
            raise OSError(f"the zygote did not fork {argv[:1]}: {reply}")
        self.pid = int(reply["pid"])

    def _line(self, timeout: float) -> dict[str, Any] | None:
        """The next JSON line from the zygote within `timeout` s; None if none (yet).

        Raises EOFError once the zygote has closed the connection.
        """
        deadline = time.monotonic() + timeout
        while b"\n" not in self._buf:
            left = max(0.0, deadline - time.monotonic())  # 0: look once, do not wait
            if not select.select([self._sock], [], [], left)[0]:
                return None
            chunk = self._sock.recv(4096)
            if not chunk:
                raise EOFError
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return dict(json.loads(line))

    def poll(self, timeout: float = 0.0) -> int | None:
        if self.returncode is not None:
            return self.returncode
        try:
            msg = self._line(timeout)
        except (EOFError, OSError):  # the zygote is gone: the child follows it (PDEATHSIG)
            if not alive(self.pid):
                self.returncode = -1
                self._sock.close()
            elif timeout:
                time.sleep(min(timeout, 0.05))
            return self.returncode
        if msg is not None and "exit" in msg:
            self.returncode = int(msg["exit"])
            self._sock.close()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = 0.2 if deadline is None else min(0.2, deadline - time.monotonic())
            code = self.poll(max(0.0, left))
            if code is not None:
                return code
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)

    def terminate(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            if self.returncode is None:
                os.kill(self.pid, signal.SIGTERM)

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            if self.returncode is None:
                os.kill(self.pid, signal.SIGKILL)
