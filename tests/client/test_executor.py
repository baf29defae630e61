"""The warm ClientApp executor against a real SuperLink and a real `--isolation process` SuperNode.

A purpose-built Flower app sends three messages to one node; the second makes the ClientApp
raise. The executor must answer it with Flower's Error reply and go on serving in the same
process, with the ClientApp module loaded once.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from uavfl.server.flwrctl import FlwrHome
from uavfl.server.launcher import LocalFederation, free_port

pytestmark = pytest.mark.federation

_APP = '''
"""Test app: the ClientApp raises when told to; replies say which process served them."""
import json, os, time
from flwr.app import ConfigRecord, Message, MetricRecord, RecordDict
from flwr.clientapp import ClientApp
from flwr.serverapp import Grid, ServerApp

LOADS = [time.time()]  # a new module object per load; the executor should load it once

client = ClientApp()


@client.train()
def train(msg, context):
    if msg.content["config"]["fail"]:
        raise RuntimeError("told to fail")
    return Message(
        RecordDict({"m": MetricRecord({"pid": os.getpid(), "loaded-at": LOADS[0]})}),
        reply_to=msg,
    )


server = ServerApp()


@server.main()
def main(grid: Grid, context):
    while not grid.get_node_ids():
        time.sleep(0.2)
    node = sorted(grid.get_node_ids())[0]
    out = []
    for fail in (False, True, False):
        msg = Message(RecordDict({"config": ConfigRecord({"fail": fail})}), dst_node_id=node,
                      message_type="train")
        (reply,) = grid.send_and_receive([msg], timeout=60)
        if reply.has_error():
            out.append({"error": reply.error.reason})
        else:
            out.append({k: float(v) for k, v in reply.content["m"].items()})
    with open(context.run_config["result"], "w") as fh:
        json.dump(out, fh)
'''


def _write_app(folder: Path, result: Path) -> Path:
    pkg = folder / "exectest"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "apps.py").write_text(_APP)
    (folder / "pyproject.toml").write_text(
        "\n".join(
            [
                "[build-system]",
                'requires = ["hatchling"]',
                'build-backend = "hatchling.build"',
                "[project]",
                'name = "exectest"',
                'version = "1.0.0"',
                "dependencies = []",
                "[tool.hatch.build.targets.wheel]",
                'packages = ["exectest"]',
                "[tool.flwr.app]",
                'publisher = "uavfl-tests"',
                "[tool.flwr.app.components]",
                'serverapp = "exectest.apps:server"',
                'clientapp = "exectest.apps:client"',
                "[tool.flwr.app.config]",
                f"result = {json.dumps(str(result))}",
                "",
            ]
        )
    )
    return folder


def test_a_failing_task_is_reported_and_the_executor_keeps_serving_warm(
    tmp_path: Path, leftover_processes: Any
) -> None:
    out = tmp_path / "exec"
    fed = LocalFederation(out)
    result = tmp_path / "result.json"
    try:
        fed.start_superlink()
        port = free_port()
        env = fed._env("node")
        fed._spawn(
            "supernode",
            [
                str(Path(sys.executable).with_name("flower-supernode")),
                "--insecure",
                "--superlink",
                fed.address,
                "--isolation",
                "process",
                "--port",
                str(port),
            ],
            env,
            uav_id=0,
        )
        executor = fed._spawn(
            "executor",
            [
                sys.executable,
                "-m",
                "uavfl.client.executor",
                "--runtime-api-address",
                f"127.0.0.1:{port}",
            ],
            env,
            uav_id=0,
        )
        home = FlwrHome(fed.flwr_root / "cli", fed.address)
        home.write()
        run_id = home.submit(_write_app(tmp_path / "app", result), _empty_toml(tmp_path))
        deadline = time.monotonic() + 180
        while not result.exists() and time.monotonic() < deadline:
            assert executor.alive(), executor.tail()
            time.sleep(0.5)
        assert result.exists(), f"run {run_id} did not finish:\n{executor.tail(40)}"
        first, failed, third = json.loads(result.read_text())
        assert "told to fail" in failed["error"]
        assert first["pid"] == third["pid"] == executor.popen.pid  # served in the executor
        assert first["loaded-at"] == third["loaded-at"]  # the ClientApp was loaded once
        assert executor.alive()
    finally:
        fed.close()
    assert leftover_processes(str(out)) == []


def _empty_toml(tmp_path: Path) -> Path:
    p = tmp_path / "run-config.toml"
    p.write_text("")
    return p
