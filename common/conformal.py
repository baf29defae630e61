"""A point-by-point upper bound on the outage from held-out RSRP residuals (split conformal).

In the RSRP mode every held-out measurement i carries a target t_i, the outage its modem's
report implies (common/rsrp.py): up to the modem's error it *is* the true outage P(q_i), not a
one-draw bit whose mean it is. So the residual d_i = t_i - p(q_i) of the global model p is a
draw of the model's own pointwise error at a random place of the flights, and the quantile of
those residuals bounds that error at a new random place (split conformal prediction, Vovk,
Gammerman & Shafer 2005; Lei et al., JASA 2018): with n residuals exchangeable with the new
point's, the ceil((n + 1) c)-th smallest d, m_c, gives P(P(q) <= p(q) + m_c) >= c.

The model's error is not the same everywhere (small where p is near 0 or 1, large where the
map extrapolates at the world's edge), so the residuals are split by the prediction and by
zone (a Mondrian conformal predictor, Vovk et al. 2005 ch. 4): B bins of p in each zone (bands
of distance to the world's edge, and the interior: common/conformal_support.py), a quantile
per bin, pooled with neighbouring bins only until a bin has enough residuals for the rank to
exist (ceil((n + 1) c) <= n), first within its zone, then with the zones inside it. The bound is

    U_c(q) = max(min(1, p(q) + max(0, m_c(bin(p(q))))), E_c(bin(p(q))))

with E_c(b) = the largest bound of any lower bin of the zone (at its upper edge), so U_c is
nondecreasing in p: a raster cell whose largest prediction is p_max has U_c(p_max) >= U_c
anywhere in it (the largest over the zones a cell spans), which keeps the
planner's cell test safe (planner/bound.py). Coverage holds per bin, so also over all points
and over the points whose bound is in any range (the planned band).

What the residuals do not show as they are, and how it is put right (each step measured at
R = 200 on seed 0 and judged on seed 1: docs/design/rsrp.md):

- *The targets' own noise.* t_i is the truth plus the modem's error (1 dB per cell, in
  outage for the mean of a place's 8 reports: ~0.02), independent of the model's error, so the
  residuals' law is the error's convolved with it: three times wider than the error itself on
  paper-18 at R = 200 (covered 0.98 at nominal 0.9). A place's two halves of reports give a
  draw of that noise (half their difference); per bin the sum of their squares is its
  variance, and `deconvolve` takes a Gaussian of that variance out of the bin's histogram.
- *An error the model shares.* The tail fraction is matched to the UAV's training bits, whose
  kernel mean is off by their own fading noise; a map trained on those bits, or on targets
  matched to them, learned that error, so it cancels from t_i - p(q_i) but not from the
  truth. Its variance per place is known (common/rsrp.py `tail_match`); it is put back
  (subtracted from the variance taken out: a negative net variance widens). Without it the
  bound covered 0.72 at 0.9 on paper-18.
- *What is left* (docs/design/rsrp.md): the tail model follows the truth's local ups and
  downs only in part, and the report's outage is biased where it is nonlinear in the noisy
  gains; neither shows in the residuals, and the bits are too noisy to measure it.

With these the bound is an estimate, not a finite-sample guarantee: its coverage rests on the
noise draws and the match variance being what they are said to be (both checked against known
laws in tests/common/test_conformal.py and test_rsrp.py). Old model files without the match
sums keep the plain residuals; those without zones have one.

Held-out places are where the UAVs flew, and a random-waypoint flight lingers in its area's
middle, where its map is best: each residual is weighted by 1 / (the flight's density there)
(`uniform_weights`: weighted conformal prediction under covariate shift). Only sums leave a
UAV: per row (zone, bin of p), a weighted histogram of its residuals on a fixed grid of
[-1, 1] and the weighted sums of its noise draws' squares and match variances
(`residual_histogram`), which the server adds up over UAVs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uavfl.common.conformal_support import (
    SUPPORT_MIN,
    ZONES,
    pooled_rows,
    raster_zones,
    zone_of,
)
from uavfl.common.deconvolve import deconvolve
from uavfl.common.errors import ModelFileError

KIND = "conformal"
PRED_BINS = 20
RESIDUAL_BINS = 1000  # residual steps of 0.002 over [-1, 1]: the bound rounds up by < 0.002
COUNTS_KEY = "calibration.residual_counts"
NOISE_SQ_KEY = "calibration.noise_sq"
NOISE_N_KEY = "calibration.noise_n"
MATCH_KEY = "calibration.match_var"
SUPPORT_KEY = "calibration.support"


def residual_histogram(
    pred: np.ndarray,
    target: np.ndarray,
    weights: np.ndarray | None = None,
    noise: np.ndarray | None = None,
    match_var: np.ndarray | None = None,
    zone: np.ndarray | None = None,
    bins: int = PRED_BINS,
    steps: int = RESIDUAL_BINS,
) -> dict[str, np.ndarray]:
    """One UAV's sums: counts (ZONES x bins, steps) of residuals target - pred, by zone and bin
    of pred (row zone * bins + bin), and per row the weighted sums of squared noise draws, of
    their weights and of the match variances.

    `weights` (mean 1): each residual's weight, e.g. `uniform_weights` (covariate shift).
    `noise`: per residual, a draw of its target's own noise (half the difference of the two
    reports' outages at its place, which has the law of their mean's error; NaN: none).
    `match_var`: per residual, the variance of its target's error from the tail match
    (common/rsrp.py `tail_index`), an error the model shares.
    `zone`: per residual, its place's zone (`conformal_support.zone_of`); None: all interior.
    """
    p = np.clip(np.asarray(pred, dtype=np.float64).ravel(), 0.0, 1.0)
    t = np.clip(np.asarray(target, dtype=np.float64).ravel(), 0.0, 1.0)
    if p.shape != t.shape:
        raise ValueError("pred and target must have the same length")
    w = np.ones_like(p) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    if w.shape != p.shape or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights must be finite, non-negative, one per residual")
    b = np.minimum((p * bins).astype(np.int64), bins - 1)
    if zone is not None:
        z = np.asarray(zone, dtype=np.int64).ravel()
        if z.shape != p.shape or np.any((z < 0) | (z >= ZONES)):
            raise ValueError(f"zone must be one of 0..{ZONES - 1} per residual")
        b = z * bins + b
    rows = ZONES * bins
    # step k holds residuals in (edge_k, edge_k+1]; counting a residual at its step's upper
    # edge makes every quantile read off the histogram an upper bound of the exact one
    d = t - p
    k = np.clip(np.ceil((d + 1.0) / 2.0 * steps).astype(np.int64) - 1, 0, steps - 1)
    counts = np.bincount(b * steps + k, weights=w, minlength=rows * steps)
    nz = np.full_like(p, np.nan) if noise is None else np.asarray(noise, np.float64).ravel()
    mv = np.zeros_like(p) if match_var is None else np.asarray(match_var, np.float64).ravel()
    have = np.isfinite(nz) & np.isfinite(mv)
    return {
        "counts": counts.reshape(rows, steps),
        "noise_sq": np.bincount(b[have], weights=w[have] * nz[have] ** 2, minlength=rows),
        "noise_n": np.bincount(b[have], weights=w[have], minlength=rows),
        "match_var": np.bincount(
            b[have], weights=w[have] * np.maximum(mv[have], 0), minlength=rows
        ),
    }


@dataclass(frozen=True, eq=False)
class ConformalCalibration:
    """The summed residual histograms of one global model, and the bound they give."""

    counts: np.ndarray  # (zones x PRED_BINS, RESIDUAL_BINS): row zone * bins + bin
    count: int  # held-out measurements behind it
    round: int  # the model round whose residuals these are
    noise_sq: np.ndarray | None = None  # (rows,) sums of squared report differences
    noise_n: np.ndarray | None = None  # (rows,) their weights' sums
    match_var: np.ndarray | None = None  # (rows,) sums of the shared match variances
    support: np.ndarray | None = None  # (ny, nx) held-out counts per SUPPORT_CELL_M cell
    width_m: float = 0.0  # the area the support grid covers
    length_m: float = 0.0
    zones: int = 1  # 1: a file from before the edge zone (one group of bins)
    _margins: dict[float, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)
    _errors: dict[tuple[int, ...], np.ndarray] = field(default_factory=dict, repr=False)

    kind = KIND

    def __post_init__(self) -> None:
        c = np.asarray(self.counts)
        if c.ndim != 2 or c.shape[1] < 2 or not np.all(np.isfinite(c)) or np.any(c < 0):
            raise ValueError("residual counts must be a finite non-negative (bins, steps) array")
        if self.zones not in (1, ZONES) or c.shape[0] % self.zones:
            raise ValueError(f"zones must be 1 or {ZONES} and divide the rows, got {self.zones}")

    @property
    def bins(self) -> int:
        """Prediction bins per zone."""
        return int(self.counts.shape[0]) // self.zones

    @property
    def steps(self) -> int:
        return int(self.counts.shape[1])

    def tables(self, confidence: float) -> tuple[np.ndarray, np.ndarray]:
        """Per prediction bin: the margin m_c (>= 0; 1 where no quantile exists) and the
        envelope E_c of the lower bins (cached per confidence)."""
        key = float(confidence)
        hit = self._margins.get(key)
        if hit is not None:
            return hit
        if not (0.0 < key < 1.0) or not math.isfinite(key):
            raise ValueError(f"confidence must be in (0, 1), got {confidence}")
        nb, steps = self.bins, self.steps
        edges = -1.0 + 2.0 * np.arange(1, steps + 1) / steps  # upper edge of each step
        per_row = self.counts.sum(axis=1)
        margin = np.ones(self.zones * nb)
        envelope = np.zeros(self.zones * nb)
        for z in range(self.zones):
            for b in range(nb):
                rows = pooled_rows(per_row, nb, z, b, key, self.zones)
                if rows is None:
                    continue
                n = float(per_row[list(rows)].sum())
                cum = np.cumsum(self.error_histogram(rows))
                q = float(
                    edges[min(int(np.searchsorted(cum, math.ceil((n + 1) * key))), steps - 1)]
                )
                margin[z * nb + b] = max(0.0, q)
            zm = margin[z * nb : (z + 1) * nb]
            top = np.minimum(1.0, np.arange(1, nb + 1) / nb + zm)
            envelope[z * nb : (z + 1) * nb] = np.concatenate(
                [[0.0], np.maximum.accumulate(top)[:-1]]
            )
        margin.setflags(write=False)
        envelope.setflags(write=False)
        self._margins[key] = (margin, envelope)
        return margin, envelope

    def noise_var(self, rows: tuple[int, ...]) -> float:
        """The variance to take out of these rows' residuals to leave the model's own error:
        the targets' report noise minus the match error the model shares (negative: the
        residuals are widened). 0 for a file without match sums: its residuals are used as
        they are."""
        if self.noise_sq is None or self.noise_n is None or self.match_var is None:
            return 0.0
        sl = list(rows)
        n = float(self.noise_n[sl].sum())
        if n <= 0.0:
            return 0.0
        return float(self.noise_sq[sl].sum() - self.match_var[sl].sum()) / n

    def error_histogram(self, rows: tuple[int, ...]) -> np.ndarray:
        """The weighted histogram of the model's own error (truth - prediction) in these rows
        (zone * bins + bin): their residuals with the targets' noise variance taken out
        (`deconvolve`), cached."""
        hit = self._errors.get(rows)
        if hit is None:
            hit = deconvolve(self.counts[list(rows)].sum(axis=0), self.noise_var(rows))
            hit.setflags(write=False)
            self._errors[rows] = hit
        return hit

    @property
    def noise_std(self) -> float:
        """The standard deviation of the held-out targets' own noise (from its draws: half the
        difference of the two halves of a place's reports); nan without draws. A diagnostic."""
        if self.noise_sq is None or self.noise_n is None or self.noise_n.sum() == 0:
            return float("nan")
        return math.sqrt(float(self.noise_sq.sum()) / float(self.noise_n.sum()))

    def bound_of(
        self, pred: np.ndarray, confidence: float, zone: np.ndarray | int = 0
    ) -> np.ndarray:
        """U_c at predictions `pred` (any shape) in `zone` (0: interior, up to ZONES - 1 nearest
        the world's edge; a file without zones has one): nondecreasing in pred, >= pred."""
        p = np.clip(np.asarray(pred, dtype=np.float64), 0.0, 1.0)
        margin, envelope = self.tables(confidence)
        z = np.minimum(np.asarray(zone, dtype=np.int64), self.zones - 1)
        b = z * self.bins + np.minimum((p * self.bins).astype(np.int64), self.bins - 1)
        return np.maximum(np.minimum(1.0, p + margin[b]), envelope[b])

    def known(self, xy: np.ndarray) -> np.ndarray:
        """True at points whose support cell holds >= SUPPORT_MIN held-out measurements."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if self.support is None:
            return np.ones(len(pts), dtype=bool)
        ny, nx = self.support.shape
        ix = np.clip((pts[:, 0] / self.width_m * nx).astype(np.int64), 0, nx - 1)
        iy = np.clip((pts[:, 1] / self.length_m * ny).astype(np.int64), 0, ny - 1)
        return np.asarray(self.support[iy, ix] >= SUPPORT_MIN)

    def bound(self, xy: np.ndarray, pred: np.ndarray, confidence: float) -> np.ndarray:
        """The bound at points (the same interface as common/calibration.Calibration): U_c of
        the prediction where the UAVs flew, 1 elsewhere."""
        zone = zone_of(xy, self.width_m, self.length_m)
        b = self.bound_of(np.asarray(pred, dtype=np.float64).reshape(-1), confidence, zone)
        return np.where(self.known(xy), b, 1.0)

    def bound_rasters(
        self, values: np.ndarray, upper: np.ndarray, width_m: float, length_m: float, c: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The bound of a planner's rasters (cells (iy, ix) over the area): U_c of each cell's
        values and upper (the largest over the zones a cell spans), and 1 in a cell any of
        whose corners is outside the support."""
        ny, nx = values.shape
        ex, ey = np.linspace(0.0, width_m, nx + 1), np.linspace(0.0, length_m, ny + 1)
        gx, gy = np.meshgrid(ex, ey)
        k = self.known(np.column_stack([gx.ravel(), gy.ravel()])).reshape(ny + 1, nx + 1)
        cell = k[:-1, :-1] & k[:-1, 1:] & k[1:, :-1] & k[1:, 1:]
        lo_z, hi_z = raster_zones(ny, nx, width_m, length_m)

        def of(v: np.ndarray) -> np.ndarray:
            out = self.bound_of(v, c, hi_z)
            for z in range(self.zones - 1):  # a cell spanning zones takes the largest bound
                span = (lo_z <= z) & (z < hi_z)
                if span.any():
                    out = np.where(span, np.maximum(out, self.bound_of(v, c, z)), out)
            return out

        return np.where(cell, of(values), 1.0), np.where(cell, of(upper), 1.0)

    # --- the model file carries it -------------------------------------------------------
    def to_tensors(self) -> dict[str, np.ndarray]:
        out = {COUNTS_KEY: np.ascontiguousarray(self.counts, dtype=np.float64)}
        if self.noise_sq is not None and self.noise_n is not None:
            out[NOISE_SQ_KEY] = np.ascontiguousarray(self.noise_sq, dtype=np.float64)
            out[NOISE_N_KEY] = np.ascontiguousarray(self.noise_n, dtype=np.float64)
        for key, arr in ((MATCH_KEY, self.match_var),):
            if arr is not None:
                out[key] = np.ascontiguousarray(arr, dtype=np.float64)
        if self.support is not None:
            out[SUPPORT_KEY] = np.ascontiguousarray(self.support, dtype=np.float64)
        return out

    def header(self) -> dict[str, Any]:
        return {
            "kind": KIND,
            "count": self.count,
            "round": self.round,
            "width_m": self.width_m,
            "length_m": self.length_m,
            "zones": self.zones,
        }

    @classmethod
    def from_parts(
        cls, header: dict[str, Any], tensors: dict[str, np.ndarray]
    ) -> ConformalCalibration:
        try:
            noise = NOISE_SQ_KEY in tensors

            def opt(key: str, have: bool = True) -> np.ndarray | None:
                have = have and key in tensors
                return np.asarray(tensors[key], dtype=np.float64) if have else None

            return cls(
                counts=np.asarray(tensors[COUNTS_KEY], dtype=np.float64),
                count=int(header["count"]),
                round=int(header["round"]),
                noise_sq=opt(NOISE_SQ_KEY, noise),
                noise_n=opt(NOISE_N_KEY, noise),
                match_var=opt(MATCH_KEY),
                support=(
                    np.asarray(tensors[SUPPORT_KEY], dtype=np.float64)
                    if SUPPORT_KEY in tensors
                    else None
                ),
                width_m=float(header.get("width_m", 0.0)),
                length_m=float(header.get("length_m", 0.0)),
                zones=int(header.get("zones", 1)),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise ModelFileError(
                f"bad conformal calibration ({type(err).__name__}: {err})"
            ) from None


def conformal_from_parts(
    parts: list[dict[str, np.ndarray]],
    count: int,
    model_round: int,
    width_m: float = 0.0,
    length_m: float = 0.0,
) -> ConformalCalibration:
    """The ConformalCalibration of summed per-UAV sums (a part without "support": none kept,
    so the bound is the prediction's everywhere; with it, the area's width and length)."""
    if not parts:
        z = np.zeros(ZONES * PRED_BINS)
        return ConformalCalibration(
            np.zeros((ZONES * PRED_BINS, RESIDUAL_BINS)),
            int(count),
            int(model_round),
            z,
            z.copy(),
            z.copy(),
            zones=ZONES,
        )

    def total(key: str) -> np.ndarray:
        return np.asarray(np.sum([np.asarray(p[key], dtype=np.float64) for p in parts], axis=0))

    support = total("support") if all("support" in p for p in parts) else None
    counts = total("counts")
    return ConformalCalibration(
        counts=counts,
        count=int(count),
        round=int(model_round),
        noise_sq=total("noise_sq"),
        noise_n=total("noise_n"),
        match_var=total("match_var"),
        support=support,
        width_m=float(width_m),
        length_m=float(length_m),
        zones=ZONES if counts.shape[0] == ZONES * PRED_BINS else 1,
    )
