"""The bound map: its rasters over-approximate the exact bound in every cell."""

from __future__ import annotations

import numpy as np

from uavfl.common.calibration import AnchorGrid, calibration_from_sums, residual_sums
from uavfl.planner.bound import bound_map
from uavfl.planner.outage_map import build_map


def test_bound_map_upper_covers_exact_bound() -> None:
    rng = np.random.default_rng(0)
    grid = AnchorGrid(1000.0, 1000.0, 50.0)
    xy = rng.uniform(0, 1000, size=(40_000, 2))
    pred = 0.3 + 0.1 * np.cos(xy[:, 0] / 200.0)
    y = (rng.random(len(xy)) < pred + 0.03).astype(float)
    cal = calibration_from_sums(residual_sums(xy, y, pred, grid, 150.0), grid, 150.0, len(xy), 1)

    def fn(pts: np.ndarray) -> np.ndarray:
        return 0.3 + 0.1 * np.cos(pts[:, 0] / 200.0)

    mean = build_map(fn, 1000.0, 1000.0, 25.0)
    bmap = bound_map(mean, cal, 0.95)
    pts = rng.uniform(0, 1000, size=(5000, 2))
    iy, ix = bmap.cell_index(pts)
    exact = bmap.exact(pts)
    assert np.all(exact >= fn(pts) - 1e-12)
    assert np.all(bmap.upper[iy, ix] >= exact - 1e-3)  # the mean's upper: ~linear cells
    assert float(np.mean(exact - fn(pts))) > 0.01  # the margin is real (bias 0.03 + z se)
