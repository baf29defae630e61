"""Accuracy metrics against the ground truth: near-GBS mask and the errors it feeds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uavfl.common.largescale import world_key
from uavfl.common.scenario import load_scenario
from uavfl.common.truth import map_errors, near_gbs_mask, truth_grid, truth_path


def test_near_gbs_mask_is_500_m_around_any_gbs() -> None:
    scn = load_scenario(None)
    x, y = scn.gbs_xy[0]
    pts = np.array([[x, y], [x + 499.0, y], [x + 501.0, y], [x + 300.0, y + 300.0]])
    # the other GBSs are > 1 km away from GBS 0, so only GBS 0 decides
    assert np.min(np.linalg.norm(scn.gbs_xy[1:] - [x, y], axis=1)) > 1000
    assert near_gbs_mask(scn.gbs_xy, pts).tolist() == [True, True, False, True]


def test_map_errors_reports_the_mae_on_the_masked_points() -> None:
    truth = np.array([0.0, 0.0, 1.0, 1.0])
    pred = np.array([0.1, 0.3, 1.0, 0.5])
    err = map_errors(pred, truth, near=np.array([True, True, False, False]))
    assert np.isclose(err["mae"], 0.9 / 4) and np.isclose(err["max_err"], 0.5)
    assert np.isclose(err["mae_near_gbs"], 0.2)
    assert "mae_near_gbs" not in map_errors(pred, truth)


def test_truth_cache_never_serves_a_world_older_code_built(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """city-18's LoS test changed (world-code version 2) but not its sha256: a truth cached under
    the old name must not be served; paper-18's cache name (version 1) stays as it was."""
    monkeypatch.setenv("UAVFL_CACHE", str(tmp_path))
    fake = {"xs": np.zeros(4), "ys": np.zeros(4), "outage": np.full((4, 4), 0.5)}
    fake["stderr"] = np.zeros((4, 4))
    for name in ("paper-18", "city-18"):
        scn = load_scenario(name)
        np.savez(tmp_path / f"truth-{scn.sha256[:16]}-n4-d10-s12345.npz", **fake)  # type: ignore[arg-type]
    paper, city = load_scenario("paper-18"), load_scenario("city-18")
    assert truth_path(paper, 4, 10).name == f"truth-{paper.sha256[:16]}-n4-d10-s12345.npz"
    assert truth_path(city, 4, 10).name == f"truth-{city.sha256[:16]}-w2-n4-d10-s12345.npz"
    assert world_key(city) == city.sha256 + "-w2" and world_key(paper) == paper.sha256
    assert np.all(truth_grid(paper, n=4, draws=10).outage == 0.5)  # its old file is still right
    fresh = truth_grid(city, n=4, draws=10)
    assert not np.all(fresh.outage == 0.5) and truth_path(city, 4, 10).is_file()
