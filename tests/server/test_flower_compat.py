"""The Flower compat gate (common/flower_compat.py): one version check, every borrowed name behind
it, and under a Flower release uavfl was not tested on, Flower's public path with one warning.

The version is faked by replacing the function the gate reads it with; the tables are checked
against the installed (tested) Flower, so a renamed internal fails here first.
"""

from __future__ import annotations

import importlib
import logging
from pathlib import Path
from typing import Any

import pytest

from uavfl.common import flower_compat as fc
from uavfl.common.errors import UnsupportedFlowerError
from uavfl.common.flower import executor_for


def _warnings(caplog: pytest.LogCaptureFixture) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.name == "uavfl.flower"]


@pytest.fixture
def untested_flower(monkeypatch: pytest.MonkeyPatch) -> str:
    """The gate sees Flower 1.43.0, and has not warned yet in this process."""
    monkeypatch.setattr(fc, "installed_flower_version", lambda: "1.43.0")
    monkeypatch.setattr(fc, "_warned", False)
    return "1.43.0"


@pytest.mark.parametrize(
    ("version", "tested"),
    [
        ("1.42.0", True),
        ("1.42.0.post1", True),  # a re-upload of a tested release
        ("1.42.0+cpu", True),  # a local build of it
        ("1.42.1", False),  # a patch release counts only once the suite has passed on it
        ("1.43.0", False),
        ("1.42.0rc1", False),
        ("1.42.0.dev3", False),
        ("", False),  # not installed
    ],
)
def test_a_version_is_tested_only_if_its_release_is_in_the_one_constant(
    version: str, tested: bool
) -> None:
    assert fc.is_tested(version) is tested


def test_the_installed_flower_is_tested_and_every_borrowed_name_exists_in_it() -> None:
    assert fc.internals_usable(), fc.installed_flower_version()
    for name, module in fc.BORROWED.items():
        assert hasattr(importlib.import_module(module), name), f"{module}.{name}"
        assert getattr(fc, name) is getattr(importlib.import_module(module), name)
    for module, attrs in fc.PATCHED.items():
        for attr in attrs:
            assert hasattr(importlib.import_module(module), attr), f"{module}.{attr}"


def test_only_the_listed_names_and_attributes_go_through_the_gate() -> None:
    with pytest.raises(AttributeError):
        fc.NotBorrowed  # noqa: B018
    with pytest.raises(KeyError, match="PATCHED"):
        fc.patch("flwr.superlink.main", "create_app", lambda current: current)
    with pytest.raises(KeyError, match="BORROWED"):
        fc.borrowed_module("flwr.server.strategy")


def test_under_a_tested_flower_the_launcher_takes_uavfls_path(
    caplog: pytest.LogCaptureFixture,
) -> None:
    from uavfl.server.superlink import SUPERLINK_CMD, superlink_command

    caplog.set_level(logging.WARNING)
    assert executor_for("warm") == "warm"
    assert executor_for("flower") == "flower"
    assert superlink_command() == SUPERLINK_CMD
    assert _warnings(caplog) == []


def test_under_an_untested_flower_every_choice_is_flowers_public_path_with_one_warning(
    untested_flower: str, caplog: pytest.LogCaptureFixture
) -> None:
    from flwr.superlink.grid import http_grid
    from flwr.supernode import start_client_internal

    from uavfl.client import zygote
    from uavfl.server.flower_pull import bound_reply_pulls
    from uavfl.server.superlink import superlink_command

    caplog.set_level(logging.WARNING)
    # the launcher's and the node's choices: Flower's SuperLink, Flower's SuperExec
    assert executor_for("warm") == "flower"
    assert executor_for("flower") == "flower"
    (exe,) = superlink_command()
    assert Path(exe).name == "flower-superlink"
    # nothing is patched or preloaded: the ServerApp's pull bound, the zygote's internals
    pull, sleeper = http_grid.pull_objects, start_client_internal.time
    assert bound_reply_pulls(10.0) is False
    assert http_grid.pull_objects is pull
    assert fc.preload_client() is False
    with pytest.raises(UnsupportedFlowerError, match="--executor flower"):
        zygote.run_supernode(["--insecure"])
    assert start_client_internal.time is sleeper
    with pytest.raises(UnsupportedFlowerError):
        fc.RuntimeHttpClient  # noqa: B018
    # one warning line for all of these, naming the version and the path taken
    (warned,) = _warnings(caplog)
    text = warned.getMessage()
    assert "\n" not in text and untested_flower in text and "1.42.0" in text
    assert "flower-superlink" in text and "--executor flower" in text


@pytest.mark.federation
def test_an_untested_flower_trains_on_flowers_own_superlink_and_superexec(
    untested_flower: str, tmp_path: Path, caplog: pytest.LogCaptureFixture, leftover_processes: Any
) -> None:
    """A whole (small) run with the launcher seeing an untested Flower: the SuperLink is the
    `flower-superlink` executable, each ClientApp message a new flwr-clientapp process."""
    from uavfl.common.runconfig import RunSettings
    from uavfl.server.launcher import LocalFederation
    from uavfl.server.local_run import train_local

    caplog.set_level(logging.WARNING)
    out = tmp_path / "run"
    rs = RunSettings(
        num_uavs=2,
        num_server_rounds=2,
        out_dir=str(out),
        local_steps=2,
        measurements_per_round=100,
        eval_grid=8,
        eval_draws=100,
        round_timeout=90.0,
        node_wait_timeout=90.0,
    )
    started: dict[str, Any] = {}

    def on_started(fed: LocalFederation) -> None:
        assert fed.superlink is not None
        started["superlink"] = list(fed.superlink.popen.args)  # type: ignore[union-attr]

    res = train_local(rs, "deployment", on_started=on_started)
    assert Path(started["superlink"][0]).name == "flower-superlink", started
    assert [r["round"] for r in res.rows] == [1, 2]
    pids = [int(p) for row in res.rows for p in row["clientapp_pids"]]
    assert len(set(pids)) == len(pids) == 4  # a new process per message: Flower's SuperExec
    for uav in (0, 1):  # each node was told Flower's executor: no warm one beside its SuperNode
        log = (out / "logs" / f"uav-{uav:02d}.log").read_text(errors="replace")
        assert "SuperNode started" in log, log[-2000:]
        assert "ClientApp executor" not in log and "--isolation process" not in log
    assert len(_warnings(caplog)) == 1
    assert leftover_processes(str(out)) == []
