"""Where the conformal bound's residuals speak: the support grid and the edge zone.

Two facts about the held-out places shape the bound (common/conformal.py):

- *Support.* Residuals speak for the places the UAVs flew over, nowhere else: a 200 m cell
  with fewer than SUPPORT_MIN held-out measurements gets the bound 1 (nothing is known there),
  like the link mode's kernel bound where no held-out data pools.
- *The edge zones.* Near the world's edge the map extrapolates: a random-waypoint flight's
  density falls to ~0 at its area's edge, so few rows are there, and the learned map's error
  climbs steeply towards it (paper-18 at R = 200, tuning seed 0, RSRP mode: MAE 0.09 within
  10 m of the edge, 0.05 at 25-50 m, 0.03 at 50-100 m, 0.016 at 100-175 m, 0.011 inside).
  Pooled with the interior's, those few residuals hardly move a bin's quantile, and the bound
  covered 0.3-0.7 at nominal 0.9 within 50 m of the edge. So each band of distance to the
  edge, EDGE_BANDS_M, is its own Mondrian group with its own quantiles (group-conditional
  conformal prediction, Vovk et al. 2005 ch. 4); a band with too few residuals for a rank
  borrows those of the band inside it (`pooled_rows`).

Numpy only.
"""

from __future__ import annotations

import math

import numpy as np

SUPPORT_CELL_M = 200.0
SUPPORT_MIN = 3  # held-out measurements a 200 m cell needs before it has a bound below 1
# zone z (1..3) holds the places nearer the edge than EDGE_BANDS_M[z - 1]; zone 0 the interior
EDGE_BANDS_M = (250.0, 100.0, 50.0)
ZONES = len(EDGE_BANDS_M) + 1


def support_shape(width_m: float, length_m: float) -> tuple[int, int]:
    return max(1, round(length_m / SUPPORT_CELL_M)), max(1, round(width_m / SUPPORT_CELL_M))


def support_counts(xy: np.ndarray, width_m: float, length_m: float) -> np.ndarray:
    """Held-out measurements per SUPPORT_CELL_M cell of the area, (ny, nx): where the UAVs flew."""
    ny, nx = support_shape(width_m, length_m)
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    ix = np.clip((pts[:, 0] / width_m * nx).astype(np.int64), 0, nx - 1)
    iy = np.clip((pts[:, 1] / length_m * ny).astype(np.int64), 0, ny - 1)
    return np.bincount(iy * nx + ix, minlength=ny * nx).astype(np.float64).reshape(ny, nx)


def zone_of(xy: np.ndarray, width_m: float, length_m: float) -> np.ndarray:
    """Each point's zone (int64): the number of EDGE_BANDS_M its distance to the area's edge is
    below (0 inside, ZONES - 1 nearest the edge); all 0 when the area is not known (width or
    length 0)."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if not (width_m > 0 and length_m > 0):
        return np.zeros(len(pts), dtype=np.int64)
    return _zone_at(edge_distance(pts, width_m, length_m))


def edge_distance(xy: np.ndarray, width_m: float, length_m: float) -> np.ndarray:
    """Each point's distance (m) to the nearest edge of the width_m x length_m area."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    x, y = pts[:, 0], pts[:, 1]
    return np.minimum(np.minimum(x, width_m - x), np.minimum(y, length_m - y))


def _zone_at(edge_distance_m: np.ndarray) -> np.ndarray:
    d = np.asarray(edge_distance_m, dtype=np.float64)
    return sum((d < band).astype(np.int64) for band in EDGE_BANDS_M)  # type: ignore[return-value]


def raster_zones(
    ny: int, nx: int, width_m: float, length_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(ny, nx) int64 each: the lowest and the highest zone of any point of each raster cell
    over the area (from the largest and the smallest distance to the edge a point of it can
    have), so that the largest bound over those zones bounds the whole cell."""
    x0 = np.arange(nx) * (width_m / nx)
    y0 = np.arange(ny) * (length_m / ny)
    x1, y1 = x0 + width_m / nx, y0 + length_m / ny
    near_x, far_x = np.minimum(x0, width_m - x1), np.minimum(x1, width_m - x0)
    near_y, far_y = np.minimum(y0, length_m - y1), np.minimum(y1, length_m - y0)
    near = np.minimum(near_y[:, None], near_x[None, :])
    far = np.minimum(far_y[:, None], far_x[None, :])
    return _zone_at(far), _zone_at(near)


def pooled_rows(
    per_row: np.ndarray, nb: int, zone: int, b: int, c: float, zones: int
) -> tuple[int, ...] | None:
    """The rows (zone * nb + bin; `per_row` holds each row's residual count) whose residuals
    give bin b of `zone` its quantile at confidence c: the bin, widened over neighbouring bins
    (towards the side with more residuals, both when tied) until the rank ceil((n + 1) c)
    exists, first within its zone, then with the zones inside it one by one (a band at the
    edge borrows from the band next to it, not from the interior first), then all. None if
    even all rows have too few (the margin is then 1)."""
    table = per_row.reshape(zones, nb)
    groups = [list(range(zone, k - 1, -1)) for k in range(zone, -1, -1)]
    if zone < zones - 1:  # the outer zones too, last (for the outermost, groups[-1] is all)
        groups.append(list(range(zones)))
    for group in groups:
        counts = table[group].sum(axis=0)
        lo = hi = b
        while True:
            n = counts[lo : hi + 1].sum()
            if math.ceil((n + 1) * c) <= n and n > 0:
                return tuple(z * nb + k for z in group for k in range(lo, hi + 1))
            if lo == 0 and hi == nb - 1:
                break
            left = counts[lo - 1] if lo > 0 else -1.0
            right = counts[hi + 1] if hi < nb - 1 else -1.0
            if left >= right:
                lo -= 1
            if right >= left and hi < nb - 1:
                hi += 1
    return None
