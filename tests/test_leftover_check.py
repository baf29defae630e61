"""The suite's leftover-process check (tests/conftest.py): a live process is reported, a dead
one (exited, zombie or reaped) is not, and a PID a test saw is reported while it lives."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator

import pytest

from tests.conftest import identify, processes_mentioning


def _state(pid: int) -> str:
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().rsplit(")", 1)[1].split()[0]


@pytest.fixture
def child() -> Iterator[tuple[subprocess.Popen[bytes], str]]:
    """A sleeping child whose environment carries a marker no other process has."""
    marker = f"leftover-check-{uuid.uuid4().hex}"
    proc = subprocess.Popen(
        [sys.executable, "-c", "import time; time.sleep(60)"],
        env={**os.environ, "UAVFL_TEST_MARKER": marker},
    )
    try:
        yield proc, marker
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


def _until_zombie(pid: int) -> None:
    for _ in range(200):  # SIGKILL is delivered at once; bounded at 10 s anyway
        if _state(pid) == "Z":
            return
        time.sleep(0.05)
    raise AssertionError(f"{pid} did not exit within 10 s of SIGKILL")


def test_a_live_process_is_reported_and_a_dead_one_is_not(
    child: tuple[subprocess.Popen[bytes], str],
) -> None:
    proc, marker = child
    assert [pid for pid, _ in processes_mentioning(marker)] == [proc.pid]
    os.kill(proc.pid, signal.SIGKILL)
    _until_zombie(proc.pid)  # exited, not reaped: its /proc entry is still there
    assert processes_mentioning(marker) == []
    proc.wait(timeout=10)
    assert processes_mentioning(marker) == []


def test_a_seen_pid_is_reported_while_alive_whatever_it_mentions(
    child: tuple[subprocess.Popen[bytes], str],
) -> None:
    proc, _ = child
    nothing = f"mentioned-by-no-process-{uuid.uuid4().hex}"
    assert processes_mentioning(nothing) == []
    seen = identify({proc.pid})
    assert [pid for pid, _ in processes_mentioning(nothing, seen)] == [proc.pid]
    assert [pid for pid, _ in processes_mentioning(nothing, {proc.pid})] == [proc.pid]
    # a PID whose start time differs is another process that got the number: not reported
    assert processes_mentioning(nothing, {proc.pid: "1"}) == []
    os.kill(proc.pid, signal.SIGKILL)
    _until_zombie(proc.pid)
    assert processes_mentioning(nothing, seen) == []
    proc.wait(timeout=10)
    assert processes_mentioning(nothing, seen) == []
