"""The `flwr` CLI driver: a timed-out call is retried, then fails with one line of uavfl's own.

Real `flwr` processes (no mock of subprocess); each is stopped by subprocess.run's timeout.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from uavfl.common.errors import FederationError, FlowerCommandError
from uavfl.server.flwrctl import FlwrHome
from uavfl.server.launcher import free_port


def test_a_flwr_call_that_keeps_timing_out_is_retried_then_raises_one_line(
    tmp_path: Path, leftover_processes: Any
) -> None:
    # 50 ms is far less than the `flwr` CLI needs to start (python + its imports): every
    # attempt must time out.
    home = FlwrHome(
        tmp_path / "home", f"127.0.0.1:{free_port()}", cli_timeout_s=0.05, cli_attempts=3
    )
    home.write()
    t0 = time.monotonic()
    with pytest.raises(FlowerCommandError) as info:
        home.status(7)
    assert time.monotonic() - t0 >= 3 * 0.05  # three attempts, each waited out
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("`flwr ls` did not answer within 0.05 s (3 times): ")
    assert home.address in msg
    assert isinstance(info.value, FederationError)  # the launcher and CLI report it as such
    assert leftover_processes(str(tmp_path / "home")) == []  # each timed-out flwr was killed


def test_submit_is_not_retried(tmp_path: Path, leftover_processes: Any) -> None:
    # `flwr run` may have submitted the run before it timed out: a second try could run twice.
    home = FlwrHome(
        tmp_path / "home", f"127.0.0.1:{free_port()}", cli_timeout_s=0.025, cli_attempts=3
    )
    home.write()
    (tmp_path / "app").mkdir()
    once = r"^`flwr run` did not answer within 0.05 s \(once\)"
    with pytest.raises(FlowerCommandError, match=once):
        home.submit(tmp_path / "app", tmp_path / "rc.toml")
    assert leftover_processes(str(tmp_path / "home")) == []


def test_a_call_in_time_is_not_an_error(tmp_path: Path) -> None:
    # The same call with time to run: no SuperLink there, so no status, and no exception.
    home = FlwrHome(tmp_path / "home", f"127.0.0.1:{free_port()}", cli_timeout_s=120.0)
    home.write()
    assert home.status(7) == ""
