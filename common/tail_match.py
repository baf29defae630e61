"""The tail match: which fraction of its censoring level the unreported cells sit at, locally.

A report names only the K strongest cells (common/rsrp.py), so its outage is computed at each of
TAIL_FRACTIONS; the UAV's own link bits, unbiased draws of the true outage, pick the fraction
where their 250 m kernel mean agrees with the reports' outages (moment matching), and say how
far that pick can be off (its variance, which the conformal bound needs: common/conformal.py).
Numpy and scipy only.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from uavfl.common.calibration import AnchorGrid, bilinear

CENSORING_CELL_M = 50.0
CENSORING_BANDWIDTH_M = 250.0
CENSORING_PRIOR = 10.0  # pseudo-rows of no evidence: few bits move the estimate little
MAX_MATCH_VAR = 0.25  # the largest variance an outage error can have (no rows: unknown)


def tail_index(
    width_m: float,
    length_m: float,
    xy: np.ndarray,
    outage_bits: np.ndarray,
    outages: np.ndarray,
    out_xy: np.ndarray | None = None,
    with_noise: bool = True,
) -> tuple[AnchorGrid, np.ndarray, np.ndarray, np.ndarray]:
    """The local tail fraction, as a fractional index into TAIL_FRACTIONS, on an anchor grid;
    the variance of the targets' error the match causes there, and the targets' mean slope.

    Around each anchor (250 m Gaussian kernel over the UAV's own rows) the mean of (bit -
    report outage at fraction a) falls as a grows; the fraction where it crosses zero is the
    one whose outages agree with the link bits there (moment matching, linear between the
    candidates; the ends where it does not cross). `out_xy`: where the outages were reported
    when that is not at the bits' rows (the link mode's held-out reports, matched to its
    training bits): then the two kernel means are taken apart. `with_noise=False`: the fraction
    only (the noise grids are zeros), for the training targets every round.

    The bits are fading draws, so the match is off by their kernel mean's noise: the targets
    near an anchor move by delta = sum_i w_i (b_i - P_i) / sum_i w_i, whose variance
    sum_i w_i^2 P_i (1 - P_i) / (sum_i w_i)^2 is the second grid (P_i read as the targets';
    the prior pseudo-rows scale every candidate's mean alike, so they move no crossing and are
    left out). A target moves with its own slope d t / d phi, delta with the kernel mean of
    the slopes (the third grid): `tail_match` scales the variance by their ratio squared. An
    error smooth over 250 m that a map trained on these bits or targets learns, so its held-out
    residuals cannot see it (common/conformal.py takes it into account).
    """
    grid = AnchorGrid(width_m, length_m, CENSORING_CELL_M)
    ny, nx = grid.shape

    def cells_of(points: np.ndarray) -> np.ndarray:
        ix = np.clip((points[:, 0] / grid.width_m * nx).astype(np.int64), 0, nx - 1)
        iy = np.clip((points[:, 1] / grid.length_m * ny).astype(np.int64), 0, ny - 1)
        return np.asarray(iy * nx + ix)

    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    opts = pts if out_xy is None else np.asarray(out_xy, dtype=np.float64).reshape(-1, 2)
    cell = cells_of(pts)
    ocell = cell if out_xy is None else cells_of(opts)
    sigma = (
        CENSORING_BANDWIDTH_M / (grid.length_m / ny),
        CENSORING_BANDWIDTH_M / (grid.width_m / nx),
    )

    def smooth(where: np.ndarray, weights: np.ndarray | None, scale: float = 1.0) -> np.ndarray:
        # zero outside the area, as a sum over the anchors would be; truncated at 4 sigma
        binned = np.bincount(where, weights=weights, minlength=ny * nx).reshape(ny, nx)
        sd = (sigma[0] * scale, sigma[1] * scale)
        return np.asarray(gaussian_filter(binned.astype(np.float64), sd, mode="constant"))

    # the binned kernel sums of common/calibration.py residual_sums (a Gaussian filter of the
    # binned sums instead of its products: 10x faster, the same to 3e-4); W once
    w = smooth(cell, None) + CENSORING_PRIOR
    bits = np.asarray(outage_bits, dtype=np.float64)
    if out_xy is None:
        means = [smooth(cell, bits - outages[:, a]) / w for a in range(outages.shape[1])]
        wo = w
    else:
        # two means over different rows: the prior would shrink them unequally, so none here
        # (no rows on either side: no evidence, the means are 0 as with the prior)
        wo = smooth(ocell, None) + CENSORING_PRIOR
        wb_data, wo_data = w - CENSORING_PRIOR, wo - CENSORING_PRIOR
        ok = (wb_data > 1e-9) & (wo_data > 1e-9)
        with np.errstate(invalid="ignore", divide="ignore"):
            mb = np.where(ok, smooth(cell, bits) / wb_data, 0.0)
            means = [
                np.where(ok, mb - smooth(ocell, outages[:, a]) / wo_data, 0.0)
                for a in range(outages.shape[1])
            ]
    m = np.stack(means)  # (A, ny, nx), nonincreasing in a where the data say anything
    last = m.shape[0] - 1
    below = m <= 0.0
    first = np.where(below.any(axis=0), below.argmax(axis=0), last + 1)
    idx = np.clip(first, 1, last)
    hi = np.take_along_axis(m, idx[None], axis=0)[0]
    lo = np.take_along_axis(m, (idx - 1)[None], axis=0)[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(lo > hi, lo / (lo - hi), 0.0)
    phi = np.clip(
        np.where(first == 0, 0.0, np.where(first > last, float(last), idx - 1 + frac)),
        0.0,
        float(last),
    )
    if not with_noise:  # the training targets need the fraction only (every round: skip)
        zero = np.zeros_like(phi)
        return grid, phi, zero, zero
    # the match's own noise: a Gaussian kernel squared is the kernel of sigma / sqrt(2) over
    # 4 pi sigma^2 (gaussian_filter's kernels sum to 1 per axis)
    row_phi = bilinear(grid, phi, opts)
    t = np.clip(at_tail(outages, row_phi), 0.0, 1.0)
    data_w, data_wo = w - CENSORING_PRIOR, wo - CENSORING_PRIOR
    norm = 4.0 * np.pi * sigma[0] * sigma[1]
    with np.errstate(invalid="ignore", divide="ignore"):
        if out_xy is None:
            sq = smooth(cell, t * (1.0 - t), 1.0 / np.sqrt(2.0)) / norm
        else:  # the bits' rows carry no target: the local mean of the reports' P (1 - P)
            level = np.where(data_wo > 1e-9, smooth(ocell, t * (1.0 - t)) / data_wo, 0.25)
            sq = smooth(cell, None, 1.0 / np.sqrt(2.0)) / norm * level
        var = np.where(data_w > 1e-9, sq / data_w**2, MAX_MATCH_VAR)
        mean_slope = smooth(ocell, tail_slope(outages, row_phi)) / data_wo
    mean_slope = np.where(data_wo > 1e-9, mean_slope, 0.0)
    return grid, phi, np.minimum(var, MAX_MATCH_VAR), mean_slope


def tail_slope(outages: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """|d outage / d phi| of rows' outages (n, A) at their indices phi: the candidate segment's
    (the last one's at the top end)."""
    o = np.asarray(outages, dtype=np.float64)
    i0 = np.clip(np.floor(phi).astype(np.int64), 0, o.shape[1] - 2)
    rows = np.arange(o.shape[0])
    return np.abs(o[rows, i0 + 1] - o[rows, i0])


def at_tail(outages: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Rows' outages (n, A) read at fractional candidate indices phi (n,), linearly."""
    o = np.asarray(outages, dtype=np.float64)
    i0 = np.clip(np.floor(phi).astype(np.int64), 0, o.shape[1] - 1)
    i1 = np.minimum(i0 + 1, o.shape[1] - 1)
    w = phi - i0
    rows = np.arange(o.shape[0])
    return (1.0 - w) * o[rows, i0] + w * o[rows, i1]


def tail_at(
    width_m: float,
    length_m: float,
    xy: np.ndarray,
    labels: np.ndarray,
    report_outages: np.ndarray,
    at_xy: np.ndarray,
) -> np.ndarray:
    """The local tail fraction index (for `at_tail`) at points `at_xy`, matched to the rows
    (xy, labels: 1 = connected, report_outages (n, A))."""
    bits = 1.0 - np.asarray(labels, dtype=np.float64)
    grid, phi, _var, _slope = tail_index(
        width_m, length_m, xy, bits, report_outages, with_noise=False
    )
    return bilinear(grid, phi, np.asarray(at_xy, dtype=np.float64).reshape(-1, 2))


SLOPE_RATIO_MAX = 4.0  # a place's slope over its neighbours' mean, at most (a flat mean)


def tail_match(
    width_m: float,
    length_m: float,
    bits_xy: np.ndarray,
    labels: np.ndarray,
    out_xy: np.ndarray | None,
    report_outages: np.ndarray,
    at_xy: np.ndarray,
    at_outages: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(`tail_at`'s index, the variance of the target's error from the match) at `at_xy`,
    whose reports' outages are `at_outages` (n, A): the bits (bits_xy, labels: 1 = connected)
    matched to the outages reported at out_xy (None: at the bits' rows)."""
    bits = 1.0 - np.asarray(labels, dtype=np.float64)
    r = np.asarray(report_outages, dtype=np.float64)
    grid, phi, var, slope = tail_index(width_m, length_m, bits_xy, bits, r, out_xy)
    at = np.asarray(at_xy, dtype=np.float64).reshape(-1, 2)
    phi_at = bilinear(grid, phi, at)
    own = tail_slope(at_outages, phi_at)
    mean = bilinear(grid, slope, at)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(mean > 1e-12, np.minimum(own / mean, SLOPE_RATIO_MAX), 1.0)
    return phi_at, np.minimum(bilinear(grid, var, at) * ratio**2, MAX_MATCH_VAR)


def targets(
    width_m: float, length_m: float, xy: np.ndarray, labels: np.ndarray, report_outages: np.ndarray
) -> np.ndarray:
    """The rows' own soft outage targets: each report's outage with the unreported cells at the
    locally matched tail fraction, in [0, 1]."""
    phi = tail_at(width_m, length_m, xy, labels, report_outages, xy)
    return np.clip(at_tail(report_outages, phi), 0.0, 1.0)
