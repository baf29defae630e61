"""TLS + SuperNode authentication with real processes: the README's multi-host recipe, run.

The commands are read from the README's recipe block and run as written, on 127.0.0.1, with
host A (the GBS side) and each UAV host as separate working folders: `scripts/make-certs` makes
a CA, the SuperLink's certificate and ECDSA key pairs; a real SuperLink serves TLS only and
accepts only registered SuperNode keys (`--enable-supernode-auth`); `uavfl submit --register-key`
registers the UAVs' keys; each `uavfl node`, given only `ca.crt` and its own key, trains the
rounds submitted by `uavfl submit --root-certificates`; a node with an unregistered key is
refused by the SuperLink and the `uavfl node` process ends non-zero. (The UAV's SuperNode
Runtime API stays plain HTTP on 127.0.0.1; tests/client/test_executor.py covers it over TLS.)
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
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

REPO = Path(__file__).resolve().parents[2]
MAKE_CERTS = REPO / "scripts" / "make-certs"
RECIPE_MARK = "<!-- multi-host recipe: tests/server/test_tls_auth.py runs these commands -->"
NAME, PORT = "gbs.example.org", "9093"  # what the recipe says; replaced as the README states


def readme_recipe() -> list[list[str]]:
    """The README's multi-host recipe: one argv per command (comments and line breaks gone)."""
    text = (REPO / "README.md").read_text()
    assert RECIPE_MARK in text, "the README lost its multi-host recipe"
    block = text.split(RECIPE_MARK, 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    lines = block.replace("\\\n", " ").splitlines()
    return [shlex.split(ln) for ln in lines if ln.strip() and not ln.lstrip().startswith("#")]


class Processes:
    """Processes started by this test, each in its own session; stopped in reverse order."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.started: list[tuple[str, subprocess.Popen[bytes]]] = []

    def spawn(
        self, name: str, cmd: list[str], env: dict[str, str], cwd: Path | None = None
    ) -> subprocess.Popen[bytes]:
        with open(self.folder / f"{name}.log", "ab") as fh:
            popen = subprocess.Popen(
                cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True, cwd=cwd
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


def _localised(argv: list[str], port: int, k: int | None = None) -> list[str]:
    """A recipe command as run here: the UAVs dial localhost, the SuperLink listens on
    127.0.0.1 at a free port, K is the UAV's id, 40 rounds are 2."""
    out = []
    for a in argv:
        a = a.replace(f"{NAME}:{PORT}", f"localhost:{port}").replace("0.0.0.0", "127.0.0.1")
        a = str(port) if a == PORT else a
        if k is not None:
            a = str(k) if a == "K" else a.replace("uav-K.", f"uav-{k}.")
        out.append(a)
    if "--rounds" in out:
        out[out.index("--rounds") + 1] = "2"
    return out


def _program(argv: list[str]) -> list[str]:
    """The recipe's program names, as this checkout and venv run them."""
    if argv[0] == "scripts/make-certs":
        return ["bash", str(MAKE_CERTS), *argv[1:]]
    if argv[0] == "flower-superlink":
        return [str(Path(sys.executable).with_name("flower-superlink")), *argv[1:]]
    assert argv[0] == "uavfl", argv
    return _uavfl(*argv[1:])


def test_readme_multi_host_recipe_trains_with_tls_and_refuses_an_unregistered_key(
    tmp_path: Path, leftover_processes: Any
) -> None:
    steps = readme_recipe()
    assert [c[:2] if c[0] == "uavfl" else c[:1] for c in steps] == [
        ["scripts/make-certs"],
        ["flower-superlink"],
        ["uavfl", "submit"],
        ["uavfl", "node"],
        ["uavfl", "submit"],
    ], steps
    make_certs, superlink_cmd, register, node_cmd, submit_cmd = steps
    uavs = int(submit_cmd[submit_cmd.index("--uavs") + 1])
    assert uavs == int(node_cmd[node_cmd.index("--num-uavs") + 1]) == 2
    assert int(make_certs[2]) == uavs and make_certs[3] == NAME
    assert register.count("--register-key") == uavs

    host_a = tmp_path / "host-a"
    host_a.mkdir()
    port = free_port()
    procs = Processes(tmp_path)

    def env(home: str) -> dict[str, str]:
        return flower_env(
            FLWR_HOME=str(tmp_path / "flwr" / home),
            PYTHONUNBUFFERED="1",
            FLWR_TELEMETRY_ENABLED="0",
        )

    made = subprocess.run(
        _program(make_certs), cwd=host_a, capture_output=True, text=True, timeout=120
    )
    assert made.returncode == 0, made.stderr
    certs = host_a / "certs"
    checked = subprocess.run(
        ["openssl", "x509", "-in", str(certs / "server.pem"), "-noout", "-checkhost", NAME],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert f"{NAME} does match certificate" in checked.stdout, checked.stdout

    def uav_host(name: str, k: int, key: Path) -> subprocess.Popen[bytes]:
        """A UAV host: its own folder holding only the CA certificate and one private key."""
        host = tmp_path / name
        host.mkdir()
        shutil.copy(certs / "ca.crt", host / "ca.crt")
        shutil.copy(key, host / f"uav-{k}.key")
        cmd = _program(_localised(node_cmd, port, k)) + ["--port", str(free_port())]
        return procs.spawn(name, cmd, env(name), cwd=host)

    try:
        superlink = procs.spawn(
            "superlink", _program(_localised(superlink_cmd, port)), env("superlink"), cwd=host_a
        )
        _wait(lambda: _port_open(port), 60, "SuperLink port", superlink)

        reg = subprocess.run(
            _program(_localised(register, port)),
            cwd=host_a,
            capture_output=True,
            text=True,
            timeout=120,
            env=env("cli"),
        )
        assert reg.returncode == 0, reg.stderr
        assert reg.stderr.count("registered SuperNode key") == uavs, reg.stderr

        intruder = uav_host("host-intruder", 0, certs / "unregistered.key")
        nodes = [uav_host(f"host-uav-{k}", k, certs / "uav-keys" / f"uav-{k}.key") for k in (0, 1)]
        submit = procs.spawn(
            "submit",
            _program(_localised(submit_cmd, port))
            + ["--local-steps", "2", "--measurements", "100", "--eval-grid", "10"]
            + ["--timeout", "300"],
            env("cli"),
            cwd=host_a,
        )

        # The SuperLink refuses the unregistered key: Flower's SuperNode reports its exit code
        # 305 (the process status is 1) and the whole `uavfl node` ends non-zero.
        _wait(lambda: intruder.poll() is not None, 120, "unregistered node to be refused", None)
        said = procs.log("host-intruder")
        assert intruder.returncode == 1, said[-3000:]
        assert "Exit Code: 305" in said and "Failed to activate SuperNode" in said, said[-3000:]
        assert "uavfl node 0: the SuperNode exited with code 1" in said

        try:
            assert submit.wait(timeout=330) == 0, procs.log("submit")[-3000:]
        except subprocess.TimeoutExpired:
            pytest.fail(f"submit did not end:\n{procs.log('submit')[-3000:]}")
        assert "completed" in procs.log("submit")
        for k, uav in enumerate(nodes):
            said = procs.log(f"host-uav-{k}")
            assert uav.poll() is None, said[-3000:]
            assert "Exit Code: 305" not in said
        out = host_a / submit_cmd[submit_cmd.index("--out") + 1]
        _, meta = load_model(out / "global_model.safetensors")
        assert meta.round == 2
        rows = [json.loads(ln) for ln in (out / "metrics.jsonl").read_text().splitlines()]
        assert [r["uavs_answered"] for r in rows] == [2, 2], rows
        # Each registered UAV trained both rounds on its own host: 100 new measurements each.
        data_dir = node_cmd[node_cmd.index("--data-dir") + 1]
        for k in (0, 1):
            log = tmp_path / f"host-uav-{k}" / data_dir / "measurements.bin"
            assert log.stat().st_size // 12 == 200, k
    finally:
        procs.stop()
    assert leftover_processes(str(tmp_path)) == []
