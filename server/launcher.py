"""Local launch of a real federation: SuperLink, one `uavfl node` per UAV, and their stop.

One concept, the lifecycle of every process a local run starts (most of it LocalFederation;
server/local_run.py `train_local` drives a whole run with it). The zygote's start-up
(`start_zygote`, `_fork`, ~55 lines) stays here although it is the default now: it registers
its processes in the same list, logs and stop order as every other process (`close`), so moving
it out would hand that state across.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from uavfl.common import env as uavfl_env
from uavfl.common.errors import LaunchError
from uavfl.common.flower import flower_env
from uavfl.common.processes import (
    CAN_DIE_WITH_PARENT,
    ZYGOTE_SOCKET_ENV,
    ZygoteChild,
    alive,
    descendants,
    die_with_parent,
    kill_and_reap,
    start_time,
)
from uavfl.common.runconfig import RunSettings
from uavfl.server.superlink import superlink_command

ENGINES = ("deployment", "simulation")


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen[bytes] | ZygoteChild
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


def distinct_free_port(taken: set[int], tries: int = 100) -> int:
    """A free port on 127.0.0.1 not in `taken` (added to it)."""
    for _ in range(tries):
        port = free_port()
        if port not in taken:
            taken.add(port)
            return port
    raise LaunchError(f"no free port on 127.0.0.1 outside the {len(taken)} this run uses")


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
        self._seen: dict[int, str] = {}  # PID -> start time of every descendant seen so far
        self._seen_at = 0.0
        self.zygote: Proc | None = None
        self._zygote_dir: str | None = None

    def _spawn(
        self, name: str, cmd: list[str], env: dict[str, str], uav_id: int | None = None
    ) -> Proc:
        log_path = self.logs / f"{name}.log"
        fh = open(log_path, "ab")  # noqa: SIM115 - closed in close()
        # Own session: the whole process tree (SuperExec, ClientApps) can be stopped as a group.
        popen = subprocess.Popen(
            cmd,
            stdout=fh,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
            preexec_fn=die_with_parent if CAN_DIE_WITH_PARENT else None,
        )
        proc = Proc(name, popen, log_path, fh, uav_id)
        self.procs.append(proc)
        return proc

    def start_zygote(self, wait: bool = True) -> str:
        """Start the UAVs' fork server (client/zygote.py); returns its socket once it serves.

        It imports torch and the UAV worker once; each `uavfl node` forked from it shares
        those pages (copy-on-write) instead of holding its own copy (~140 MiB for torch).
        Called again (after `wait=False`), it only waits for the one already started.
        """
        if self.zygote is None:
            # A short private folder: a Unix socket path has at most 107 bytes.
            self._zygote_dir = tempfile.mkdtemp(prefix="uavfl-zygote-")
            cmd = [
                sys.executable,
                "-m",
                "uavfl.client.zygote",
                "--socket",
                str(Path(self._zygote_dir) / "s"),
                "--parent-pid",
                str(os.getpid()),
            ]
            self.zygote = self._spawn("zygote", cmd, self._env("zygote"))
        assert self._zygote_dir is not None
        sock = str(Path(self._zygote_dir) / "s")
        if not wait:
            return sock
        deadline = time.monotonic() + 300.0
        while not Path(sock).exists():
            if not self.zygote.alive():
                raise LaunchError(
                    f"the UAV zygote exited with code {self.zygote.popen.returncode}; see "
                    f"{self.zygote.log_path}",
                    detail=self.zygote.tail(),
                )
            if time.monotonic() > deadline:
                raise LaunchError("the UAV zygote did not come up within 300 s")
            time.sleep(0.05)
        return sock

    def _fork(
        self, socket_path: str, name: str, cmd: list[str], env: dict[str, str], uav_id: int
    ) -> Proc:
        """Like _spawn for `python -m uavfl node ...`, but forked by the zygote."""
        log_path = self.logs / f"{name}.log"
        fh = open(log_path, "ab")  # noqa: SIM115 - closed in close()
        try:
            child = ZygoteChild(socket_path, cmd[3:], env, log_path)  # argv after `-m uavfl`
        except OSError as err:
            fh.close()
            assert self.zygote is not None
            raise LaunchError(
                f"the UAV zygote could not start UAV {uav_id} ({err}); see {self.zygote.log_path}",
                detail=self.zygote.tail(),
            ) from None
        proc = Proc(name, child, log_path, fh, uav_id)
        self.procs.append(proc)
        return proc

    def _env(self, home: str) -> dict[str, str]:
        # One OpenBLAS thread per process, as torch has one: the processes already share the
        # cores, and idle BLAS threads spin (measured: a UAV's evaluate step, two 200 x 200
        # matrix products per sum, 0.09 CPU-s with the default threads, 0.009 with one).
        return flower_env(
            FLWR_HOME=str(self.flwr_root / home),
            PYTHONUNBUFFERED="1",
            OPENBLAS_NUM_THREADS=os.environ.get("OPENBLAS_NUM_THREADS", "1"),
        )

    def start_superlink(
        self, port: int = 0, simulation: bool = False, env: dict[str, str] | None = None
    ) -> str:
        if port and not port_is_free(port):
            raise LaunchError(
                f"port {port} on 127.0.0.1 is taken; pick another --superlink-port "
                "or 0 for a free one"
            )
        port = port or free_port()
        cmd = [
            # Flower's flower-superlink, its one-API middlewares kept to their API's paths (under
            # an untested Flower, Flower's own executable)
            *superlink_command(),
            "--insecure",
            "--disable-runtime-dependency-installation",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
        ]
        if simulation:
            cmd.append("--simulation")
        self.superlink = self._spawn("superlink", cmd, {**self._env("superlink"), **(env or {})})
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
        wait: bool = True,
        zygote: bool = False,
    ) -> None:
        """One `uavfl node` process per UAV (worker + SuperNode), each with its own folder.

        With `zygote` (Linux), each node is forked from one process that has imported torch
        and the worker already (client/zygote.py), otherwise started as a new interpreter.
        """
        sock = self.start_zygote() if zygote else ""
        # each SuperNode binds its Runtime API port only later: one port handed out twice by
        # free_port() would fail a UAV's start, so no port is given to two processes of the run
        taken = {int(self.address.rsplit(":", 1)[1])} if self.address else set()
        for i in range(settings.num_uavs):
            port = distinct_free_port(taken)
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
                str(port),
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
            env = {**self._env(f"uav-{i:02d}"), uavfl_env.NODE_FOLLOW_PARENT: "1"}
            if sock:  # its SuperNode and executor are forked by the zygote too
                env[ZYGOTE_SOCKET_ENV] = sock
                self._fork(sock, f"uav-{i:02d}", cmd, env, uav_id=i)
            else:
                self._spawn(f"uav-{i:02d}", cmd, env, uav_id=i)
        if wait:
            self.wait_uavs_ready(settings.num_uavs)

    def wait_uavs_ready(self, num_uavs: int) -> None:
        """Block until every UAV worker is ready (raises LaunchError if one dies or is slow)."""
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
        self.on_event(f"{num_uavs} UAV processes up (worker + SuperNode each)")

    def remember_tree(self, every_s: float = 2.0) -> None:
        """Note the PIDs of all descendants now (at most every `every_s`): if a SuperLink dies,
        its children (SuperExec, ServerApp) are orphaned out of our tree, and `close()` still
        stops them by these PIDs (checked against their start time, so no reused PID is hit)."""
        now = time.monotonic()
        if now - self._seen_at < every_s:
            return
        self._seen_at = now
        for p in self.procs:
            for d in descendants(p.popen.pid):
                if d not in self._seen and (st := start_time(d)):
                    self._seen[d] = st

    def uav_procs(self) -> list[Proc]:
        return [p for p in self.procs if p.uav_id is not None]

    def close(self, grace_s: float = 2.0) -> None:
        """Stop every process at once: SIGTERM to each one, SIGKILL after `grace_s`.

        Descendants are collected by PID before signalling (Flower's SuperExec and ClientApp
        processes may leave the process group, and must not outlive the federation) and are
        signalled directly, all together, so the federation is down within ~grace_s. A UAV
        loses nothing to the SIGKILL: its data log commits atomically.
        """
        procs = [*self.uav_procs(), *[p for p in self.procs if p.uav_id is None]]
        tree = {d for p in procs for d in descendants(p.popen.pid)}
        tree |= {d for d, st in self._seen.items() if start_time(d) == st}
        for p in procs:
            _signal_group(p, signal.SIGTERM)
        for pid in tree:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and (
            any(p.popen.poll() is None for p in procs) or any(alive(d) for d in tree)
        ):
            time.sleep(0.05)
        for p in procs:
            _signal_group(p, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.popen.wait(timeout=5.0)
            p.log_file.close()
        kill_and_reap(tree)
        self.procs.clear()
        if self._zygote_dir:
            shutil.rmtree(self._zygote_dir, ignore_errors=True)


def _signal_group(p: Proc, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.popen.pid, sig)  # the group id is the pid we started (own session)
