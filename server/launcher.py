"""Local launch of a real federation: SuperLink, one `uavfl node` per UAV, submit, watch, stop."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

import tomli_w

from uavfl.common.errors import FederationError, LaunchError
from uavfl.common.flower import EXECUTORS, flower_bin, flower_env
from uavfl.common.runconfig import RunSettings
from uavfl.server.flwrctl import FlwrHome, write_app_dir
from uavfl.server.watch import follow_run

ENGINES = ("deployment", "simulation")


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path
    log_file: IO[bytes]
    uav_id: int | None = None

    def alive(self) -> bool:
        return self.popen.poll() is None

    def tail(self, n: int = 15) -> str:
        with contextlib.suppress(OSError):
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        return ""


@dataclass
class TrainResult:
    out_dir: Path
    rows: list[dict[str, Any]]
    run_id: int
    lost_uavs: list[int] = field(default_factory=list)
    elapsed_s: float = 0.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


class LocalFederation:
    """Owns every process it starts; `close()` stops nodes first, then the SuperLink."""

    def __init__(self, out_dir: Path, on_event: Callable[[str], None] | None = None) -> None:
        self.out_dir = out_dir
        self.logs = out_dir / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.flwr_root = out_dir / ".flwr"
        self.procs: list[Proc] = []
        self.superlink: Proc | None = None
        self.address = ""
        self.on_event = on_event or (lambda _msg: None)

    def _spawn(
        self, name: str, cmd: list[str], env: dict[str, str], uav_id: int | None = None
    ) -> Proc:
        log_path = self.logs / f"{name}.log"
        fh = open(log_path, "ab")  # noqa: SIM115 - closed in close()
        # Own session: the whole process tree (SuperExec, ClientApps) can be stopped as a group.
        popen = subprocess.Popen(
            cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
        proc = Proc(name, popen, log_path, fh, uav_id)
        self.procs.append(proc)
        return proc

    def _env(self, home: str) -> dict[str, str]:
        return flower_env(FLWR_HOME=str(self.flwr_root / home), PYTHONUNBUFFERED="1")

    def start_superlink(self, port: int = 0, simulation: bool = False) -> str:
        if port and not port_is_free(port):
            raise LaunchError(
                f"port {port} on 127.0.0.1 is taken; pick another --superlink-port "
                "or 0 for a free one"
            )
        port = port or free_port()
        cmd = [
            flower_bin("flower-superlink"),
            "--insecure",
            "--disable-runtime-dependency-installation",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
        ]
        if simulation:
            cmd.append("--simulation")
        self.superlink = self._spawn("superlink", cmd, self._env("superlink"))
        self.address = f"127.0.0.1:{port}"
        self._wait_port(port, self.superlink, 60.0)
        self.on_event(f"SuperLink up on {self.address}")
        return self.address

    def _wait_port(self, port: int, proc: Proc, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not proc.alive():
                raise LaunchError(
                    f"{proc.name} exited with code {proc.popen.returncode}; see {proc.log_path}",
                    detail=proc.tail(),
                )
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.5):
                return
            time.sleep(0.1)
        raise LaunchError(f"{proc.name} did not open port {port} within {timeout:.0f} s")

    def start_uavs(
        self,
        settings: RunSettings,
        keep_updates: bool = False,
        exec_poll_interval: float = 0.5,
        executor: str = "warm",
    ) -> None:
        """One `uavfl node` process per UAV (worker + SuperNode), each with its own folder."""
        for i in range(settings.num_uavs):
            data_dir = self.out_dir / "uavs" / f"uav-{i:02d}"
            cmd = [
                sys.executable,
                "-m",
                "uavfl",
                "node",
                "--superlink",
                self.address,
                "--uav-id",
                str(i),
                "--num-uavs",
                str(settings.num_uavs),
                "--data-dir",
                str(data_dir),
                "--port",
                str(free_port()),
                "--seed",
                str(settings.seed),
                "--exec-poll-interval",
                str(exec_poll_interval),
                "--executor",
                executor,
            ]
            if settings.scenario:
                cmd += ["--scenario", settings.scenario]
            if keep_updates:
                cmd.append("--keep-updates")
            self._spawn(f"uav-{i:02d}", cmd, self._env(f"uav-{i:02d}"), uav_id=i)
        deadline = time.monotonic() + 180.0
        for proc in self.uav_procs():
            ready = self.out_dir / "uavs" / f"uav-{proc.uav_id:02d}" / "worker.ready"
            while not ready.exists():
                if not proc.alive():
                    raise LaunchError(
                        f"UAV {proc.uav_id} failed to start (exit "
                        f"{proc.popen.returncode}); see {proc.log_path}",
                        detail=proc.tail(),
                    )
                if time.monotonic() > deadline:
                    raise LaunchError(f"UAV {proc.uav_id} did not become ready within 180 s")
                time.sleep(0.1)
        self.on_event(f"{settings.num_uavs} UAV processes up (worker + SuperNode each)")

    def uav_procs(self) -> list[Proc]:
        return [p for p in self.procs if p.uav_id is not None]

    def close(self) -> None:
        """Stop UAV nodes first (SIGTERM, then SIGKILL to the group), then the SuperLink.

        Descendants are collected by PID before signalling: Flower's SuperExec and ClientApp
        processes may leave the process group, and must not outlive the federation.
        """
        groups = [self.uav_procs(), [p for p in self.procs if p.uav_id is None]]
        for group in groups:
            tree = {d for p in group for d in _descendants(p.popen.pid)}
            for p in group:
                _signal_group(p, signal.SIGTERM)
            deadline = time.monotonic() + 15.0
            for p in group:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
            for p in group:
                _signal_group(p, signal.SIGKILL)  # leftovers of the tree (SuperExec, ClientApps)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.popen.wait(timeout=5.0)
                p.log_file.close()
            _kill_and_reap(tree)
        self.procs.clear()


def _descendants(pid: int) -> set[int]:
    """All live descendants of pid, from /proc (children first found by parent PID)."""
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError, ValueError, IndexError):
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {c for c, p in parent.items() if p in frontier and c not in found}
        found |= frontier
    return found


def _kill_and_reap(pids: set[int], timeout: float = 10.0) -> None:
    """SIGKILL the given PIDs (if still alive) and wait until they are gone."""
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + timeout
    for pid in pids:
        while time.monotonic() < deadline and _alive(pid):
            time.sleep(0.05)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _signal_group(p: Proc, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.popen.pid, sig)  # the group id is the pid we started (own session)


def train_local(
    settings: RunSettings,
    engine: str = "deployment",
    on_round: Callable[[dict[str, Any]], None] | None = None,
    on_event: Callable[[str], None] | None = None,
    keep_updates: bool = False,
    superlink_port: int = 0,
    timeout_s: float | None = None,
    on_started: Callable[[LocalFederation], None] | None = None,
    executor: str = "warm",
) -> TrainResult:
    """Run a whole training locally with real Flower processes; raises LaunchError on failure.

    `executor` (deployment only): "warm" runs each UAV's ClientApp in a long-lived executor
    (client/executor.py), "flower" in Flower's SuperExec (a new process per message).
    """
    if engine not in ENGINES:
        raise LaunchError(f"engine must be one of {ENGINES}, got {engine!r}")
    if executor not in EXECUTORS:
        raise LaunchError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    out_dir = Path(settings.out_dir).resolve()
    settings = replace(settings, out_dir=str(out_dir))
    if (out_dir / "metrics.jsonl").exists():
        raise LaunchError(f"{out_dir} already holds a training run; choose a new --out folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    emit = on_event or (lambda _m: None)
    fed = LocalFederation(out_dir, emit)
    t0 = time.monotonic()
    try:
        fed.start_superlink(superlink_port, simulation=engine == "simulation")
        if engine == "deployment":
            fed.start_uavs(settings, keep_updates, executor=executor)
        if on_started:
            on_started(fed)
        home = FlwrHome(
            fed.flwr_root / "cli",
            fed.address,
            num_supernodes=settings.num_uavs if engine == "simulation" else None,
        )
        home.write()
        app_dir = write_app_dir(out_dir / ".app", settings)
        rc_path = out_dir / ".app" / "run-config.toml"
        rc_path.write_text(tomli_w.dumps(settings.to_run_config()))
        run_id = home.submit(app_dir, rc_path)
        emit(
            f"run {run_id} submitted ({engine} engine, {settings.num_uavs} UAVs, "
            f"{settings.num_server_rounds} rounds)"
        )
        limit = timeout_s or (
            settings.node_wait_timeout + 120.0 + settings.num_server_rounds * settings.round_timeout
        )
        lost: list[int] = []

        def check() -> None:
            for p in fed.uav_procs():
                if not p.alive() and p.uav_id is not None and p.uav_id not in lost:
                    lost.append(p.uav_id)
                    emit(
                        f"UAV {p.uav_id} was lost (process exited with code "
                        f"{p.popen.returncode}); training goes on while >= "
                        f"{settings.min_uavs} UAV(s) answer"
                    )
            assert fed.superlink is not None
            if not fed.superlink.alive():
                raise LaunchError(
                    f"the SuperLink died (exit {fed.superlink.popen.returncode}); "
                    f"see {fed.superlink.log_path}",
                    detail=fed.superlink.tail(),
                )

        try:
            rows = follow_run(
                home, run_id, settings.num_server_rounds, out_dir, t0 + limit, on_round, check
            )
        except FederationError as err:
            if isinstance(err, LaunchError):
                raise
            raise LaunchError(f"{err} (logs: {fed.logs})", detail=err.detail) from None
        return TrainResult(out_dir, rows, run_id, lost, time.monotonic() - t0)
    finally:
        fed.close()
        emit("all federation processes stopped")
