"""The simulation engine on an existing Ray cluster: a real `ray start --head` on 127.0.0.1.

The cluster has its own temp dir and ports, so the run can only reach it by the address given
with `--ray-address`; the test checks in the cluster's GCS that the run's driver and its
ClientApp actors ran there, and that the run started no Ray of its own. The cluster is stopped
by the PIDs of the `ray start --block` process tree this test started, never by `ray stop`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.test_cli_errors import assert_one_line_error
from uavfl.client.uav import UAV
from uavfl.common.errors import LaunchError
from uavfl.common.flower import flower_env
from uavfl.common.modelfile import load_model
from uavfl.common.processes import alive, descendants, kill_and_reap
from uavfl.common.scenario import load_scenario
from uavfl.server.launcher import free_port

pytestmark = pytest.mark.federation

RAY = Path(sys.executable).with_name("ray")
MEASUREMENTS = 100


@dataclass
class RayHead:
    address: str
    temp_dir: Path
    popen: subprocess.Popen[bytes]

    def tree(self) -> set[int]:
        return {self.popen.pid, *descendants(self.popen.pid)}


def _port_open(port: int) -> bool:
    with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.5):
        return True
    return False


def _distinct_free_ports(n: int) -> list[int]:
    """n free 127.0.0.1 ports, all different: each held bound until all n are picked."""
    socks = []
    try:
        for _ in range(n):
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.bind(("127.0.0.1", 0))
            socks.append(sock)
        return [sock.getsockname()[1] for sock in socks]
    finally:
        for sock in socks:
            sock.close()


@pytest.fixture
def ray_head(leftover_processes: Any) -> Iterator[RayHead]:
    """A one-node Ray cluster with 2 CPUs: own temp dir (short: Ray's socket paths are
    bounded), every port picked free, no dashboard; stopped by its own process tree."""
    temp_dir = Path(tempfile.mkdtemp(prefix="uavfl-ray-", dir="/tmp"))
    # Every port free and all different: free ports picked one after another can repeat
    # (Ray refused a run that got the same port for two of its components).
    port, *others = _distinct_free_ports(8)
    flags = (
        "--ray-client-server-port",
        "--node-manager-port",
        "--object-manager-port",
        "--dashboard-agent-listen-port",
        "--dashboard-agent-grpc-port",
        "--runtime-env-agent-port",
        "--metrics-export-port",
    )
    ports = {flag: str(p) for flag, p in zip(flags, others, strict=True)}
    cmd = [str(RAY), "start", "--head", "--block", "--port", str(port), "--num-cpus", "2"]
    cmd += ["--include-dashboard=false", "--disable-usage-stats", "--node-ip-address"]
    cmd += ["127.0.0.1", "--temp-dir", str(temp_dir), *[a for kv in ports.items() for a in kv]]
    env = {k: v for k, v in flower_env().items() if k != "RAY_ADDRESS"}
    log = temp_dir / "ray-start.log"
    with open(log, "ab") as fh:
        popen = subprocess.Popen(
            cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
    head = RayHead(f"127.0.0.1:{port}", temp_dir, popen)
    try:
        deadline = time.monotonic() + 180
        while "Ray runtime started" not in log.read_text(errors="replace"):
            assert popen.poll() is None, log.read_text(errors="replace")[-3000:]
            assert time.monotonic() < deadline, "ray start --head: not up within 180 s"
            time.sleep(0.5)
        assert _port_open(port)
        yield head
    finally:
        tree = head.tree()
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(popen.pid, signal.SIGTERM)
        for pid in tree:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGTERM)
        # The GCS server and `ray start` itself outlast SIGTERM by > 15 s here; the cluster
        # holds nothing to save, so 5 s, then SIGKILL.
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(alive(p) for p in tree):
            time.sleep(0.2)
        kill_and_reap(tree)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            popen.wait(timeout=5)
        left = leftover_processes(str(temp_dir))
        shutil.rmtree(temp_dir, ignore_errors=True)
        assert left == [], left


def _cluster_jobs_and_actors(address: str) -> tuple[list[Any], list[Any]]:
    """The cluster's job table and actor table, read from its GCS (no driver is connected)."""
    from ray._raylet import GcsClient

    gcs = GcsClient(address=address)
    jobs = list(gcs.get_all_job_info(timeout=30).values())

    async def actor_table() -> Any:
        return await gcs.async_get_all_actor_info(timeout=30)

    actors = list(asyncio.run(actor_table()).values())
    return jobs, actors


def _watch_tree(root: int, stop: threading.Event, seen: dict[int, str]) -> None:
    """Every process name under `root` while the run lasts (a local Ray would show here)."""
    while not stop.is_set():
        for pid in descendants(root):
            with contextlib.suppress(OSError):
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
                seen.setdefault(pid, cmdline.replace(b"\0", b" ").decode(errors="replace"))
        time.sleep(0.3)


def test_simulation_engine_runs_on_an_existing_ray_cluster(
    ray_head: RayHead, tmp_path: Path, leftover_processes: Any
) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "uavfl", "train", "--engine", "simulation"]
    cmd += ["--ray-address", ray_head.address, "--uavs", "2", "--rounds", "2"]
    cmd += ["--local-steps", "2", "--measurements", str(MEASUREMENTS), "--eval-grid", "8"]
    cmd += ["--eval-draws", "100", "--out", str(out)]
    env = {k: v for k, v in flower_env().items() if k != "RAY_ADDRESS"}
    with open(tmp_path / "train.log", "wb") as fh:
        train = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env)
    stop, seen, in_cluster = threading.Event(), {}, {}
    watchers = [
        threading.Thread(target=_watch_tree, args=(root, stop, names), daemon=True)
        for root, names in ((train.pid, seen), (ray_head.popen.pid, in_cluster))
    ]
    for w in watchers:
        w.start()
    try:
        code = train.wait(timeout=600)
    finally:
        stop.set()
        for w in watchers:
            w.join(timeout=10)
        if train.poll() is None:
            train.kill()
            train.wait(timeout=10)
    said = (tmp_path / "train.log").read_text(errors="replace")
    assert code == 0, said[-4000:]
    assert f"simulation engine on the Ray cluster at {ray_head.address}" in said, said[-3000:]
    assert "done 2 rounds" in said, said[-3000:]

    _, meta = load_model(out / "global_model.safetensors")
    assert meta.round == 2

    # The run started no Ray of its own: no GCS server or raylet ever ran under `uavfl train`,
    # and the driver (Flower's flwr-simulation process) was one of its processes ...
    assert seen, "the process watcher saw nothing"
    assert not [c for c in seen.values() if "gcs_server" in c or "raylet" in c], seen
    drivers = {pid for pid, c in seen.items() if "flwr-simulation" in c}
    assert drivers, sorted(seen.values())
    # ... and the cluster's GCS has that driver's job, whose ClientApp actors it placed.
    jobs, actors = _cluster_jobs_and_actors(ray_head.address)
    ours = [j for j in jobs if j.driver_pid in drivers]
    assert len(ours) == 1, [(j.driver_pid, j.is_dead) for j in jobs]
    assert ours[0].is_dead  # the driver disconnected when the run ended
    app_actors = [
        a for a in actors if a.job_id == ours[0].job_id and "ClientAppActor" in a.class_name
    ]
    assert len(app_actors) == 2, [(a.class_name, a.job_id.hex()) for a in actors]  # 2 CPUs
    # Each actor ran in a worker process of the cluster's raylet (not of the run).
    pids = {a.pid for a in app_actors}
    assert pids <= set(in_cluster) and not pids & set(seen), (pids, in_cluster)

    # Every UAV still flew its own mission into its own data log on disk: row for row what
    # the same UAV (id, seed) records on its own.
    scn = load_scenario(None)
    for uav in (0, 1):
        ref = UAV(scn, uav, 2, tmp_path / f"ref-{uav}", seed=0)
        ref.measure(2 * MEASUREMENTS)
        got = (out / "uavs" / f"uav-{uav:02d}" / "measurements.bin").read_bytes()
        want = (tmp_path / f"ref-{uav}" / "measurements.bin").read_bytes()
        assert len(got) == 12 * 2 * MEASUREMENTS and got == want, uav
    # the cluster's raylet ends the run's actor workers after the driver has gone, on its own
    # time (under CI load a ClientAppActor was still there at once): within 30 s
    deadline = time.monotonic() + 30.0
    while leftover_processes(str(out)) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert leftover_processes(str(out)) == []


def test_ray_address_where_nothing_listens_is_one_clear_error(
    tmp_path: Path, uavfl: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Checked before any process starts; 'auto' is resolved by Ray's lookup first."""
    dead = f"127.0.0.1:{free_port()}"
    monkeypatch.setenv("RAY_ADDRESS", dead)  # what Ray's 'auto' reads first
    here = {"cwd": tmp_path}

    def train(*args: str) -> Any:
        return uavfl("train", *args, "--out", str(tmp_path / "out"), **here)

    assert_one_line_error(
        train("--engine", "simulation", "--ray-address", dead),
        f"--ray-address {dead}: no Ray cluster answers there",
        "ray start --head --port",
    )
    assert_one_line_error(
        train("--engine", "simulation", "--ray-address", "auto"),
        f"--ray-address {dead} (from 'auto'): no Ray cluster answers there",
    )
    assert_one_line_error(
        train("--engine", "simulation", "--ray-address", "ray://x:1"),
        "ray-address must be '', 'auto' or HOST:PORT",
    )
    assert_one_line_error(
        train("--ray-address", dead), "a Ray cluster runs the simulation engine only"
    )
    assert not (tmp_path / "out").exists()  # nothing was started
    assert_one_line_error(
        uavfl(
            "submit", "--superlink", "127.0.0.1:1", "--ray-address", dead, "--rounds", "1", **here
        ),
        "--ray-address is for `uavfl train --engine simulation`",
    )
    # --resume takes where to run again (as --engine): the address given now is the one used.
    run = tmp_path / "crashed"
    run.mkdir()
    saved = {"run_config": {"num-uavs": 2, "num-server-rounds": 3, "ray-address": "auto"}}
    (run / "run.json").write_text(json.dumps(saved))
    assert_one_line_error(
        uavfl(
            "train", "--resume", str(run), "--engine", "simulation", "--ray-address", dead, **here
        ),
        f"--ray-address {dead}: no Ray cluster answers there",
    )
    assert_one_line_error(
        uavfl("train", "--resume", str(run), "--uavs", "3", **here), "drop --uavs"
    )
    assert sorted(p.name for p in run.iterdir()) == ["run.json"]  # nothing was started


def test_resume_may_change_the_ray_address_and_nothing_else(tmp_path: Path) -> None:
    """Where a run computes is no part of what it computes: a resumed run may name another
    cluster (or none), and a run.json from before the key existed resumes too."""
    from uavfl.common.errors import FederationError
    from uavfl.common.model import ModelSpec, build_model, get_weights
    from uavfl.common.modelfile import ModelMeta
    from uavfl.common.runconfig import RunSettings
    from uavfl.server.output import OutputFolder

    out = OutputFolder(tmp_path)
    cfg = RunSettings(out_dir=str(tmp_path), ray_address="10.0.0.1:6379").to_run_config()
    out.write_run_info({"run_config": {k: v for k, v in cfg.items() if k != "ray-address"}})
    spec = ModelSpec(width_m=1000.0, length_m=1000.0)
    meta = ModelMeta(round=1, scenario_name="s", scenario_sha256="x", spec=spec, metrics={})
    out.save_round(get_weights(build_model(spec, init_seed=1)), meta, keep_round_file=True)
    out.append_metrics({"round": 1})
    for address in ("10.0.0.1:6379", "auto", ""):
        assert out.resume_point({**cfg, "ray-address": address})[0] == 1
    with pytest.raises(FederationError, match=r"other settings \(seed\)"):
        out.resume_point({**cfg, "seed": 5})


def test_auto_is_resolved_as_ray_resolves_it_without_ray(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """RAY_ADDRESS first, then the latest `ray start`'s file in Ray's temp dir, then a local
    raylet; nothing found is one line naming `ray start --head`. No Ray module is imported."""
    from uavfl.server import ray_cluster

    monkeypatch.setenv("RAY_TMPDIR", str(tmp_path))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setattr(ray_cluster, "local_raylet_gcs_addresses", lambda: [])
    with pytest.raises(LaunchError, match=r"could not find any running Ray.*ray start --head"):
        ray_cluster._resolve_auto()
    monkeypatch.setattr(ray_cluster, "local_raylet_gcs_addresses", lambda: ["10.0.0.9:6379"])
    assert ray_cluster._resolve_auto() == "10.0.0.9:6379"
    (tmp_path / "ray").mkdir()
    (tmp_path / "ray" / "ray_current_cluster").write_text("10.0.0.2:6380\n")
    assert ray_cluster._resolve_auto() == "10.0.0.2:6380"  # the latest `ray start` wins
    monkeypatch.setenv("RAY_ADDRESS", "auto")
    assert ray_cluster._resolve_auto() == "10.0.0.2:6380"
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.3:7000")
    assert ray_cluster._resolve_auto() == "10.0.0.3:7000"
    monkeypatch.setenv("RAY_ADDRESS", "ray://10.0.0.3:10001")
    with pytest.raises(LaunchError, match="not a HOST:PORT of a Ray head"):
        ray_cluster._resolve_auto()


def test_no_module_imports_a_private_ray_module() -> None:
    import ast

    root = Path(__file__).resolve().parents[2]
    folders = ["uavfl", "common", "client", "server", "planner", "study"]
    private = []
    for path in sorted(p for f in folders for p in (root / f).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            private += [
                f"{path.relative_to(root)}:{node.lineno} {n}"
                for n in names
                if n.split(".")[0] == "ray" and any(p.startswith("_") for p in n.split("."))
            ]
    assert private == []


def test_a_running_raylet_is_found_by_its_gcs_address(ray_head: RayHead) -> None:
    from uavfl.server.ray_cluster import local_raylet_gcs_addresses

    # the raylet names its GCS by this machine's address (as Ray's own lookup would find it)
    port = ray_head.address.rsplit(":", 1)[1]
    found = local_raylet_gcs_addresses()
    assert [a for a in found if a.endswith(f":{port}")], found
