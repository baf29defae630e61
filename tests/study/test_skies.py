"""The confidence bound on a *learned* model: a small in-process federation in each mode, its
calibration from the UAVs' own held-out logs, judged at uniformly random places against the
exact truth (study/skies.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uavfl.common.conformal import ConformalCalibration
from uavfl.common.runconfig import RunSettings
from uavfl.study import skies

pytestmark = pytest.mark.federation  # trains (in process): slow


@pytest.mark.parametrize(
    ("world", "mode"), [("paper-18", "rsrp"), ("city-18", "rsrp"), ("uma-av-18", "link")]
)
def test_the_bound_of_a_learned_map_covers_the_truth(world: str, mode: str, tmp_path: Path) -> None:
    base = RunSettings(
        num_uavs=10,
        num_server_rounds=12,
        local_steps=10,
        measurements_per_round=500,
        holdout_every=5,
        seed=3,
    )
    (run,) = skies.run_skies(base, tmp_path, [world], [mode], points=6000, say=lambda _l: None)
    assert isinstance(run.calibration, ConformalCalibration)
    assert run.spec.measurement == mode
    for c in skies.CONFIDENCES:
        got = run.coverage[c]
        assert got["all"] >= c - 0.02, (c, got)
        if got["band_n"] >= 300:  # where paths are planned; on city-18 after 12 rounds the
            # band is its weak spot (0.869 at 0.9 measured: docs/design/rsrp.md)
            assert got["band"] >= c - 0.04, (c, got)
    # the coverage by distance to the world's edge partitions the same points
    for c in skies.CONFIDENCES:
        assert sum(n for _, n in run.coverage[c]["by_edge"]) == 6000
    assert "distance to the world's edge" in skies.markdown([run])
    # informative, not 1 everywhere: most of the flown area has a bound below 1 at 0.9
    assert run.coverage[0.9]["below_1"] > 0.6, run.coverage[0.9]
    pts = np.random.default_rng(0).uniform(0, 10_000, (500, 2))
    b = run.calibration.bound(pts, run.predict(pts), 0.95)
    assert np.all(b >= run.predict(pts) - 1e-12) and np.all(b <= 1.0)
