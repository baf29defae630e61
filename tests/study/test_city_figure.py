"""scripts/city_figure.py (the README's city figure) end to end on a small city-18 model."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from uavfl.common.model import ModelSpec, build_model, get_weights, predict_outage
from uavfl.common.modelfile import ModelMeta, save_model
from uavfl.common.scenario import load_scenario
from uavfl.common.truth import truth_grid

REPO = Path(__file__).resolve().parents[2]
README_FIGURE = REPO / "docs" / "img" / "city_truth_vs_learned.png"
GRID, DRAWS = 30, 200


def _fitted_city_model(path: Path) -> None:
    """A city-18 model fitted centrally to a coarse truth (soft labels): islands, not a fog."""
    import torch

    scn = load_scenario("city-18")
    truth = truth_grid(scn, n=GRID, draws=DRAWS)
    spec = ModelSpec(width_m=scn.width_m, length_m=scn.length_m)
    model = build_model(spec, init_seed=0)
    x = torch.tensor(truth.points, dtype=torch.float32)
    y = torch.tensor(truth.outage.ravel(), dtype=torch.float32)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        for _ in range(300):
            logp = torch.log_softmax(model(x), dim=-1)
            loss = -(y * logp[:, 0] + (1 - y) * logp[:, 1]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    meta = ModelMeta(round=1, scenario_name=scn.name, scenario_sha256=scn.sha256, spec=spec)
    save_model(path, get_weights(model), meta)


def test_city_figure_script_draws_and_reports_what_it_measured(tmp_path: Path) -> None:
    model = tmp_path / "city.safetensors"
    _fitted_city_model(model)
    out = tmp_path / "fig.png"
    cmd = [sys.executable, str(REPO / "scripts" / "city_figure.py"), "--model", str(model)]
    cmd += ["--out", str(out), "--truth-grid", str(GRID), "--truth-draws", str(DRAWS)]
    cmd += ["--waypoint-draws", "200", "--window-m", "600", "--window-step-m", "50"]
    cmd += ["--min-pair-m", "2000", "--raster", "20", "--budget", "60", "--p0", "0.4"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    text = proc.stdout
    # The MAE it prints is the model's against the same truth grid.
    from uavfl.common.modelfile import load_model

    net, _ = load_model(model)
    truth = truth_grid(load_scenario("city-18"), n=GRID, draws=DRAWS)
    mae = np.abs(predict_outage(net, truth.points) - truth.outage.ravel()).mean()
    got = float(re.search(r"MAE vs truth \(30 x 30, 200 draws\): ([0-9.]+)", text).group(1))  # type: ignore[union-attr]
    assert abs(got - mae) < 5e-5, (got, mae)
    m = re.search(r"max predicted outage ([0-9.]+)", text)
    assert m and float(m.group(1)) <= 0.4  # planned on the learned map at P0
    m = re.search(
        r"true outage along it .*: max ([0-9.]+), mean ([0-9.]+), above P0 at ([0-9.]+)%", text
    )
    assert m and 0 <= float(m.group(2)) <= float(m.group(1)) <= 1 and 0 <= float(m.group(3)) <= 100
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and 20_000 < len(data) < 300_000


def test_the_readme_figure_is_committed_and_small() -> None:
    data = README_FIGURE.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) < 300_000
    # shown where the worlds are described (the README shows the skies figure instead)
    assert "../img/city_truth_vs_learned.png" in (REPO / "docs/design/worlds.md").read_text()
    skies = REPO / "docs" / "img" / "skies_city.png"
    assert skies.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and skies.stat().st_size < 300_000
    assert "docs/img/skies_city.png" in (REPO / "README.md").read_text()
