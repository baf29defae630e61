"""The UAV zygote: forks `uavfl node` (and a node's SuperNode and executor) on request, reports
exit codes, refuses other commands.

A real zygote process (torch imported), real forked children; every process stopped by PID.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from uavfl.common.processes import ZygoteChild, alive, descendants
from uavfl.server.launcher import free_port


@pytest.fixture
def zygote(tmp_path: Path) -> Any:
    sock = tmp_path / "z.sock"
    log = open(tmp_path / "zygote.log", "ab")  # noqa: SIM115
    proc = subprocess.Popen(
        [sys.executable, "-m", "uavfl.client.zygote", "--socket", str(sock),
         "--parent-pid", str(os.getpid())],
        stdout=log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    deadline = time.monotonic() + 180
    while not sock.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert sock.exists(), (tmp_path / "zygote.log").read_text()
    yield proc, str(sock)
    tree = descendants(proc.pid)
    proc.terminate()
    proc.wait(timeout=20)
    for pid in tree:
        if alive(pid):
            os.kill(pid, 9)
    log.close()


def test_a_forked_node_runs_the_uavfl_command_and_its_exit_code_comes_back(
    zygote: Any, tmp_path: Path
) -> None:
    proc, sock = zygote
    log = tmp_path / "node.log"
    argv = ["node", "--superlink", "127.0.0.1:1", "--uav-id", "5", "--num-uavs", "2",
            "--data-dir", str(tmp_path / "d")]  # fmt: skip
    child = ZygoteChild(sock, argv, {**os.environ, "UAVFL_MARK": "x"}, log)
    assert child.pid != proc.pid
    assert child.wait(timeout=60) == 2  # ConfigError: the `uavfl` command's exit code
    text = log.read_text()
    assert "uavfl node: error: --uav-id 5 must be in [0, 2)" in text
    assert proc.poll() is None  # the zygote serves on


def test_a_forked_node_is_its_own_process_in_its_own_session(zygote: Any, tmp_path: Path) -> None:
    proc, sock = zygote
    argv = ["node", "--superlink", "127.0.0.1:1", "--uav-id", "0", "--num-uavs", "1",
            "--data-dir", str(tmp_path / "d"), "--worker-only"]  # fmt: skip
    child = ZygoteChild(sock, argv, dict(os.environ), tmp_path / "node.log")
    deadline = time.monotonic() + 60
    while not (tmp_path / "d" / "worker.ready").exists() and time.monotonic() < deadline:
        assert child.poll() is None, (tmp_path / "node.log").read_text()
        time.sleep(0.1)
    assert (tmp_path / "d" / "worker.ready").exists()
    assert os.getsid(child.pid) == child.pid != os.getsid(proc.pid)
    assert Path(f"/proc/{child.pid}/comm").read_text().strip() == "uavfl-node"
    assert child.poll() is None
    child.terminate()
    assert child.wait(timeout=30) == 0  # SIGTERM: the worker stops cleanly
    assert not (tmp_path / "d" / "worker.ready").exists()


def test_only_uavfl_node_is_forked(zygote: Any, tmp_path: Path) -> None:
    _proc, sock = zygote
    with pytest.raises(OSError, match="only node, supernode, executor are forked"):
        ZygoteChild(sock, ["train", "--out", str(tmp_path)], dict(os.environ), tmp_path / "l")


@pytest.mark.parametrize("part", ["supernode", "executor"])
def test_a_forked_supernode_or_executor_stops_once_its_node_is_gone(
    zygote: Any, tmp_path: Path, part: str
) -> None:
    """The zygote is their parent, not the node: each follows the node's PID instead."""
    _proc, sock = zygote
    node = subprocess.Popen(["sleep", "600"])  # stands in for the `uavfl node` they belong to
    try:
        if part == "supernode":  # Flower's SuperNode, retrying a SuperLink that is not there
            argv = ["supernode", "--superlink", "127.0.0.1:1", "--insecure", "--isolation",
                    "process", "--port", str(free_port()), "--max-retries", "1000"]  # fmt: skip
            comm = "flwr-supernode"
        else:  # the warm executor, polling a Runtime API that is not there
            argv = ["executor", "--runtime-api-address", "127.0.0.1:1", "--parent-pid",
                    str(node.pid)]  # fmt: skip
            comm = "uavfl-executor"
        log = tmp_path / f"{part}.log"
        # the SuperNode is followed by the zygote's watch; the executor by its own --parent-pid
        follow = node.pid if part == "supernode" else None
        child = ZygoteChild(sock, argv, dict(os.environ), log, follow_pid=follow)
        time.sleep(3)  # it runs (and keeps retrying) while its node lives
        assert child.poll() is None, log.read_text()
        assert Path(f"/proc/{child.pid}/comm").read_text().strip() == comm
        node.kill()
        node.wait(timeout=10)
        t0 = time.monotonic()
        code = child.wait(timeout=20)
        # gone within its watch period (0.5 s) + the grace it gives a stop (3 s), bounded loosely
        assert time.monotonic() - t0 < 10, log.read_text()
        assert code is not None
    finally:
        node.kill()
        node.wait(timeout=10)


def test_the_zygote_and_its_children_stop_when_its_parent_dies(tmp_path: Path) -> None:
    # A parent shell that starts the zygote and is then killed: the zygote must follow it.
    sock = tmp_path / "z.sock"
    parent = subprocess.Popen(
        ["/bin/sh", "-c", f'"{sys.executable}" -m uavfl.client.zygote --socket "{sock}" '
         '--parent-pid $$ & echo $! ; wait'],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert parent.stdout is not None
    zpid = int(parent.stdout.readline())
    deadline = time.monotonic() + 180
    while not sock.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert sock.exists()
    argv = ["node", "--superlink", "127.0.0.1:1", "--uav-id", "0", "--num-uavs", "1",
            "--data-dir", str(tmp_path / "d"), "--worker-only"]  # fmt: skip
    child = ZygoteChild(str(sock), argv, dict(os.environ), tmp_path / "node.log")
    parent.kill()
    parent.wait(timeout=10)
    deadline = time.monotonic() + 15
    while (alive(zpid) or alive(child.pid)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(zpid) and not alive(child.pid)
