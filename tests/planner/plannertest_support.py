"""Helpers shared by the planner tests: a second model from a first, calibrations, `uavfl serve`.

The first model is fitted centrally by `bench.oracles.train_model` (conftest `trained`); its
calibration is made the way the UAVs make theirs: held-out labels drawn from the channel at
positions the model never trained on, kernel residual sums against its predictions.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from uavfl.common.processes import stop

REPO = Path(__file__).resolve().parents[2]
UAVFL = [sys.executable, "-m", "uavfl"]
TEST_RASTER_M = 25.0  # coarser than the service default (10 m) so each model load stays ~1 s


def derive_model(src: Path, dst: Path, round_: int, outage_logit_shift: float) -> None:
    """A second, different model without a second training: shift the outage logit (and, if
    the first was calibrated, calibrate the second against its own predictions)."""
    from dataclasses import replace

    from uavfl.common.model import get_weights
    from uavfl.common.modelfile import load_model, save_model

    model, meta = load_model(src)
    w = get_weights(model)
    last = sorted(k for k in w if k.endswith(".bias"))[-1]
    w[last] = w[last] + np.array([outage_logit_shift, -outage_logit_shift], dtype=np.float32)
    save_model(dst, w, replace(meta, round=round_, version="", calibration=None))
    if meta.calibration is not None:
        calibrate_model(dst, dst)


def holdout_calibration(model_path: Path, n: int = 40_000, seed: int = 7) -> Any:
    """The Calibration a federation would aggregate: `n` held-out measurements (one fading draw
    each, common.channel.sample_labels) at uniform positions, split over 4 "UAVs" whose kernel
    sums are added, as the server adds them."""
    from uavfl.common.calibration import (
        DEFAULT_BANDWIDTH_M,
        AnchorGrid,
        add_sums,
        calibration_from_sums,
        residual_sums,
    )
    from uavfl.common.channel import sample_labels
    from uavfl.common.model import predict_outage
    from uavfl.common.modelfile import load_model
    from uavfl.common.scenario import load_scenario

    model, meta = load_model(model_path)
    scn = load_scenario()
    rng = np.random.default_rng(seed)
    grid = AnchorGrid(meta.spec.width_m, meta.spec.length_m)
    parts = []
    for _ in range(4):
        xy = rng.uniform([0.0, 0.0], [meta.spec.width_m, meta.spec.length_m], (n // 4, 2))
        outage = 1 - sample_labels(scn, xy, rng)  # labels are 1 = connected
        parts.append(residual_sums(xy, outage, predict_outage(model, xy), grid))
    return calibration_from_sums(add_sums(parts), grid, DEFAULT_BANDWIDTH_M, n, meta.round)


def constant_calibration(width_m: float, length_m: float, margin: float) -> Any:
    """A calibration that says "+margin everywhere": bias `margin`, no spread, plenty of data."""
    from uavfl.common.calibration import DEFAULT_BANDWIDTH_M, AnchorGrid, calibration_from_sums

    grid = AnchorGrid(width_m, length_m)
    w = np.full(grid.shape, 1e4)
    sums = {"weight": w, "residual": margin * w, "variance": 0.0 * w, "weight_sq": w * 10.0}
    return calibration_from_sums(sums, grid, DEFAULT_BANDWIDTH_M, 10**6, 0)


def calibrate_model(src: Path, dst: Path, calibration: Any = None) -> Path:
    """`src` with a calibration (default: holdout_calibration of src) saved at `dst`."""
    from dataclasses import replace

    from uavfl.common.model import get_weights
    from uavfl.common.modelfile import load_model, save_model

    cal = calibration if calibration is not None else holdout_calibration(src)
    model, meta = load_model(src)
    save_model(dst, get_weights(model), replace(meta, version="", calibration=cal))
    return dst


@dataclass(frozen=True)
class TrainedModels:
    """Two different trained, calibrated models of the paper scenario (rounds 1 and 2), and
    round 1 without its calibration (a model trained without held-out measurements)."""

    round1: Path
    round2: Path
    uncalibrated: Path


def check_model_info(openapi: dict[str, Any], text: str) -> dict[str, Any]:
    """GET /model's answer (its JSON text) is what /openapi.json documents: a ModelInfo whose
    properties, all required, are exactly the answer's keys (and its `planner` a
    PlannerLimits), and the answer validates strictly against that model and round-trips to
    the same JSON. Returns the answer."""
    from uavfl.planner.schemas import ModelInfo

    answer = json.loads(text)
    ok = openapi["paths"]["/model"]["get"]["responses"]["200"]["content"]["application/json"]
    assert ok["schema"] == {"$ref": "#/components/schemas/ModelInfo"}
    schemas = openapi["components"]["schemas"]
    info, limits = schemas["ModelInfo"], schemas["PlannerLimits"]
    assert list(info["properties"]) == list(answer) == list(ModelInfo.model_fields)
    assert set(info["required"]) == set(answer)
    assert info["properties"]["planner"] == {"$ref": "#/components/schemas/PlannerLimits"}
    assert list(limits["properties"]) == list(answer["planner"])
    assert set(limits["required"]) == set(answer["planner"])
    parsed = ModelInfo.model_validate_json(text, strict=True)
    assert parsed.model_dump(mode="json") == answer
    return answer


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
def run_server(
    model: Path,
    log: Path,
    *extra: str,
    wait_model: bool = True,
    env_extra: dict[str, str] | None = None,
    scheme: str = "http",
    verify: Any = True,
) -> Iterator[Server]:
    """`uavfl serve` in a subprocess on a free 127.0.0.1 port; stopped by its PID afterwards."""
    port = free_port()
    # Model rasters in a private cache; compiled kernels in the shared one (compiled once).
    env = dict(
        os.environ,
        UAVFL_RASTER_M=str(TEST_RASTER_M),
        UAVFL_POLL_S="0.2",
        UAVFL_CACHE=str(log.parent / f"cache-{port}"),
        NUMBA_CACHE_DIR=os.environ.get("NUMBA_CACHE_DIR")
        or str(Path.home() / ".cache" / "uavfl" / "numba"),
        **(env_extra or {}),
    )
    cmd = [
        *UAVFL,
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
    srv = Server(f"{scheme}://127.0.0.1:{port}", proc, log)
    try:
        deadline = time.monotonic() + 120
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"server exited with {proc.returncode}: {srv.log_tail()}")
            with contextlib.suppress(httpx.HTTPError):
                r = httpx.get(srv.base + "/healthz", timeout=2, verify=verify)
                if r.status_code == 200 or (not wait_model and r.status_code == 503):
                    break
            if time.monotonic() > deadline:
                raise AssertionError(f"server not ready in 120 s: {srv.log_tail()}")
            time.sleep(0.2)
        yield srv
    finally:
        stop(proc, grace_s=15, kill_wait_s=15)


# ---------------------------------------------------------------- bad inputs (both API test files)

GOOD = {"start": [1000.0, 1000.0], "goal": [2000.0, 2000.0], "p0": 0.5}
BAD_PLAN: list[tuple[dict[str, Any], str]] = [
    ({k: v for k, v in GOOD.items() if k != "p0"}, "p0"),
    ({**GOOD, "p0": 0.0}, "p0"),
    ({**GOOD, "p0": 1.0}, "p0"),
    ({**GOOD, "p0": -0.2}, "p0"),
    ({**GOOD, "p0": "0.3"}, "p0"),
    ({**GOOD, "p0": True}, "p0"),
    ({**GOOD, "start": [1.0]}, "start"),
    ({**GOOD, "start": [1.0, 2.0, 3.0]}, "start"),
    ({**GOOD, "start": "1,2"}, "start"),
    ({**GOOD, "goal": [1.0, "x"]}, "goal.1"),
    ({**GOOD, "goal": [None, 1.0]}, "goal.0"),
    ({**GOOD, "mode": "slow"}, "mode"),
    ({**GOOD, "seed": -1}, "seed"),
    ({**GOOD, "seed": 1.5}, "seed"),
    ({**GOOD, "seed": "3"}, "seed"),
    ({**GOOD, "seed": 2**32}, "seed"),
    ({**GOOD, "time_budget_s": -1.0}, "time_budget_s"),
    ({**GOOD, "time_budget_s": 0}, "time_budget_s"),
    ({**GOOD, "time_budget_s": 11.0}, "time_budget_s"),  # above the 10 s cap
    ({**GOOD, "time_budget_s": "2"}, "time_budget_s"),
    ({**GOOD, "speed": 3}, "speed"),
    ({**GOOD, "confidence": 0.5}, "confidence"),  # (0.5, 1) exclusive
    ({**GOOD, "confidence": 1.0}, "confidence"),
    ({**GOOD, "confidence": 0.3}, "confidence"),
    ({**GOOD, "confidence": "0.95"}, "confidence"),
    ({**GOOD, "confidence": True}, "confidence"),
    ({**GOOD, "confidence": "off"}, "confidence"),
]
RAW_PLAN: list[tuple[str, str]] = [
    ('{"start": [NaN, 1000], "goal": [2000, 2000], "p0": 0.5}', "start.0"),
    ('{"start": [1000, 1000], "goal": [Infinity, 2000], "p0": 0.5}', "goal.0"),
    ('{"start": [1000, 1000], "goal": [2000, -Infinity], "p0": 0.5}', "goal.1"),
    ('{"start": [1000, 1000], "goal": [2000, 2000], "p0": NaN}', "p0"),
    (
        '{"start": [1000, 1000], "goal": [2000, 2000], "time_budget_s": Infinity, "p0": 0.5}',
        "time_budget_s",
    ),
    ('{"start": [1000, 1000], "goal": [2000, 2000], "p0": 0.5, "confidence": NaN}', "confidence"),
    ('{"start": [1000, 1000], "goal": ', ""),
    ("[1, 2]", ""),
    ("", ""),
]


# ---------------------------------------------------------------- models of other worlds


def untrained_model(path: Path, scenario: str, round_: int = 1, seed: int = 0) -> Path:
    """A model file of `scenario` with freshly initialised weights: what the console and the API
    need of a model of another world (its scenario name and sha256), without a training run."""
    from uavfl.common.model import ModelSpec, build_model, get_weights
    from uavfl.common.modelfile import ModelMeta, save_model
    from uavfl.common.scenario import load_scenario

    scn = load_scenario(scenario)
    spec = ModelSpec(width_m=scn.width_m, length_m=scn.length_m)
    meta = ModelMeta(round=round_, scenario_name=scn.name, scenario_sha256=scn.sha256, spec=spec)
    save_model(path, get_weights(build_model(spec, init_seed=seed)), meta)
    return path
