"""Following a run: its status (a `flwr ls`, ~1 CPU-s) is asked only once its rows stop coming."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from uavfl.common.errors import FederationError
from uavfl.server import watch
from uavfl.server.output import METRICS, read_metrics
from uavfl.server.watch import cause, follow_run


class _Home:
    """Stands in for FlwrHome (a real one runs the `flwr` CLI); counts the status calls."""

    def __init__(self, status: str = "running") -> None:
        self.calls: list[float] = []
        self.status_now = status

    clock: Any = time  # a test's virtual clock replaces it

    def status(self, run_id: int) -> str:
        self.calls.append(self.clock.monotonic())
        return self.status_now

    def log(self, run_id: int) -> str:
        return "ERROR : ServerApp raised RoundFailed('round 3: 0 UAV(s) answered')"


def _write_rows(out: Path, n: int, every_s: float, then: Any = None) -> threading.Thread:
    def run() -> None:
        for r in range(1, n + 1):
            time.sleep(every_s)
            with open(out / METRICS, "a") as fh:
                fh.write(json.dumps({"round": r}) + "\n")
        if then:
            then()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_a_run_whose_rows_keep_coming_is_not_asked_its_status(tmp_path: Path) -> None:
    home = _Home()
    _write_rows(tmp_path, 12, 0.25)
    seen: list[int] = []
    rows = follow_run(
        home,  # type: ignore[arg-type]
        1,
        12,
        tmp_path,
        time.monotonic() + 60,
        on_round=lambda r: seen.append(r["round"]),
        idle_poll_s=0.6,
        until_last_row=True,
    )
    assert [r["round"] for r in rows] == seen == list(range(1, 13))
    # asked once at the start; with one every 0.6 s it would be ~5 times over these ~3 s
    assert len(home.calls) == 1


class _Clock:
    """Virtual time for server/watch.py: `sleep` advances it, and writes the metrics rows that
    are due by then (one every `every_s`, `n` of them), then ends the run as `then_status`."""

    def __init__(self, out: Path, home: _Home, n: int, every_s: float, then_status: str) -> None:
        self.now, self.out, self.home = 0.0, out, home
        self.due = [every_s * r for r in range(1, n + 1)]
        self.then_status, self.last_row_at = then_status, 0.0

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds
        while self.due and self.due[0] <= self.now:
            self.last_row_at = self.due.pop(0)
            with open(self.out / METRICS, "a") as fh:
                fh.write(json.dumps({"round": len(read_metrics(self.out)) + 1}) + "\n")
            if not self.due:
                self.home.status_now = self.then_status


def test_a_run_whose_rows_stop_is_asked_and_its_failure_is_reported(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    home = _Home()
    clock = _Clock(tmp_path, home, 3, 0.2, "finished:failed")
    monkeypatch.setattr(watch, "time", clock)
    home.clock = clock  # status calls are stamped in virtual time
    with pytest.raises(FederationError, match=r"ended as 'finished:failed' after 3 round") as err:
        follow_run(home, 1, 10, tmp_path, 60.0, idle_poll_s=0.5)  # type: ignore[arg-type]
    assert "RoundFailed" in str(err.value)
    # found within idle_poll_s (0.5 s: twice the last gap between rows is less) plus one
    # 0.25 s pass of the last row, in virtual time: not at the deadline (60 s)
    assert clock.last_row_at == pytest.approx(0.6)
    assert clock.now - clock.last_row_at <= 0.5 + 0.25 + 1e-9, clock.now


# The end of a real ServerApp log (Flower 1.42.0): its exception is not named *Error.
FLOWER_LOG = """\
\x1b[92mINFO \x1b[0m:      aggregate_train: Received 2 results and 0 failures
\x1b[91mERROR \x1b[0m:     ServerApp raised an exception
Traceback (most recent call last):
  File "/x/flwr/superlink/runtime/run_serverapp.py", line 221, in run_serverapp
    context = run_(
  File "/x/flwr/serverapp/strategy/strategy_utils.py", line 201, in validate_message_reply
    raise InconsistentMessageReplies(
flwr.serverapp.exception.InconsistentMessageReplies: Expected exactly one ArrayRecord in replies.
\x1b[91mERROR \x1b[0m:     Exit Code: 200

The strategy received replies that cannot be aggregated.
\x1b[92mINFO \x1b[0m:      Printing logstream for run_id `1`
"""


def test_the_cause_of_a_failed_run_is_the_exception_that_ended_its_last_traceback() -> None:
    assert cause(FLOWER_LOG) == (
        "InconsistentMessageReplies: Expected exactly one ArrayRecord in replies."
    )
    assert cause("x\nValueError: bad value\nlast words") == "ValueError: bad value"
    assert cause("only a line") == "only a line"
