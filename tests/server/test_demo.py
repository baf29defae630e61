"""`uavfl demo` end to end with few rounds: train, serve, plan over HTTP, draw, stop."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from uavfl.common.modelfile import load_model
from uavfl.server.output import read_metrics

pytestmark = pytest.mark.federation


def test_demo_end_to_end(tmp_path: Path, leftover_processes: Any) -> None:
    out = tmp_path / "demo"
    # After two tiny rounds the map is still vague (outage ~0.5 everywhere): P0 = 0.9 makes the
    # default pair feasible, so the whole chain runs through to a path.
    cmd = [
        sys.executable,
        "-X",
        "importtime",  # the demo process's own imports, on its stderr (children log elsewhere)
        "-m",
        "uavfl",
        "demo",
        "--uavs",
        "2",
        "--rounds",
        "2",
        "--local-steps",
        "2",
        "--measurements",
        "200",
        "--eval-grid",
        "10",
        "--p0",
        "0.9",
        "--out",
        str(out),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text
    for needle in (
        "SuperLink up",
        "round 2/2",
        "planning API up",
        "path length",
        "flight time",
        "waypoints",
        "max predicted outage",
        "planning time",
        "planning API stopped",
    ):
        assert needle in text, needle
    png = out / "demo_map.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The map is the service's (GET /map): the demo process itself never loads torch.
    imported = [ln.rsplit("|", 1)[-1].strip() for ln in proc.stderr.splitlines() if "|" in ln]
    assert "matplotlib" in imported and "torch" not in imported
    # The demo calibrates only the model it serves (calibrate-every 0): round 1's row and model
    # file carry no held-out sums, round 2's do, over both rounds' held-out rows.
    rows = read_metrics(out)
    assert [r["round"] for r in rows] == [1, 2]
    assert "holdout_count" not in rows[0] and rows[1]["holdout_count"] == 2 * 2 * 200 // 5
    _, first = load_model(out / "models" / "round-0001.safetensors")
    _, served = load_model(out / "demo_model.safetensors")
    assert first.calibration is None
    assert served.round == 2 and served.calibration is not None and served.calibration.round == 2
    assert leftover_processes(str(out)) == []


def test_demo_infeasible_pair_says_what_to_ask_for(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    cmd = [
        sys.executable,
        "-m",
        "uavfl",
        "demo",
        "--uavs",
        "1",
        "--rounds",
        "1",
        "--local-steps",
        "1",
        "--measurements",
        "100",
        "--eval-grid",
        "10",
        "--p0",
        "0.01",
        "--out",
        str(out),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "no path" in proc.stderr and "try --p0" in proc.stderr
    assert (out / "demo_map.png").is_file()
