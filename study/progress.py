"""The study's one progress display: timed stage lines and a rich bar per stage, on stderr."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

Advance = Callable[[int], None]


class StageProgress:
    """A sequence of named stages, each with its own transient bar; lines carry elapsed time.

    Not `uavfl.server.progress.RoundProgress`: that one is a single bar fed with a federation's
    metrics rows; the study runs many stages (some without metrics) one after the other.
    """

    def __init__(self) -> None:
        self.console = Console(stderr=True)
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=self.console,
            transient=True,
            disable=not sys.stderr.isatty(),
        )
        self.t0 = time.monotonic()

    def say(self, msg: str) -> None:
        """One line above the bars, stamped with the seconds since the study started."""
        self.console.print(f"[dim]{time.monotonic() - self.t0:7.1f}s[/] {msg}")

    @contextmanager
    def task(self, name: str, total: int) -> Iterator[Advance]:
        """A stage of `total` steps; yields `advance(n=1)`, and logs its start and duration."""
        t = time.monotonic()
        self.say(f"{name} ...")
        with self.progress:
            tid = self.progress.add_task(name, total=total)

            def advance(n: int = 1) -> None:
                self.progress.advance(tid, n)

            yield advance
            self.progress.remove_task(tid)
        self.say(f"{name}: done in {time.monotonic() - t:.1f} s")
