"""Planner fixtures: small trained models (fitted centrally), synthetic maps with known answers."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest

from planner.outage_map import OutageMap, build_map, disks_outage_fn

REPO = Path(__file__).resolve().parents[2]
TEST_RASTER_M = 25.0  # coarser than the service default (10 m) so each model load stays ~1 s


def train_model(path: Path, round_: int = 1, steps: int = 150, seed: int = 0) -> None:
    """Fit an OutageNet to the paper scenario's 50 x 50 truth grid (soft labels, Adam) and save."""
    import torch

    from common.model import ModelSpec, build_model, get_weights, predict_outage
    from common.modelfile import ModelMeta, save_model
    from common.scenario import load_scenario
    from common.truth import truth_grid

    scn = load_scenario()
    truth = truth_grid(scn, n=50, draws=500)
    spec = ModelSpec(width_m=scn.width_m, length_m=scn.length_m)
    model = build_model(spec, init_seed=seed)
    x = torch.tensor(truth.points, dtype=torch.float32)
    y = torch.tensor(truth.outage.ravel(), dtype=torch.float32)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        for _ in range(steps):
            logp = torch.log_softmax(model(x), dim=-1)
            loss = -(y * logp[:, 0] + (1 - y) * logp[:, 1]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    mae = float(np.abs(predict_outage(model, truth.points) - truth.outage.ravel()).mean())
    meta = ModelMeta(
        round=round_,
        scenario_name=scn.name,
        scenario_sha256=scn.sha256,
        spec=spec,
        metrics={"mae": mae, "train_loss": float(loss)},
    )
    save_model(path, get_weights(model), meta)


@dataclass(frozen=True)
class TrainedModels:
    """Two different trained models of the paper scenario (rounds 1 and 2)."""

    round1: Path
    round2: Path


@pytest.fixture(scope="session")
def trained(tmp_path_factory: pytest.TempPathFactory) -> TrainedModels:
    d = tmp_path_factory.mktemp("trained")
    r1, r2 = d / "round-0001.safetensors", d / "round-0002.safetensors"
    train_model(r1, round_=1, steps=150, seed=0)
    train_model(r2, round_=2, steps=60, seed=1)
    return TrainedModels(r1, r2)


@pytest.fixture(scope="session")
def disk_map() -> OutageMap:
    """2 km x 1 km: two disks joined by a corridor, a separate island, outage elsewhere."""
    disks = [(300.0, 500.0, 250.0), (1100.0, 500.0, 300.0), (1700.0, 500.0, 120.0)]
    fn = disks_outage_fn(disks)
    corridor_fn = _with_corridor(fn, y0=470.0, y1=530.0, x0=300.0, x1=1100.0)
    return build_map(corridor_fn, 2000.0, 1000.0, 10.0)


def _with_corridor(fn, y0: float, y1: float, x0: float, x1: float):  # type: ignore[no-untyped-def]
    def g(xy: np.ndarray) -> np.ndarray:
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        out = fn(pts)
        inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
        return np.where(inside, 0.1, out)

    return g


@pytest.fixture(scope="session")
def obstacle_map() -> OutageMap:
    """2 km x 2 km, connected everywhere except one disk obstacle of radius 400 m at the centre."""
    return build_map(
        disks_outage_fn([(1000.0, 1000.0, 400.0)], inside=0.9, outside=0.1), 2000.0, 2000.0, 10.0
    )


# ---------------------------------------------------------------- a real uvicorn process


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Server:
    base: str
    proc: subprocess.Popen[bytes]
    log: Path

    def log_tail(self) -> str:
        return self.log.read_text(errors="replace")[-3000:]


@contextlib.contextmanager
def run_server(model: Path, log: Path, *extra: str, wait_model: bool = True) -> Iterator[Server]:
    """`uavfl serve` in a subprocess on a free 127.0.0.1 port; stopped by its PID afterwards."""
    port = free_port()
    env = dict(os.environ, UAVFL_RASTER_M=str(TEST_RASTER_M), UAVFL_POLL_S="0.2")
    cmd = [
        sys.executable,
        "-m",
        "common.cli",
        "serve",
        "--model",
        str(model),
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--log-level",
        "warning",
        *extra,
    ]
    with log.open("wb") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO, env=env)
    srv = Server(f"http://127.0.0.1:{port}", proc, log)
    try:
        deadline = time.monotonic() + 120
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"server exited with {proc.returncode}: {srv.log_tail()}")
            with contextlib.suppress(httpx.HTTPError):
                r = httpx.get(srv.base + "/healthz", timeout=2)
                if r.status_code == 200 or (not wait_model and r.status_code == 503):
                    break
            if time.monotonic() > deadline:
                raise AssertionError(f"server not ready in 120 s: {srv.log_tail()}")
            time.sleep(0.2)
        yield srv
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=15)
