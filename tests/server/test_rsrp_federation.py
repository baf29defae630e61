"""`uavfl train --measurement rsrp` on the deployment engine (a real SuperLink and real SuperNode
processes on 127.0.0.1), then `uavfl serve` of its model: every route works on an RSRP model."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.planner.plannertest_support import run_server
from uavfl.client.dataset import row_dtype
from uavfl.client.uav import UAV
from uavfl.common import rsrp
from uavfl.common.conformal import ConformalCalibration
from uavfl.common.modelfile import load_model
from uavfl.common.scenario import load_scenario

pytestmark = pytest.mark.federation

MEASUREMENTS = 150  # per UAV per round


def test_rsrp_mode_trains_over_flower_and_its_model_serves_every_route(
    tmp_path: Path, leftover_processes: Any
) -> None:
    out = tmp_path / "rsrp"
    cmd = [sys.executable, "-m", "uavfl", "train", "--measurement", "rsrp", "--uavs", "2"]
    cmd += ["--rounds", "2", "--local-steps", "2", "--measurements", str(MEASUREMENTS)]
    cmd += ["--holdout-every", "2", "--eval-grid", "8", "--eval-draws", "100", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "deployment engine" in proc.stderr and "done 2 rounds" in proc.stderr, proc.stderr
    _, meta = load_model(out / "global_model.safetensors")
    assert meta.spec.measurement == "rsrp" and meta.spec.rsrp_cells == 8
    assert isinstance(meta.calibration, ConformalCalibration)
    assert meta.calibration.count == 2 * 2 * MEASUREMENTS // 2  # every 2nd position, 2 UAVs
    run = json.loads((out / "run.json").read_text())
    assert run["run_config"]["measurement"] == "rsrp"
    paper = load_scenario("paper-18")
    k = meta.spec.rsrp_cells
    for uav in (0, 1):
        got = np.fromfile(out / "uavs" / f"uav-{uav:02d}" / "measurements.bin", row_dtype(k))
        assert len(got) == 2 * MEASUREMENTS
        # each UAV process measured as the same UAV here does, report for report ...
        ref = UAV(paper, uav, 2, tmp_path / f"ref-{uav}", seed=0, modem=rsrp.RsrpSpec())
        ref.measure(2 * MEASUREMENTS)
        want = np.fromfile(tmp_path / f"ref-{uav}" / "measurements.bin", row_dtype(k))
        assert np.array_equal(got["cells"], want["cells"])
        assert np.array_equal(got["rsrp"], want["rsrp"])
        # ... and its link bits are the paper's own draws: the modem has a stream of its own
        link = UAV(paper, uav, 2, tmp_path / f"link-{uav}", seed=0)
        link.measure(2 * MEASUREMENTS)
        assert np.array_equal(got["label"], link.log.labels.astype(np.float32))
        assert np.all(got["cells"][:, 0] >= 0) and np.all(got["rsrp"] <= -44)
    with run_server(out / "global_model.safetensors", tmp_path / "serve.log") as srv:
        model = httpx.get(srv.base + "/model", timeout=30).json()
        assert model["planner"]["calibrated"] is True and model["scenario_matches"] is True
        assert model["spec"]["measurement"] == "rsrp"  # the file says which mode it is
        assert model["calibration"]["kind"] == "conformal"
        body = {"points": [[2000.0, 2000.0], [5000.0, 5000.0]], "confidence": 0.95}
        r = httpx.post(srv.base + "/outage", json=body, timeout=60)
        assert r.status_code == 200, r.text
        got_out = r.json()
        assert all(b >= o for b, o in zip(got_out["bound"], got_out["outage"], strict=True))
        plan = {"start": [5000.0, 4900.0], "goal": [5000.0, 5100.0], "p0": 0.9, "confidence": 0.95}
        r = httpx.post(srv.base + "/plan", json=plan, timeout=120)
        # 2 UAVs x 300 positions leave most of the area unflown, where the bound is 1: a path,
        # or a refusal that says it is the bound's
        assert r.status_code in (200, 409), r.text
        if r.status_code == 409:
            assert r.json()["detail"]["reason"].endswith("_at_confidence"), r.text
        r = httpx.post(srv.base + "/plan", json={**plan, "confidence": None}, timeout=120)
        assert r.status_code in (200, 409), r.text
        r = httpx.get(srv.base + "/map", params={"step_m": 1000, "confidence": 0.95}, timeout=60)
        assert r.status_code == 200, r.text
    assert leftover_processes(str(out)) == []
