"""A task doorbell: a forked SuperNode rings its warm executor the moment it has a task for it.

Without it the executor learns of a task only by polling the SuperNode's Runtime API, backing
off from 20 ms to once a second after each task (client/executor.py, `POLL_MAX_S`): ~13 HTTP
requests a round per UAV, each served by the SuperNode, on a machine whose cores the round
already fills, and still up to 1 s late. The doorbell is one datagram on a Linux abstract Unix
socket (no file, nothing to clean up), sent by the SuperNode's loop right after a message and
its objects are stored, just before it waits for the reply (client/zygote.py,
`run_supernode`). The executor then polls on a ring, after a task, and every few seconds in
case a ring was lost. A ring only makes the executor poll now: a ring that is lost, early or
from anyone else costs one poll, so the doorbell changes when a task starts, never what runs.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import select
import socket
import sys

from uavfl.common import env

# The doorbell's name, for the SuperNode the zygote forks and the executor beside it.
DOORBELL_ENV = env.TASK_DOORBELL

AVAILABLE = sys.platform.startswith("linux")  # abstract Unix socket names are Linux's


def new_name() -> str:
    """A fresh doorbell name, unique on this machine (its network namespace)."""
    return f"uavfl-doorbell-{os.getpid()}-{secrets.token_hex(6)}"


def _address(name: str) -> bytes:
    return b"\0" + name.encode()


class Doorbell:
    """The executor's side: a bound datagram socket to wait on, plus a self-pipe so that a
    stop request (from a signal handler) ends the wait at once."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            self._sock.bind(_address(name))
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self.rings = 0

    def wait(self, timeout: float) -> bool:
        """Wait up to `timeout` s for a ring (True) or an `interrupt` / the timeout (False).
        Rings that came while nobody waited are queued, so none between polls is missed."""
        ready, _, _ = select.select([self._sock.fileno(), self._wake_r], [], [], timeout)
        rang = False
        if self._sock.fileno() in ready:
            with contextlib.suppress(BlockingIOError):
                while True:  # one poll answers every ring so far
                    self._sock.recv(64)
                    rang = True
        if rang:
            self.rings += 1
        return rang

    def interrupt(self) -> None:
        """End the current (or next) wait now; safe in a signal handler."""
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def close(self) -> None:
        self._sock.close()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)


class Ringer:
    """The SuperNode's side: `ring()` sends one datagram and never blocks or raises."""

    def __init__(self, name: str) -> None:
        self._address = _address(name)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.setblocking(False)

    def ring(self) -> None:
        # no executor bound yet (it polls on start), or its queue is full (it will poll anyway)
        with contextlib.suppress(OSError):
            self._sock.sendto(b"!", self._address)
