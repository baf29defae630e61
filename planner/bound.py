"""The outage map of the calibrated upper bound: the mean map plus the calibration's margin.

Two kinds of calibration: the kernel margin of held-out bits, a function of position added to
the mean (common/calibration.py), and the conformal bound of held-out RSRP reports (the RSRP
mode's, and the link mode's by default), a nondecreasing function of
the prediction itself (common/conformal.py), 1 outside the places the UAVs flew. For the second
the rasters are mapped through it: `upper` stays >= the bound anywhere in a cell because the
bound is monotone in the mean, and a cell with a corner outside the support is 1.
"""

from __future__ import annotations

import numpy as np

from uavfl.common.conformal import ConformalCalibration
from uavfl.common.modelfile import AnyCalibration
from uavfl.planner.outage_map import OutageFn, OutageMap


def bound_fn(fn: OutageFn, calibration: AnyCalibration, confidence: float) -> OutageFn:
    """The exact bound at points: min(1, fn(q) + margin(q))."""

    def bound(xy: np.ndarray) -> np.ndarray:
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return calibration.bound(pts, np.asarray(fn(pts)), confidence)

    return bound


def bound_map(omap: OutageMap, calibration: AnyCalibration, confidence: float) -> OutageMap:
    """The OutageMap a planner at `confidence` works on, built from the mean map's rasters.

    The margin is evaluated at the raster's cell corners: `values` gains the corners' mean
    margin, `upper` their largest, so `upper` stays >= the bound anywhere in the cell whenever
    the mean's `upper` is >= the mean there (max(a + b) <= max a + max b). No model call.
    """
    if isinstance(calibration, ConformalCalibration):
        values, upper = calibration.bound_rasters(
            omap.values, omap.upper, omap.width_m, omap.length_m, confidence
        )
        return OutageMap(
            omap.width_m, omap.length_m, values, upper, bound_fn(omap.fn, calibration, confidence)
        )
    ny, nx = omap.shape
    edges_x = np.linspace(0.0, omap.width_m, nx + 1)
    edges_y = np.linspace(0.0, omap.length_m, ny + 1)
    c = calibration.margin_grid(edges_x, edges_y, confidence)
    corners = np.stack([c[:-1, :-1], c[:-1, 1:], c[1:, :-1], c[1:, 1:]])
    return OutageMap(
        omap.width_m,
        omap.length_m,
        np.minimum(1.0, omap.values + corners.mean(axis=0)),
        np.minimum(1.0, omap.upper + corners.max(axis=0)),
        bound_fn(omap.fn, calibration, confidence),
    )
