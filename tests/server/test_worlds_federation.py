"""`uavfl train --scenario city-18` on the deployment engine: a real SuperLink and real SuperNode
processes on 127.0.0.1 (2 UAVs, 2 short rounds), the UAVs measuring in the city's world."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uavfl.client.uav import UAV
from uavfl.common.modelfile import load_model
from uavfl.common.scenario import load_scenario

pytestmark = pytest.mark.federation

MEASUREMENTS = 100  # per UAV per round


def test_cli_train_on_the_city_with_the_deployment_engine(
    tmp_path: Path, leftover_processes: Any
) -> None:
    out = tmp_path / "city"
    cmd = [sys.executable, "-m", "uavfl", "train", "--scenario", "city-18", "--uavs", "2"]
    cmd += ["--rounds", "2", "--local-steps", "2", "--measurements", str(MEASUREMENTS)]
    cmd += ["--eval-grid", "8", "--eval-draws", "100", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "deployment engine" in proc.stderr and "done 2 rounds" in proc.stderr, proc.stderr
    city = load_scenario("city-18")
    assert city.sha256 != load_scenario("paper-18").sha256
    for r in (1, 2):
        _, meta = load_model(out / "models" / f"round-{r:04d}.safetensors")
        assert (meta.round, meta.scenario_name, meta.scenario_sha256) == (r, "city-18", city.sha256)
    _, latest = load_model(out / "global_model.safetensors")
    assert latest.round == 2 and latest.scenario_name == "city-18"
    run = json.loads((out / "run.json").read_text())
    assert run["scenario_sha256"] == city.sha256 and run["run_config"]["scenario"] == "city-18"
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["round"] for r in rows] == [1, 2]
    assert all(0 < r["mae"] < 1 and r["uavs_answered"] == 2 for r in rows)
    # Each UAV process measured in the city's world: its data log is, row for row, what the
    # same UAV (same id, seed) records flying the city-18 scenario here.
    for uav in (0, 1):
        ref = UAV(city, uav, 2, tmp_path / f"ref-{uav}", seed=0)
        ref.measure(2 * MEASUREMENTS)
        got = (out / "uavs" / f"uav-{uav:02d}" / "measurements.bin").read_bytes()
        want = (tmp_path / f"ref-{uav}" / "measurements.bin").read_bytes()
        assert len(got) == 12 * 2 * MEASUREMENTS and got == want, uav
        labels = np.frombuffer(got, dtype=np.float32).reshape(-1, 3)[:, 2]
        assert 0 < labels.mean() < 1  # both outcomes occur: a real channel, not a constant
    assert leftover_processes(str(out)) == []
