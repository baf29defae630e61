"""TLS + SuperNode authentication with real processes, as the TLS compose stack runs them.

`scripts/make-certs` makes a CA, the SuperLink's certificate and ECDSA key pairs; a real
SuperLink serves TLS only and accepts only registered SuperNode keys (`--enable-supernode-auth`).
`uavfl submit --register-key` registers UAV 0's key; `uavfl node` with that key trains two
rounds submitted by `uavfl submit --root-certificates`; a node with an unregistered key is
refused by the SuperLink and the `uavfl node` process ends non-zero. (The UAV's SuperNode
Runtime API stays plain HTTP on 127.0.0.1; tests/client/test_executor.py covers it over TLS.)
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from uavfl.common.flower import flower_env
from uavfl.common.modelfile import load_model
from uavfl.common.processes import descendants, kill_and_reap
from uavfl.server.launcher import free_port

pytestmark = [
    pytest.mark.federation,
    pytest.mark.skipif(
        not (shutil.which("openssl") and shutil.which("ssh-keygen")),
        reason="scripts/make-certs needs openssl and ssh-keygen",
    ),
]

MAKE_CERTS = Path(__file__).resolve().parents[2] / "scripts" / "make-certs"


class Processes:
    """Processes started by this test, each in its own session; stopped in reverse order."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.started: list[tuple[str, subprocess.Popen[bytes]]] = []

    def spawn(self, name: str, cmd: list[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
        with open(self.folder / f"{name}.log", "ab") as fh:
            popen = subprocess.Popen(
                cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True
            )
        self.started.append((name, popen))
        return popen

    def log(self, name: str) -> str:
        return (self.folder / f"{name}.log").read_text(errors="replace")

    def stop(self) -> None:
        """Nodes before the SuperLink (reverse start order): SIGTERM, 20 s, then SIGKILL."""
        for _name, popen in reversed(self.started):
            tree = descendants(popen.pid)
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(popen.pid, signal.SIGTERM)
            try:
                popen.wait(timeout=20)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(popen.pid, signal.SIGKILL)
                popen.wait(timeout=10)
            kill_and_reap(tree)


def _wait(cond: Any, timeout: float, what: str, alive: subprocess.Popen[bytes] | None) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert alive is None or alive.poll() is None, f"{what}: process exited {alive.returncode}"
        assert time.monotonic() < deadline, f"{what}: not within {timeout:.0f} s"
        time.sleep(0.2)


def _port_open(port: int) -> bool:
    with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.5):
        return True
    return False


def _uavfl(*args: str) -> list[str]:
    return [sys.executable, "-m", "uavfl", *args]


def test_tls_and_supernode_auth_train_and_refuse_an_unregistered_key(
    tmp_path: Path, leftover_processes: Any
) -> None:
    certs = tmp_path / "certs"
    made = subprocess.run(
        ["bash", str(MAKE_CERTS), str(certs), "1"], capture_output=True, text=True, timeout=120
    )
    assert made.returncode == 0, made.stderr
    ca = str(certs / "ca.crt")
    procs = Processes(tmp_path)
    port = free_port()
    link = f"127.0.0.1:{port}"
    out = tmp_path / "run"

    def env(home: str) -> dict[str, str]:
        return flower_env(
            FLWR_HOME=str(tmp_path / "flwr" / home),
            PYTHONUNBUFFERED="1",
            FLWR_TELEMETRY_ENABLED="0",
        )

    def node(name: str, key: str) -> subprocess.Popen[bytes]:
        cmd = _uavfl(
            "node",
            "--superlink",
            link,
            "--uav-id",
            "0",
            "--num-uavs",
            "1",
            "--data-dir",
            str(tmp_path / name),
            "--port",
            str(free_port()),
            "--root-certificates",
            ca,
            "--auth-supernode-private-key",
            str(certs / key),
        )
        return procs.spawn(name, cmd, env(name))

    try:
        superlink = procs.spawn(
            "superlink",
            [
                str(Path(sys.executable).with_name("flower-superlink")),
                "--ssl-ca-certfile",
                ca,
                "--ssl-certfile",
                str(certs / "server.pem"),
                "--ssl-keyfile",
                str(certs / "server.key"),
                "--enable-supernode-auth",
                "--disable-runtime-dependency-installation",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
            ],
            env("superlink"),
        )
        _wait(lambda: _port_open(port), 60, "SuperLink port", superlink)

        reg = subprocess.run(
            _uavfl(
                "submit",
                "--superlink",
                link,
                "--root-certificates",
                ca,
                "--register-key",
                str(certs / "uav-pubs" / "uav-0.pub"),
            ),
            capture_output=True,
            text=True,
            timeout=120,
            env=env("cli"),
        )
        assert reg.returncode == 0, reg.stderr
        assert "registered SuperNode key" in reg.stderr

        intruder = node("intruder", "unregistered.key")
        uav = node("uav-00", "uav-keys/uav-0.key")
        submit = procs.spawn(
            "submit",
            _uavfl(
                "submit",
                "--superlink",
                link,
                "--root-certificates",
                ca,
                "--uavs",
                "1",
                "--rounds",
                "2",
                "--local-steps",
                "2",
                "--measurements",
                "100",
                "--eval-grid",
                "10",
                "--out",
                str(out),
                "--timeout",
                "300",
            ),
            env("cli"),
        )

        # The SuperLink refuses the unregistered key: Flower's SuperNode reports its exit code
        # 305 (the process status is 1) and the whole `uavfl node` ends non-zero.
        _wait(lambda: intruder.poll() is not None, 120, "unregistered node to be refused", None)
        said = procs.log("intruder")
        assert intruder.returncode == 1, said[-3000:]
        assert "Exit Code: 305" in said and "Failed to activate SuperNode" in said, said[-3000:]
        assert "uavfl node 0: the SuperNode exited with code 1" in said

        try:
            assert submit.wait(timeout=330) == 0, procs.log("submit")[-3000:]
        except subprocess.TimeoutExpired:
            pytest.fail(f"submit did not end:\n{procs.log('submit')[-3000:]}")
        assert "completed" in procs.log("submit")
        assert uav.poll() is None, procs.log("uav-00")[-3000:]
        assert "Exit Code: 305" not in procs.log("uav-00")
        _, meta = load_model(out / "global_model.safetensors")
        assert meta.round == 2
        # The registered UAV trained both rounds: 100 new measurements each.
        assert (tmp_path / "uav-00" / "measurements.bin").stat().st_size // 12 == 200
    finally:
        procs.stop()
    assert leftover_processes(str(tmp_path)) == []
