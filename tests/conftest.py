"""Shared test fixtures: a private cache for ground-truth grids, process-leak checks, `uavfl` in
process; and how the suite shares the machine under pytest-xdist."""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from uavfl.common.processes import start_time

# The suite runs on three pytest-xdist workers (`-n 3` in pyproject's addopts): most tests wait
# on the processes they start (Flower polls, round timeouts, process start-up), so one worker
# left half of the two cores idle (measured: 2 workers still used ~58% of them). Whole modules go
# to one worker (`--dist loadscope`), so a module's expensive fixture (a federation, a reproduce
# sweep, a browser) is built once; in the order below (`--no-loadscope-reorder`), not by size.


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The modules that start federations first (they take ~70% of the time), each module's tests
    in their own order: the workers then finish close together instead of one running the
    longest module while the other is idle."""
    heavy = {_module(i) for i in items if i.get_closest_marker("federation")}
    items.sort(key=lambda i: 0 if _module(i) in heavy else 1)


def _module(item: pytest.Item) -> str:
    return item.nodeid.split("::")[0]


class _MachineShare:
    """A readers-writer lock over the workers (flock on files in the run's shared temp root):
    every test holds it shared, a section that bounds a wall time holds it exclusively. A gate
    keeps new shared takers out while an exclusive taker waits, so it is not starved."""

    def __init__(self, root: Path) -> None:
        self._gate = open(root / "alone.gate", "a")  # noqa: SIM115 - held for the worker's life
        self._lock = open(root / "alone.lock", "a")  # noqa: SIM115

    def take(self, mode: int) -> None:
        fcntl.flock(self._gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(self._lock, mode)
        finally:
            fcntl.flock(self._gate, fcntl.LOCK_UN)

    def release(self) -> None:
        fcntl.flock(self._lock, fcntl.LOCK_UN)

    @contextlib.contextmanager
    def alone(self) -> Iterator[None]:
        self.release()  # first let go of the shared hold: two waiting upgraders cannot deadlock
        self.take(fcntl.LOCK_EX)
        try:
            yield
        finally:
            self.release()
            self.take(fcntl.LOCK_SH)


_share: _MachineShare | None = None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    """Under xdist every test holds the machine share from its setup (module fixtures included)
    to its teardown."""
    global _share
    if "PYTEST_XDIST_WORKER" not in os.environ:
        return (yield)
    if _share is None:
        root = item.config._tmp_path_factory.getbasetemp().parent  # type: ignore[attr-defined]
        _share = _MachineShare(root)
    _share.take(fcntl.LOCK_SH)
    try:
        return (yield)
    finally:
        _share.release()


@pytest.fixture
def alone() -> Any:
    """`with alone():` runs a section with no other test running on the machine: for the few
    checks of a wall time the issue sets (every process stopped within 10 s of a SIGKILL)."""
    return _share.alone if _share is not None else contextlib.nullcontext


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Truth grids are cached per session (and inherited by the processes tests start)."""
    if "UAVFL_CACHE" not in os.environ:
        os.environ["UAVFL_CACHE"] = str(tmp_path_factory.mktemp("uavfl-cache"))


@pytest.fixture
def leftover_processes():  # type: ignore[no-untyped-def]
    """A function listing live processes that mention a string, or that a test saw (by PID)."""
    return processes_mentioning


def identify(pids: Iterable[int]) -> dict[int, str]:
    """PID -> start time of the given processes still there: what `processes_mentioning`'s
    `seen` compares, so a PID the kernel has since given to a new process is not taken for
    the one a test saw."""
    return {pid: t for pid in pids if (t := start_time(pid))}


def _alive(pid: int) -> bool:
    """Running, sleeping or stopped: not gone, and not a zombie (exited, not yet reaped)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X", "x")


def processes_mentioning(
    text: str, seen: Iterable[int] | Mapping[int, str] = ()
) -> list[tuple[int, bytes]]:
    """(PID, command line) of live processes whose cmdline or environment mention `text`,
    and of those in `seen` still alive whatever they mention: e.g. a launcher's descendants
    recorded before it was killed, some of which (a forked SuperNode, Ray's workers) need not
    name the run's folder. `seen` as `identify(pids)` also checks each PID's start time."""
    me = os.getpid()
    started = seen if isinstance(seen, Mapping) else dict.fromkeys(seen, "")
    hits: dict[int, bytes] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == me:
            continue
        pid = int(d.name)
        try:
            cmdline = (d / "cmdline").read_bytes()
            blob = cmdline + (d / "environ").read_bytes()
        except OSError:  # gone meanwhile, or another user's
            cmdline = blob = b""
        was_seen = pid in started and started[pid] in ("", start_time(pid))
        if (was_seen or (blob and text.encode() in blob)) and _alive(pid):
            hits[pid] = cmdline.replace(b"\0", b" ")[:200]
    return sorted(hits.items())


@dataclass
class Ran:
    returncode: int
    stdout: str
    stderr: str


@pytest.fixture
def uavfl(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> Any:
    """Run `uavfl ARGS` in this process (argparse exits included) from a given folder."""

    from uavfl.cli import main

    def run(*args: str, cwd: Path) -> Ran:
        monkeypatch.chdir(cwd)
        capsys.readouterr()
        try:
            code = main(list(args))
        except SystemExit as stop:
            code = int(stop.code or 0)
        out, err = capsys.readouterr()
        return Ran(code, out, err)

    return run
