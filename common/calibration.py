"""Calibrated upper confidence bound on the learned outage, from held-out UAV measurements.

The global model predicts an outage p(q); the true outage P(q) differs from it by a bias
b(q) = P(q) - p(q) (finite data, the model's smoothing, training not converged). A single
binary measurement says nothing about b at its point (a Bernoulli label has the same marginal
for every symmetric error), so the bias is estimated where measurements pool: around each anchor
a of a regular grid, with Gaussian kernel weights w_i = exp(-|q_i - a|^2 / 2 h^2) over held-out
measurements (labels the model never trained on, so E[y_i] = P(q_i)):

    W(a) = sum w_i            R(a) = sum w_i (y_i - p(q_i))      (y_i = 1 for an outage)
    V(a) = sum w_i^2 (y_i - p(q_i))^2                            Q(a) = sum w_i^2

    b^(a) = R / W   (kernel-smoothed bias),   se(a) = sqrt(V) / W,   n_eff(a) = W^2 / Q

and the bound at confidence c is  U(q) = min(1, p(q) + max(0, b^ + z_c se)),  z_c = Phi^-1(c),
bilinear in q between anchors. Where fewer than `min_effective` held-out measurements pool
(W and n_eff), nothing is known and the margin is 1 (the bound says "outage": avoided).

Assumptions, and why they hold here:
- the model's bias is close to constant over the kernel's bandwidth h (250 m by default): the
  MLP's error is a smooth function of position at the scale its Fourier features resolve
  (scale 1.5 over 10 km); the safety bench checks the consequence against the Monte Carlo
  truth, and the reliability diagram checks calibration of p itself;
- held-out labels are independent draws given the position (one fading draw per measurement,
  as the channel model says), so the normal approximation of b^ holds once n_eff >= ~30.

Only sums leave a UAV: each UAV computes W, R, V, Q on the anchor grid over its own held-out
measurements (`residual_sums`), the server adds them up over UAVs (sums are additive); no
measurement, position or label is sent. The same goes for the reliability histogram.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Any

import numpy as np

from uavfl.common.errors import ModelFileError

SUM_KEYS = ("weight", "residual", "variance", "weight_sq")
DEFAULT_BANDWIDTH_M = 250.0
DEFAULT_CELL_M = 50.0
MIN_EFFECTIVE = 30.0
RELIABILITY_BINS = 20
UNKNOWN_MARGIN = 1.0  # where no held-out data pools: the bound is 1
# The confidence level a path is planned at unless a request says otherwise (service, demo).
DEFAULT_CONFIDENCE = 0.95


def z_value(confidence: float) -> float:
    """One-sided standard normal quantile Phi^-1(confidence), confidence in (0.5, 1)."""
    if not (0.5 < confidence < 1.0) or not math.isfinite(confidence):
        raise ValueError(f"confidence must be in (0.5, 1), got {confidence}")
    return NormalDist().inv_cdf(confidence)


@dataclass(frozen=True)
class AnchorGrid:
    """Anchors at the centres of cells of about cell_m over [0, width] x [0, length]."""

    width_m: float
    length_m: float
    cell_m: float = DEFAULT_CELL_M

    @property
    def shape(self) -> tuple[int, int]:
        return (
            max(1, round(self.length_m / self.cell_m)),
            max(1, round(self.width_m / self.cell_m)),
        )

    @property
    def xs(self) -> np.ndarray:
        ny, nx = self.shape
        return (np.arange(nx) + 0.5) * (self.width_m / nx)

    @property
    def ys(self) -> np.ndarray:
        ny, nx = self.shape
        return (np.arange(ny) + 0.5) * (self.length_m / ny)


def _kernel(centres: np.ndarray, pts: np.ndarray, h: float) -> np.ndarray:
    """(len(centres), len(pts)) Gaussian weights exp(-d^2 / 2 h^2) along one axis."""
    d = centres[:, None] - pts[None, :]
    return np.exp(-0.5 * (d / h) ** 2)


def residual_sums(
    xy: np.ndarray,
    outage: np.ndarray,
    pred: np.ndarray,
    grid: AnchorGrid,
    bandwidth_m: float = DEFAULT_BANDWIDTH_M,
) -> dict[str, np.ndarray]:
    """One UAV's kernel sums W, R, V, Q on the anchor grid over its held-out measurements.

    xy (n, 2) positions, outage (n,) 1 where the link was down, pred (n,) the model's outage.
    Measurements are first binned to the anchor cells (a position moves by at most half a cell,
    cell_m / bandwidth = 0.2 by default), then smoothed separably: cost O(n + cells x side).
    """
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    y = np.asarray(outage, dtype=np.float64).reshape(-1)
    p = np.clip(np.asarray(pred, dtype=np.float64).reshape(-1), 0.0, 1.0)
    if not (len(pts) == len(y) == len(p)):
        raise ValueError("xy, outage and pred must have the same length")
    ny, nx = grid.shape
    ix = np.clip((pts[:, 0] / grid.width_m * nx).astype(np.int64), 0, nx - 1)
    iy = np.clip((pts[:, 1] / grid.length_m * ny).astype(np.int64), 0, ny - 1)
    cell = iy * nx + ix
    binned = {
        "n": np.bincount(cell, minlength=ny * nx),
        "r": np.bincount(cell, weights=y - p, minlength=ny * nx),
        # E[(y - p)^2] = P(1 - P) + (P - p)^2 >= Var(y): honest even where p is biased, where
        # p(1 - p) would understate the spread (and the bound's width) exactly there.
        "v": np.bincount(cell, weights=(y - p) ** 2, minlength=ny * nx),
    }
    kx, ky = _kernel(grid.xs, grid.xs, bandwidth_m), _kernel(grid.ys, grid.ys, bandwidth_m)

    def smooth(a: np.ndarray, squared: bool) -> np.ndarray:
        gx, gy = (kx**2, ky**2) if squared else (kx, ky)
        return np.asarray(gy @ a.reshape(ny, nx).astype(np.float64) @ gx.T)

    return {
        "weight": smooth(binned["n"], False),
        "residual": smooth(binned["r"], False),
        "variance": smooth(binned["v"], True),
        "weight_sq": smooth(binned["n"], True),
    }


def add_sums(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Sum per-UAV kernel sums (or reliability histograms) key by key; shapes must agree."""
    if not parts:
        raise ValueError("no sums to add")
    keys = set(parts[0])
    out = {k: np.zeros_like(np.asarray(parts[0][k], dtype=np.float64)) for k in keys}
    for part in parts:
        if set(part) != keys:
            raise ValueError(f"sums with different keys: {sorted(part)} vs {sorted(keys)}")
        for k in keys:
            a = np.asarray(part[k], dtype=np.float64)
            if a.shape != out[k].shape:
                raise ValueError(f"sums '{k}' of shape {a.shape}, expected {out[k].shape}")
            out[k] += a
    return out


def reliability_sums(outage: np.ndarray, pred: np.ndarray, bins: int = RELIABILITY_BINS) -> dict:
    """Histogram of predictions in `bins` equal bins of [0, 1]: count, sum of p, sum of y."""
    y = np.asarray(outage, dtype=np.float64).reshape(-1)
    p = np.clip(np.asarray(pred, dtype=np.float64).reshape(-1), 0.0, 1.0)
    b = np.minimum((p * bins).astype(np.int64), bins - 1)
    return {
        "count": np.bincount(b, minlength=bins).astype(np.float64),
        "pred_sum": np.bincount(b, weights=p, minlength=bins),
        "outage_sum": np.bincount(b, weights=y, minlength=bins),
    }


@dataclass(frozen=True, eq=False)
class Calibration:
    """The aggregated kernel sums of one global model, and the bound they give."""

    grid: AnchorGrid
    bandwidth_m: float
    sums: dict[str, np.ndarray]  # SUM_KEYS -> (ny, nx)
    count: int  # held-out measurements behind the sums (all UAVs)
    round: int  # the model round whose predictions the residuals are of
    min_effective: float = MIN_EFFECTIVE
    _margins: dict[float, np.ndarray] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if set(self.sums) != set(SUM_KEYS):
            raise ValueError(f"calibration sums must be {SUM_KEYS}, got {sorted(self.sums)}")
        for k, a in self.sums.items():
            if a.shape != self.grid.shape or not np.all(np.isfinite(a)):
                raise ValueError(f"calibration sums '{k}': shape {a.shape} / non-finite values")

    @property
    def bias(self) -> np.ndarray:
        """Kernel-smoothed bias b^ = R / W per anchor (nan where W = 0)."""
        w = self.sums["weight"]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(w > 0, self.sums["residual"] / w, np.nan)

    @property
    def std_error(self) -> np.ndarray:
        w = self.sums["weight"]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(w > 0, np.sqrt(self.sums["variance"]) / w, np.inf)

    @property
    def effective_count(self) -> np.ndarray:
        q = self.sums["weight_sq"]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(q > 0, self.sums["weight"] ** 2 / q, 0.0)

    def anchor_margin(self, confidence: float) -> np.ndarray:
        """max(0, b^ + z se) per anchor, UNKNOWN_MARGIN where n_eff < min_effective (cached)."""
        key = float(confidence)
        hit = self._margins.get(key)
        if hit is not None:
            return hit
        z = z_value(confidence)
        # W (full-weight samples near the anchor), not only n_eff (which a far tail of tiny
        # weights also makes large): the estimate must rest on measurements within ~h.
        known = (self.sums["weight"] >= self.min_effective) & (
            self.effective_count >= self.min_effective
        )
        with np.errstate(invalid="ignore"):
            m = np.where(known, np.maximum(0.0, self.bias + z * self.std_error), UNKNOWN_MARGIN)
        m = np.minimum(np.nan_to_num(m, nan=UNKNOWN_MARGIN), UNKNOWN_MARGIN)
        m.setflags(write=False)
        self._margins[key] = m
        return m

    def margin(self, xy: np.ndarray, confidence: float) -> np.ndarray:
        """Margin at points (n, 2): bilinear between anchors, constant beyond the outer ones."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        m = self.anchor_margin(confidence)
        (i0, i1, ty), (j0, j1, tx) = _lerp(self.grid.ys, pts[:, 1]), _lerp(self.grid.xs, pts[:, 0])
        top = m[i0, j0] * (1 - tx) + m[i0, j1] * tx
        bot = m[i1, j0] * (1 - tx) + m[i1, j1] * tx
        return np.asarray(top * (1 - ty) + bot * ty)

    def margin_grid(self, xs: np.ndarray, ys: np.ndarray, confidence: float) -> np.ndarray:
        """Margin on the grid xs x ys, shape (len(ys), len(xs)): the same numbers as margin()."""
        m = self.anchor_margin(confidence)
        i0, i1, ty = _lerp(self.grid.ys, np.asarray(ys, dtype=np.float64))
        j0, j1, tx = _lerp(self.grid.xs, np.asarray(xs, dtype=np.float64))
        rows = m[i0] * (1 - ty)[:, None] + m[i1] * ty[:, None]
        return np.asarray(rows[:, j0] * (1 - tx)[None, :] + rows[:, j1] * tx[None, :])

    def bound(self, xy: np.ndarray, pred: np.ndarray, confidence: float) -> np.ndarray:
        """Upper confidence bound min(1, pred + margin) at points."""
        p = np.asarray(pred, dtype=np.float64).reshape(-1)
        return np.minimum(1.0, p + self.margin(xy, confidence))

    # --- the model file carries it: tensors + a JSON-able header ------------------------------
    def to_tensors(self) -> dict[str, np.ndarray]:
        return {
            f"calibration.{k}": np.ascontiguousarray(v, dtype=np.float64)
            for k, v in self.sums.items()
        }

    def header(self) -> dict[str, Any]:
        return {
            "width_m": self.grid.width_m,
            "length_m": self.grid.length_m,
            "cell_m": self.grid.cell_m,
            "bandwidth_m": self.bandwidth_m,
            "count": self.count,
            "round": self.round,
            "min_effective": self.min_effective,
        }

    @classmethod
    def from_parts(cls, header: dict[str, Any], tensors: dict[str, np.ndarray]) -> Calibration:
        """Inverse of header() + to_tensors(); ModelFileError when anything is off."""
        try:
            grid = AnchorGrid(
                float(header["width_m"]), float(header["length_m"]), float(header["cell_m"])
            )
            sums = {k: np.asarray(tensors[f"calibration.{k}"], dtype=np.float64) for k in SUM_KEYS}
            return cls(
                grid=grid,
                bandwidth_m=float(header["bandwidth_m"]),
                sums=sums,
                count=int(header["count"]),
                round=int(header["round"]),
                min_effective=float(header["min_effective"]),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise ModelFileError(f"bad calibration block ({type(err).__name__}: {err})") from None


def _lerp(centres: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices of the two bracketing centres and the weight of the upper one (clamped)."""
    n = len(centres)
    if n == 1:
        z = np.zeros(len(v), dtype=np.int64)
        return z, z, np.zeros(len(v))
    step = centres[1] - centres[0]
    f = np.clip((v - centres[0]) / step, 0.0, n - 1.0)
    i0 = np.minimum(f.astype(np.int64), n - 2)
    return i0, i0 + 1, f - i0


def bilinear(grid: AnchorGrid, values: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Values on the anchors of `grid` (ny, nx) at points (n, 2): bilinear, clamped at the edge."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    (i0, i1, ty), (j0, j1, tx) = _lerp(grid.ys, pts[:, 1]), _lerp(grid.xs, pts[:, 0])
    top = values[i0, j0] * (1 - tx) + values[i0, j1] * tx
    bot = values[i1, j0] * (1 - tx) + values[i1, j1] * tx
    return np.asarray(top * (1 - ty) + bot * ty)


def calibration_from_sums(
    sums: dict[str, np.ndarray],
    grid: AnchorGrid,
    bandwidth_m: float,
    count: int,
    model_round: int,
) -> Calibration:
    """The Calibration of the summed per-UAV kernel sums."""
    return Calibration(
        grid=grid,
        bandwidth_m=bandwidth_m,
        sums={k: np.asarray(sums[k], dtype=np.float64) for k in SUM_KEYS},
        count=int(count),
        round=int(model_round),
    )
