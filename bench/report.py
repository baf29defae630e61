"""The header every benchmark's output starts with, and its `--out FILE` option.

A number in docs/bench/ is only worth what the command that made it: each bench/*.py calls
`start(args.out)` right after parsing its arguments. That prints (and, with `--out FILE`, writes
to FILE too, with everything the benchmark prints after it) a header of

    # $ python -m bench.NAME ARGS...           the exact command line
    # commit 1a2b3c4 (dirty)                    `git rev-parse --short HEAD`, "dirty" if the tree is
    # 2026-12-24 07:40 UTC, load average ...   when, and how busy the machine was, on how many cores

and, when the benchmark ends (`finish()`, or at interpreter exit), one line with the load average
at the end, since the machine these ran on was shared and its load moved the wall times.
"""

from __future__ import annotations

import argparse
import atexit
import datetime as dt
import os
import shlex
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

REPO = Path(__file__).resolve().parent.parent


def command_line(argv: Sequence[str] | None = None, module: str | None = None) -> str:
    """The command as it was typed from the repository root: `python -m MODULE ARGS`."""
    args = list(sys.argv[1:] if argv is None else argv)
    if module is None:
        spec = getattr(sys.modules.get("__main__"), "__spec__", None)
        module = spec.name if spec is not None else Path(sys.argv[0]).stem
    return "python -m " + " ".join([module, *map(shlex.quote, args)])


def commit() -> str:
    """The short commit of the repository, with " (dirty)" when tracked files differ from it."""

    def git(*a: str) -> str:
        try:
            out = subprocess.run(["git", "-C", str(REPO), *a], capture_output=True, text=True)
        except OSError:
            return ""
        return out.stdout.strip() if out.returncode == 0 else ""

    head = git("rev-parse", "--short", "HEAD") or "unknown (not a git checkout)"
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return head + (" (dirty)" if dirty else "")


def load() -> str:
    """The 1/5/15-minute load averages and the core count, as one phrase."""
    la = os.getloadavg()
    return f"load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} on {os.cpu_count()} cores"


def header(argv: Sequence[str] | None = None, module: str | None = None) -> str:
    """The three header lines (command, commit, date and load), each starting with '# '."""
    now = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"# $ {command_line(argv, module)}\n# commit {commit()}\n# {now}, {load()}\n"


def add_out_option(ap: argparse.ArgumentParser) -> None:
    """The `--out FILE` option every benchmark takes."""
    ap.add_argument(
        "--out",
        default=None,
        metavar="FILE",
        help="also write the output, after a header (command, commit, load), to FILE",
    )


class _Tee:
    """stdout that also writes to a file (line-buffered, so a killed run keeps what it printed)."""

    def __init__(self, term: TextIO, file: TextIO) -> None:
        self.term, self.file = term, file

    def write(self, s: str) -> int:
        self.file.write(s)
        return self.term.write(s)

    def flush(self) -> None:
        self.file.flush()
        self.term.flush()

    def __getattr__(self, name: str) -> object:  # isatty, fileno, encoding ... of the terminal
        return getattr(self.term, name)


@dataclass
class _Run:
    """The benchmark being reported: nesting depth, its file and the terminal's stdout."""

    depth: int = 0
    file: TextIO | None = None
    term: TextIO | None = None


_run = _Run()


def start(out: str | None, argv: Sequence[str] | None = None, module: str | None = None) -> str:
    """Print the header (to FILE as well when `out` is given, then tee stdout there); returns it."""
    text = header(argv, module)
    _run.depth += 1
    if _run.depth == 1:
        atexit.register(finish)
        if out:
            _run.file = open(out, "w", buffering=1, encoding="utf-8")  # noqa: SIM115 (finish)
            _run.term = sys.stdout
            sys.stdout = _Tee(sys.stdout, _run.file)  # type: ignore[assignment]
    # (a benchmark run inside another, as bench.load runs bench.startup, prints its own header)
    print(text, end="", flush=True)
    return text


def finish() -> None:
    """Print the load at the end; the outermost benchmark restores stdout and closes its file."""
    if _run.depth == 0:
        return
    _run.depth -= 1
    if _run.depth:
        return
    print(f"# done {dt.datetime.now(dt.UTC).strftime('%H:%M UTC')}, {load()}", flush=True)
    if _run.file is not None:
        sys.stdout = _run.term  # type: ignore[assignment]
        _run.file.close()
        _run.file = _run.term = None
