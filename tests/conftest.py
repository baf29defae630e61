"""Shared test fixtures: a private cache for ground-truth grids, process-leak checks, `uavfl` in
process."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Truth grids are cached per session (and inherited by the processes tests start)."""
    if "UAVFL_CACHE" not in os.environ:
        os.environ["UAVFL_CACHE"] = str(tmp_path_factory.mktemp("uavfl-cache"))


@pytest.fixture
def leftover_processes():  # type: ignore[no-untyped-def]
    """A function listing live PIDs whose cmdline or environment mention a string."""
    return processes_mentioning


def processes_mentioning(text: str) -> list[tuple[int, bytes]]:
    """(PID, command line) of live processes whose cmdline or environment mention `text`."""
    hits = []
    me = os.getpid()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == me:
            continue
        try:
            blob = (d / "cmdline").read_bytes() + (d / "environ").read_bytes()
            state = (d / "stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        if state != "Z" and text.encode() in blob:
            hits.append((int(d.name), (d / "cmdline").read_bytes().replace(b"\0", b" ")[:200]))
    return hits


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
