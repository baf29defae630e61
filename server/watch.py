"""Following a submitted run to its end: new metrics rows as they land, then the final status."""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavfl.common.errors import FederationError
from uavfl.server.flwrctl import FlwrHome
from uavfl.server.output import read_metrics


def follow_run(
    home: FlwrHome,
    run_id: int,
    rounds: int,
    out_dir: Path,
    deadline: float,
    on_round: Callable[[dict[str, Any]], None] | None = None,
    check: Callable[[], None] | None = None,
    idle_poll_s: float = 5.0,
    until_last_row: bool = False,
) -> list[dict[str, Any]]:
    """Block until run `run_id` is finished; return the metrics rows of `out_dir`.

    Rows are read from `out_dir/metrics.jsonl` (visible when the folder is shared with the
    ServerApp) and passed to `on_round` once each. `check` runs every pass and may raise to
    stop following (e.g. a local process died). Each `flwr ls` costs ~0.8-1.2 CPU-s (it
    imports flwr), so while rows keep coming the status is asked only once a round takes
    twice as long as the one before (and at least `idle_poll_s`): a run whose rows come is
    alive. Asked every 5 s, a 20-round demo paid ~60 calls, ~70 CPU-s on 2 cores.
    Raises FederationError when the run fails, or is stopped at `deadline` (monotonic time).
    `until_last_row`: return as soon as the last round's row is there (the ServerApp writes the
    round's model before its row, so the run's results are complete), without waiting for the
    SuperLink to report the run finished: a local launcher stops its processes at once.
    """
    seen = 0
    next_status = 0.0
    last_row = 0.0  # monotonic time the last new row was seen
    rows: list[dict[str, Any]] = []

    def drain() -> None:
        nonlocal seen, rows, next_status, last_row
        rows = read_metrics(out_dir) if out_dir.is_dir() else []
        for row in rows[seen:]:
            if on_round:
                on_round(row)
        if len(rows) > seen:  # the run is alive: ask its status only once rows stop coming
            now = time.monotonic()
            gap = now - last_row if last_row else 0.0
            last_row = now
            next_status = max(next_status, now + max(idle_poll_s, 2.0 * gap))
        seen = len(rows)

    while True:
        drain()
        if until_last_row and seen >= rounds:
            return rows
        if check:
            check()
        now = time.monotonic()
        if now >= next_status:
            status = home.status(run_id)
            next_status = now + (0.5 if seen >= rounds else idle_poll_s)
            if status.startswith("finished"):
                drain()
                if status != "finished:completed" or (out_dir.is_dir() and seen < rounds):
                    log = home.log(run_id)
                    raise FederationError(
                        f"run {run_id} ended as {status!r} after {seen} round(s): "
                        f"{cause(log)[:300]}",
                        detail=log[-3000:],
                    )
                return rows
        if now > deadline:
            home.stop(run_id)
            raise FederationError(
                f"run {run_id} did not finish in time ({seen} of {rounds} round(s) done); "
                "it was stopped: raise --round-timeout or check the UAVs' logs"
            )
        time.sleep(0.25)


_EXCEPTION_LINE = re.compile(r"^\s*(?:[\w.]+\.)?(\w+(?:Error|Exception|Failed|Failure)): (.+)$")


def cause(log: str) -> str:
    """The last exception of a ServerApp log (`Class: message`), else its last line.

    The line that ends the last traceback (the first one not indented after it) wins: Flower's
    own exceptions are not all named *Error (e.g. InconsistentMessageReplies)."""
    raw = log.splitlines()
    starts = [i for i, ln in enumerate(raw) if ln.startswith("Traceback (most recent call last)")]
    if starts:
        for ln in raw[starts[-1] + 1 :]:
            if ln.strip() and not ln[0].isspace():
                m = re.match(r"^(?:[\w.]+\.)?(\w+): (.+)$", ln.strip())
                if m:
                    return f"{m.group(1)}: {m.group(2)}"
                break
    lines = [ln.strip() for ln in raw if ln.strip()]
    for line in reversed(lines):
        m = _EXCEPTION_LINE.match(line)
        if m:
            return f"{m.group(1)}: {m.group(2)}"
    return lines[-1] if lines else "the ServerApp printed nothing"
