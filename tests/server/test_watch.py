"""Following a run: its status (a `flwr ls`, ~1 CPU-s) is asked only once its rows stop coming."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from uavfl.common.errors import FederationError
from uavfl.server.output import METRICS
from uavfl.server.watch import cause, follow_run


class _Home:
    """Stands in for FlwrHome (a real one runs the `flwr` CLI); counts the status calls."""

    def __init__(self, status: str = "running") -> None:
        self.calls: list[float] = []
        self.status_now = status

    def status(self, run_id: int) -> str:
        self.calls.append(time.monotonic())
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


def test_a_run_whose_rows_stop_is_asked_and_its_failure_is_reported(tmp_path: Path) -> None:
    home = _Home()
    _write_rows(tmp_path, 3, 0.2, then=lambda: setattr(home, "status_now", "finished:failed"))
    t0 = time.monotonic()
    with pytest.raises(FederationError, match=r"ended as 'finished:failed' after 3 round") as err:
        follow_run(home, 1, 10, tmp_path, t0 + 60, idle_poll_s=0.5)  # type: ignore[arg-type]
    assert "RoundFailed" in str(err.value)
    # found within idle_poll_s (or twice the last gap between rows) of the last row, not at the
    # deadline: bounded generously for a loaded machine
    assert time.monotonic() - t0 < 15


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
