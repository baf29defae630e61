"""Rich progress display for training: round k/R, loss, MAE, elapsed, service events."""

from __future__ import annotations

import sys
import time
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


class RoundProgress:
    """A progress bar fed with metrics rows; events are printed above it."""

    def __init__(self, rounds: int, title: str) -> None:
        self.console = Console(stderr=True)
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("loss {task.fields[loss]}  MAE {task.fields[mae]}"),
            TimeElapsedColumn(),
            console=self.console,
            disable=not sys.stderr.isatty(),
        )
        self.task = self.progress.add_task(title, total=rounds, loss="-", mae="-")
        self.t0 = time.monotonic()

    def __enter__(self) -> RoundProgress:
        self.progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.progress.stop()

    def event(self, msg: str) -> None:
        self.console.print(f"[dim]{time.monotonic() - self.t0:7.1f}s[/] {msg}")

    def round(self, row: dict[str, Any]) -> None:
        self.progress.update(
            self.task,
            completed=row["round"],
            loss=f"{row['train_loss']:.4f}",
            mae=f"{row['mae']:.4f}",
        )
        if not self.progress.live.is_started or self.progress.disable:
            self.event(
                f"round {row['round']}/{self.progress.tasks[0].total:.0f}  "
                f"loss {row['train_loss']:.4f}  MAE {row['mae']:.4f}  "
                f"({row['round_s']:.2f} s, {row['uavs_answered']} UAVs)"
            )
