"""Weights that make a UAV's held-out places stand for uniformly random places of its area.

Held-out places are where a UAV flew, and a random-waypoint flight lingers in its area's
middle; the conformal bound (common/conformal.py) weights each residual by 1 / (the flight's
density there) so that its quantile is that of uniformly random places. Numpy only.
"""

from __future__ import annotations

import numpy as np

DENSITY_CELL_M = 50.0
DENSITY_BANDWIDTH_M = 100.0
MAX_WEIGHT = 10.0


def uniform_weights(
    width_m: float, length_m: float, flight_xy: np.ndarray, at: np.ndarray
) -> np.ndarray:
    """Weights that make residuals at `at` (a UAV's held-out positions) stand for uniformly
    random places of its flight's area (weighted conformal prediction under covariate shift,
    Tibshirani, Foygel Barber, Candes & Ramdas, NeurIPS 2019): w ~ 1 / f(q), f the density of
    the UAV's own flight (a 100 m kernel estimate from its positions), capped at MAX_WEIGHT x
    the mean and normalised to mean 1. A random-waypoint flight lingers in its area's middle;
    without this the bound is calibrated where the UAV flew most, where the map is best."""
    from uavfl.common.calibration import AnchorGrid, bilinear, residual_sums

    pts = np.asarray(at, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return np.empty(0)
    fxy = np.asarray(flight_xy, dtype=np.float64).reshape(-1, 2)
    grid = AnchorGrid(width_m, length_m, DENSITY_CELL_M)
    zeros = np.zeros(len(fxy))
    dens = residual_sums(fxy, zeros, zeros, grid, DENSITY_BANDWIDTH_M)["weight"]
    f = bilinear(grid, dens, pts)
    f = np.maximum(f, 1e-12 + f.max() / MAX_WEIGHT / 10.0)
    w = 1.0 / f
    w = np.minimum(w / w.mean(), MAX_WEIGHT)
    return w / w.mean()
