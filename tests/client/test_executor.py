"""The warm ClientApp executor against a real SuperLink and a real `--isolation process` SuperNode.

A purpose-built Flower app sends three messages to one node; the second makes the ClientApp
raise. The executor must answer it with Flower's Error reply and go on serving in the same
process, with the ClientApp module loaded once; also over a TLS Runtime API (the SuperNode's
`--ssl-certfile`, the executor's `--root-certificates`). Over plain HTTP the SuperNode runs as
the zygote runs it (client/zygote.py `run_supernode`) and rings the executor's
doorbell, and the executor polls only every 300 s: the rings alone must bring it each task.

The executor is built on Flower 1.42.0 internals (common/flower_compat.py): under a Flower
release uavfl was not tested on it must refuse to start with one line that names
`--executor flower`, and no uavfl module but common/flower_compat.py may import Flower internals.
"""

from __future__ import annotations

import ast
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from uavfl.client import doorbell
from uavfl.common.errors import UnsupportedFlowerError
from uavfl.server.flwrctl import FlwrHome
from uavfl.server.launcher import LocalFederation, free_port

ROOT = Path(__file__).resolve().parents[2]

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


@pytest.mark.federation
@pytest.mark.parametrize("runtime_api", ["insecure", "tls"])
def test_a_failing_task_is_reported_and_the_executor_keeps_serving_warm(
    tmp_path: Path, leftover_processes: Any, runtime_api: str
) -> None:
    out = tmp_path / "exec"
    fed = LocalFederation(out)
    result = tmp_path / "result.json"
    node_tls: list[str] = []
    exec_tls: list[str] = []
    if runtime_api == "tls":  # the SuperNode's Runtime API serves TLS; the executor verifies it
        certs = _make_certs(tmp_path / "certs")
        node_tls = [
            "--ssl-certfile",
            str(certs / "server.pem"),
            "--ssl-keyfile",
            str(certs / "server.key"),
            "--ssl-ca-certfile",
            str(certs / "ca.crt"),
        ]
        exec_tls = ["--root-certificates", str(certs / "ca.crt")]
    supernode = [str(Path(sys.executable).with_name("flower-supernode"))]
    polls: list[str] = []
    try:
        fed.start_superlink()
        port = free_port()
        env = fed._env("node")
        if runtime_api == "insecure" and doorbell.AVAILABLE:
            # Flower's SuperNode as the zygote runs it (paced, ringing the executor's doorbell);
            # the executor polls only every 300 s, so only the rings can serve the three tasks
            supernode = [sys.executable, "-c", _RINGING_SUPERNODE]
            env[doorbell.DOORBELL_ENV] = doorbell.new_name()
            polls = ["--poll-min", "300", "--poll-max", "300"]
        fed._spawn(
            "supernode",
            [
                *supernode,
                "--insecure",
                "--superlink",
                fed.address,
                "--isolation",
                "process",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                *node_tls,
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
                *exec_tls,
                *polls,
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
        # A heartbeat on an ended task's token (the race with the final push): a 401, which
        # Flower's own retry policy answers by SIGINTing its process; the executor's survives it.
        probe = subprocess.run(
            [sys.executable, "-c", _HEARTBEAT_PROBE, f"127.0.0.1:{port}", *exec_tls],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert probe.returncode == 0 and "heartbeat -> True" in probe.stdout, probe.stderr[-2000:]
    finally:
        fed.close()
    assert leftover_processes(str(out)) == []


_RINGING_SUPERNODE = """
import os, sys
from uavfl.client.doorbell import DOORBELL_ENV
from uavfl.client.zygote import run_supernode
run_supernode(sys.argv[1:], doorbell=os.environ[DOORBELL_ENV])
"""

_HEARTBEAT_PROBE = """
import sys
from pathlib import Path
from uavfl.client.executor import WarmExecutor, task_heartbeat_fn
certs = Path(sys.argv[3]) if len(sys.argv) > 3 else None
ex = WarmExecutor(sys.argv[1], root_certificates=certs)
client, _ = ex._client(token="an-ended-task", component="flwr-clientapp", heartbeat=True)
print("heartbeat ->", task_heartbeat_fn(client)(), flush=True)
"""


def _empty_toml(tmp_path: Path) -> Path:
    p = tmp_path / "run-config.toml"
    p.write_text("")
    return p


def _make_certs(folder: Path) -> Path:
    if not (shutil.which("openssl") and shutil.which("ssh-keygen")):
        pytest.skip("scripts/make-certs needs openssl and ssh-keygen")
    made = subprocess.run(
        ["bash", str(ROOT / "scripts" / "make-certs"), str(folder), "1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert made.returncode == 0, made.stderr
    return folder


# -- the Flower internals the executor borrows -----------------------------------------------


def test_the_internals_refuse_another_flower_version(monkeypatch: pytest.MonkeyPatch) -> None:
    from uavfl.common import flower_compat as fc

    fc.require_internals()  # the installed one (pyproject pins flwr==1.42.0)
    assert fc.RuntimeHttpClient.__module__.startswith("flwr.")
    monkeypatch.setattr(fc, "installed_flower_version", lambda: "1.43.0")
    with pytest.raises(UnsupportedFlowerError, match="of Flower 1.42.0.*1.43.0.*--executor flower"):
        fc.require_internals()
    with pytest.raises(UnsupportedFlowerError):  # every borrowed name is behind the gate
        fc.RuntimeHttpClient  # noqa: B018


def test_the_executor_main_refuses_another_flower_version_in_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from uavfl.client import executor
    from uavfl.common import flower_compat as fc

    monkeypatch.setattr(fc, "installed_flower_version", lambda: "1.43.0")
    # Port 9 (discard) is never asked: the version check comes before any connection.
    assert executor.main(["--runtime-api-address", "127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("executor: "), err
    assert "Flower 1.43.0 is installed" in err and "--executor flower" in err


_FAKE_VERSION_RUN = """
import importlib.metadata as m, runpy, sys
real = m.version
m.version = lambda name: "1.41.0" if name == "flwr" else real(name)
sys.argv = ["executor", "--runtime-api-address", "127.0.0.1:9"]
try:
    runpy.run_module("uavfl.client.executor", run_name="__main__")
finally:
    print(sorted(k for k in sys.modules if k.startswith(("flwr.supercore", "flwr.supernode"))))
"""


def test_a_fresh_executor_process_exits_2_with_one_line_under_another_flower() -> None:
    """Module-level guard: no Flower internal is even imported under another version."""
    proc = subprocess.run(
        [sys.executable, "-c", _FAKE_VERSION_RUN], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "Flower 1.41.0 is installed" in proc.stderr and "--executor flower" in proc.stderr
    assert proc.stdout.strip() == "[]"  # nothing of flwr.supercore / flwr.supernode was loaded


PUBLIC_FLOWER = {"flwr", "flwr.app", "flwr.clientapp", "flwr.serverapp", "flwr.serverapp.strategy"}


COMPAT = ROOT / "common" / "flower_compat.py"


def _flower_modules_named(path: Path) -> list[tuple[int, str]]:
    """Every Flower module `path` imports: import statements, and a module name given as a
    string to importlib.import_module / __import__."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        line = getattr(node, "lineno", 0)
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Call) and node.args:
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            arg = node.args[0]
            if called in ("import_module", "__import__") and isinstance(arg, ast.Constant):
                names = [str(arg.value)]
        found += [(line, n) for n in names if n.split(".")[0] == "flwr"]
    return found


def test_only_flower_compat_imports_non_public_flower_modules() -> None:
    folders = ["uavfl", "common", "client", "server", "planner", "study"]
    offenders = []
    for path in sorted(p for f in folders for p in (ROOT / f).rglob("*.py")):
        if path == COMPAT:  # the one module that borrows Flower internals, behind its gate
            continue
        for line, name in _flower_modules_named(path):
            if name not in PUBLIC_FLOWER:
                offenders.append(f"{path.relative_to(ROOT)}:{line} {name}")
    assert offenders == []
    # and the compat module itself imports them only by name from its tables, behind its gate
    assert [n for _, n in _flower_modules_named(COMPAT) if n not in PUBLIC_FLOWER] == []


@pytest.mark.parametrize("told_to_stop_first", [False, True])
def test_an_orphaned_executor_exits_within_its_grace_even_with_a_call_in_hand(
    tmp_path: Path, alone: Any, told_to_stop_first: bool
) -> None:
    """Its node gone, an executor stuck retrying a dead Runtime API (backoff waits of 8-16 s by
    then) still exits ORPHAN_GRACE_S after it notices, instead of at the end of its backoff;
    also when its node had told it to stop (SIGTERM) and then died before reaping it."""
    from uavfl.client.executor import ORPHAN_GRACE_S
    from uavfl.common.processes import alive

    err = tmp_path / "executor.err"
    # bash starts the executor in the background (its parent) and waits; the port has no listener
    parent = subprocess.Popen(
        [
            "bash",
            "-c",
            f'"{sys.executable}" -m uavfl.client.executor --runtime-api-address '
            f"127.0.0.1:{free_port()} --parent-pid $$ 2>{err} & echo $!; wait",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert parent.stdout is not None
    pid = int(parent.stdout.readline())
    try:
        deadline = time.monotonic() + 60

        def text() -> str:  # bash opens the file in the child: it may not be there yet
            return err.read_text() if err.exists() else ""

        while "retrying in" not in text() or time.monotonic() < deadline - 45:
            assert time.monotonic() < deadline and alive(pid), text()[-2000:]
            time.sleep(0.2)  # ~15 s of failed calls: the next backoff wait is long
        if told_to_stop_first:
            os.kill(pid, signal.SIGTERM)
            time.sleep(1.0)
            assert alive(pid)  # still in its backoff wait: a stop request does not cut it short
        with alone():  # the bound below is wall time: no other test's load
            parent.kill()
            parent.wait(timeout=10)
            t0 = time.monotonic()
            while alive(pid) and time.monotonic() - t0 < 30:
                time.sleep(0.1)
            took = time.monotonic() - t0
        assert not alive(pid), "the orphaned executor is still running after 30 s"
        assert took < ORPHAN_GRACE_S + 5.0, f"exited {took:.1f} s after its node, {text()}"
        assert "node gone, the task in hand not done in time: exit" in text()
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(ProcessLookupError):
            parent.kill()


def test_the_forked_supernode_waits_less_than_flowers_fixed_sleeps(monkeypatch: Any) -> None:
    """Flower 1.42.0's SuperNode sleeps a fixed 3 s between pulls when idle and 0.5 s between
    looks for a reply; the paced `time` run_supernode gives it shortens exactly those two."""
    import inspect

    from flwr.supernode import start_client_internal

    from uavfl.client import zygote as fi

    source = inspect.getsource(start_client_internal)
    assert "time.sleep(3)" in source and "time.sleep(0.5)" in source  # the waits it paces
    slept: list[float] = []
    monkeypatch.setattr(fi.PacedTime, "real_sleep", staticmethod(slept.append))
    paced = fi.PacedTime()
    for s in (3, 0.5, 0.1):
        paced.sleep(s)
    assert slept == [fi.SUPERNODE_IDLE_PULL_S, fi.SUPERNODE_STATE_POLL_S, 0.1]
    assert fi.SUPERNODE_IDLE_PULL_S < 3 and fi.SUPERNODE_STATE_POLL_S < 0.5
    assert paced.monotonic is time.monotonic  # everything else is `time` itself
