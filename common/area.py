"""The area every map covers, [0, width] x [0, length] metres: which points lie in it.

The one definition of "inside the area" (a closed rectangle; NaN and infinite points are
outside), for the scenario, the planner's outage map and the benchmarks alike.
"""

from __future__ import annotations

import numpy as np


def inside_area(xy: np.ndarray, width_m: float, length_m: float) -> np.ndarray:
    """Boolean mask over the points (..., 2) in the closed rectangle [0, width] x [0, length]."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.asarray(
        np.isfinite(xy).all(axis=-1)
        & (xy[..., 0] >= 0.0)
        & (xy[..., 0] <= width_m)
        & (xy[..., 1] >= 0.0)
        & (xy[..., 1] <= length_m)
    )
