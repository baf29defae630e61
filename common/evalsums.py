"""A UAV's evaluate reply: its calibration and reliability sums as one flat float64 vector.

One vector, not seven arrays: Flower moves every Array as separate objects, each an HTTP
request per hop (see common/packing.py). float32 on the way (0.64 MB on the 50 m grid over
10 km, like a weight update): each UAV's sums are computed in float64 and rounded once, to a
relative 6e-8, far below the statistical error of the bound, and the server adds them up in
float64. Half the bytes of float64 matter: Flower's ServerApp blocks on a reply whose upload
its sender never finished (a UAV killed mid-push) until the object-push session expires, so
the less a UAV uploads, the smaller that window. Numpy only (the thin ClientApp forwards this
vector).
"""

from __future__ import annotations

import numpy as np

from uavfl.common.calibration import RELIABILITY_BINS, SUM_KEYS
from uavfl.common.conformal import PRED_BINS, RESIDUAL_BINS
from uavfl.common.conformal_support import ZONES, support_shape
from uavfl.common.errors import PackingError

# the RSRP mode's residual histogram and its noise sums, appended
CONFORMAL_KEYS = (
    "counts",
    "noise_sq",
    "noise_n",
    "match_var",
    "support",
)
PER_BIN_KEYS = CONFORMAL_KEYS[1:-1]  # one value per (zone, prediction bin) row each
ROWS = ZONES * PRED_BINS
CONFORMAL_SIZE = ROWS * RESIDUAL_BINS + len(PER_BIN_KEYS) * ROWS  # + the support grid's cells

SUMS_KEY = "holdout-sums"  # the ArrayRecord key of the vector
# A train message may carry the evaluate step of the round that made its weights: its config
# under EVALUATE_KEY, the reply's sums and metrics under EVALUATE_ARRAYS / EVALUATE_METRICS.
EVALUATE_KEY = "evaluate"
EVALUATE_ARRAYS = "evaluate-arrays"
EVALUATE_METRICS = "evaluate-metrics"
# The evaluate message's config keys (besides spec.*, server-round and the weight layout).
GRID_KEYS = ("calibration.width-m", "calibration.length-m", "calibration.cell-m")
BANDWIDTH_KEY = "calibration.bandwidth-m"
RELIABILITY_KEYS = ("count", "pred_sum", "outage_sum")


def pack_sums(
    calibration: dict[str, np.ndarray],
    reliability: dict[str, np.ndarray],
    conformal: dict[str, np.ndarray] | None = None,
) -> np.ndarray:
    """SUM_KEYS grids, then RELIABILITY_KEYS histograms, then (RSRP mode) the conformal
    residual counts, raveled in that order (float32: counts up to 2^24 stay exact)."""
    parts = [np.asarray(calibration[k], np.float64).ravel() for k in SUM_KEYS]
    parts += [np.asarray(reliability[k], np.float64).ravel() for k in RELIABILITY_KEYS]
    if conformal is not None:
        parts += [np.asarray(conformal[k], np.float64).ravel() for k in CONFORMAL_KEYS]
    return np.concatenate(parts).astype(np.float32)


def split_conformal(
    flat: np.ndarray,
    width_m: float,
    length_m: float,
    grid_shape: tuple[int, int],
    bins: int = RELIABILITY_BINS,
) -> tuple[np.ndarray, dict[str, np.ndarray] | None]:
    """(the link-mode part of a packed vector, the RSRP mode's conformal sums or None if it
    has none) for an area of width_m x length_m and the calibration anchors' grid_shape."""
    vec = np.asarray(flat).ravel()
    base = len(SUM_KEYS) * int(grid_shape[0]) * int(grid_shape[1]) + len(RELIABILITY_KEYS) * bins
    sy, sx = support_shape(width_m, length_m)
    if vec.size == base + CONFORMAL_SIZE + sy * sx:
        tail = np.asarray(vec[base:], dtype=np.float64)
        if not np.all(np.isfinite(tail)) or np.any(tail < 0):
            raise PackingError("evaluate sums: bad conformal counts")
        n = ROWS * RESIDUAL_BINS
        out = {"counts": tail[:n].reshape(ROWS, RESIDUAL_BINS)}
        for i, key in enumerate(PER_BIN_KEYS):
            out[key] = tail[n + i * ROWS : n + (i + 1) * ROWS]
        out["support"] = tail[n + len(PER_BIN_KEYS) * ROWS :].reshape(sy, sx)
        return vec[:base], out
    return vec, None


def unpack_sums(
    flat: np.ndarray, grid_shape: tuple[int, int], bins: int = RELIABILITY_BINS
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Inverse of pack_sums (as float64) for an anchor grid of `grid_shape`; PackingError if it
    does not fit."""
    vec = np.asarray(flat, dtype=np.float64).ravel()
    cells = int(grid_shape[0]) * int(grid_shape[1])
    want = len(SUM_KEYS) * cells + len(RELIABILITY_KEYS) * bins
    if vec.size != want:
        raise PackingError(f"evaluate sums: {vec.size} values, expected {want}")
    if not np.all(np.isfinite(vec)):
        raise PackingError("evaluate sums: non-finite values")
    cal = {k: vec[i * cells : (i + 1) * cells].reshape(grid_shape) for i, k in enumerate(SUM_KEYS)}
    lo = len(SUM_KEYS) * cells
    rel = {k: vec[lo + i * bins : lo + (i + 1) * bins] for i, k in enumerate(RELIABILITY_KEYS)}
    return cal, rel
