"""The modem's measurement: an RSRP report of the strongest cells, and the outage it implies.

A cellular modem measures each detectable cell's reference signal received power (RSRP): the
power of one resource element of the cell's reference signal, averaged over fast fading by its
layer-3 filter (3GPP TS 36.214 Sec. 5.1.1; TS 38.215 Sec. 5.1.1 for NR SS-RSRP). So a report
sees the large-scale gain, not the fading draw: in this simulator RSRP_j = S_j / N_sc, the
cell's mean received power S_j (common/channel.py `mean_rx_power`) spread over the N_sc
subcarriers of the carrier (600 for 10 MHz LTE), in dBm. What the modem gets wrong:

- a per-UAV offset, N(0, bias_db), drawn once per UAV: TS 36.133 Sec. 9.1.2.1 gives the
  intra-frequency *absolute* accuracy as +/-6 dB (normal conditions), read here as a 2-sigma
  limit, so bias_db = 3;
- a per-measurement error, N(0, error_db), independent per cell: the *relative* accuracy between
  cells on one carrier, +/-2 dB (TS 36.133 Sec. 9.1.2.2), read as 2 sigma, so error_db = 1;
- the report's 1 dB steps (RSRP_00 .. RSRP_97 cover -140 .. -44 dBm: a value in [v, v + 1) is
  reported as v); what is reported is read back at the step's middle, v + 0.5;
- only the `cells` strongest measured cells at or above the floor (-140 dBm, the bottom of the
  LTE reporting range) are reported; a cell below it has no value at all: censored, not zero.

From a report the UAV computes the outage its measured gains imply through the channel's own
fading model (common/outage_exact.py, exact for Rayleigh fading). That number, not one fading
draw's bit, is what the RSRP mode learns from: it has the fading averaged out exactly.

Censoring. Only K of the 18 or 54 cells are reported, so the interference of the rest is
unknown: at zero the report's outage is too low (by 0.16-0.19 on average on paper-18 at K = 8,
0.05 on uma-av-18, 0.09 on city-18), at its censoring level too high. So `report_outage` gives
it at each of TAIL_FRACTIONS (every unreported cell at that fraction of the level it is known to
be below), and the UAV's own link bits, unbiased draws of the true outage, pick the fraction
locally (`tail_index`: where the 250 m kernel mean of bit - report outage crosses zero). The
tail varies slowly; the strongest cells, which do not, stay each place's own. Measured: targets
unbiased, per-measurement MAE 0.032 against the exact truth on uma-av-18 and city-18 (an
additive correction of the zero-tail outage gave 0.04-0.05, with errors correlated with the
map's own: docs/design/rsrp.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter

from uavfl.common.calibration import AnchorGrid, bilinear
from uavfl.common.channel import mean_rx_power
from uavfl.common.errors import ConfigError
from uavfl.common.modelspec import ModelSpec
from uavfl.common.outage_exact import outage_with_tail
from uavfl.common.scenario import Scenario

NO_CELL = -1  # cell id of an empty report slot (fewer cells above the floor than slots)
# Each unreported cell's power as a fraction of its censoring level: the report's outage is
# computed at each, and the UAV's own link bits pick the fraction locally (`targets`).
TAIL_FRACTIONS = (0.0, 0.03, 0.1, 0.2, 0.35, 0.5, 0.7, 1.0)
MODEM_STREAM = 0x5125  # a UAV's modem errors: np.random.default_rng([seed, uav_id, MODEM_STREAM])
HOLDOUT_MODEM_STREAM = 0x5126  # the held-out reports' errors


@dataclass(frozen=True)
class RsrpSpec:
    """What a modem reports and how well (defaults: LTE, TS 36.133 / TS 36.214 / TS 36.331)."""

    cells: int = 8  # K: strongest cells per report (serving + up to 7 neighbours)
    error_db: float = 1.0  # per-measurement error sigma (relative accuracy +/-2 dB as 2 sigma)
    bias_db: float = 3.0  # per-UAV offset sigma (absolute accuracy +/-6 dB as 2 sigma)
    floor_dbm: float = -140.0  # lowest reportable RSRP (RSRP_00)
    subcarriers: int = 600  # N_sc: RSRP is per resource element (10 MHz LTE: 50 RB x 12)

    def __post_init__(self) -> None:
        if not 1 <= int(self.cells) <= 64:
            raise ValueError(f"rsrp cells must be in [1, 64], got {self.cells}")
        for name in ("error_db", "bias_db"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and 0.0 <= v <= 20.0):
                raise ValueError(f"rsrp {name} must be in [0, 20] dB, got {v}")
        if not (np.isfinite(self.floor_dbm) and -200.0 <= self.floor_dbm <= 0.0):
            raise ValueError(f"rsrp floor_dbm must be in [-200, 0], got {self.floor_dbm}")
        if not 1 <= int(self.subcarriers) <= 10_000:
            raise ValueError(f"rsrp subcarriers must be in [1, 10000], got {self.subcarriers}")

    @property
    def offset_db(self) -> float:
        """dBm of RSRP minus dBW of the cell's total mean power: +30 (W -> mW), - 10 log10 N_sc."""
        return 30.0 - 10.0 * float(np.log10(self.subcarriers))


@dataclass(frozen=True)
class Report:
    """K-slot RSRP reports: cell ids (n, K) int16 (NO_CELL: empty slot), values (n, K) dBm.

    Values are the reported 1 dB steps (integers); empty slots hold the floor.
    """

    cells: np.ndarray
    rsrp_dbm: np.ndarray

    def __len__(self) -> int:
        return int(self.cells.shape[0])


def true_rsrp_dbm(scn: Scenario, xy: np.ndarray, spec: RsrpSpec) -> np.ndarray:
    """The noise-free RSRP of every cell at every point, (n, n_cells) dBm."""
    with np.errstate(divide="ignore"):
        return 10.0 * np.log10(mean_rx_power(scn, xy)) + spec.offset_db


def uav_bias_db(spec: RsrpSpec, seed: int, uav_id: int) -> float:
    """The UAV's own modem offset, fixed for its life (a pure function of seed and id)."""
    return float(spec.bias_db * np.random.default_rng([seed, uav_id, 0xB1A5]).standard_normal())


def measure(
    scn: Scenario,
    xy: np.ndarray,
    spec: RsrpSpec,
    rng: np.random.Generator,
    bias_db: float,
    true: np.ndarray | None = None,
) -> Report:
    """The modem's reports at points xy (n, 2): errors drawn from rng, then 1 dB steps, floor, K.

    `true`: the points' noise-free RSRP (`true_rsrp_dbm`), when already known (several reports
    of the same places: the world is evaluated once)."""
    true = true_rsrp_dbm(scn, xy, spec) if true is None else true
    n, j = true.shape
    measured = true + bias_db + spec.error_db * rng.standard_normal((n, j))
    steps = np.floor(measured)
    k = min(spec.cells, j)
    order = np.argsort(-steps, axis=1, kind="stable")[:, :k]
    vals = np.take_along_axis(steps, order, axis=1)
    empty = ~(vals >= spec.floor_dbm)  # below the floor, or -inf (no signal at all)
    cells = np.where(empty, NO_CELL, order).astype(np.int16)
    vals = np.where(empty, spec.floor_dbm, vals).astype(np.float32)
    if k < spec.cells:  # fewer cells in the world than slots: pad
        pad = spec.cells - k
        cells = np.pad(cells, ((0, 0), (0, pad)), constant_values=NO_CELL)
        vals = np.pad(vals, ((0, 0), (0, pad)), constant_values=spec.floor_dbm)
    return Report(cells, vals)


def world_allows(scn: Scenario) -> bool:
    """Whether the RSRP mode can compute this world's outage from gains exactly."""
    return scn.fading == "rayleigh" and scn.gamma_th >= 0.5


def check_world(scn: Scenario) -> None:
    """ConfigError unless the RSRP mode can compute this world's outage from gains exactly."""
    if world_allows(scn):
        return
    if scn.fading != "rayleigh":
        raise ConfigError(
            f"scenario {scn.name}: the rsrp measurement mode computes outage from gains in "
            f"closed form for Rayleigh fading only, this world's fading is {scn.fading!r}: use "
            "--measurement link, or a scenario with [channel] fading = 'rayleigh'"
        )
    raise ConfigError(
        f"scenario {scn.name}: the rsrp mode's exact outage needs gamma_th >= 0.5 "
        f"(got {scn.gamma_th}): use --measurement link"
    )


def report_outage(scn: Scenario, report: Report, spec: RsrpSpec) -> np.ndarray:
    """The outage (n, len(TAIL_FRACTIONS)) each report implies through the scenario's fading
    model (exact), with each unreported cell at each tail fraction of its censoring level."""
    check_world(scn)
    n = len(report)
    if n == 0:
        return np.empty((0, len(TAIL_FRACTIONS)))
    cells = np.asarray(report.cells, dtype=np.int64)
    have = cells >= 0
    vals = np.asarray(report.rsrp_dbm, dtype=np.float64) + 0.5
    known = np.where(have, 10.0 ** ((vals - spec.offset_db) / 10.0), 0.0)
    weakest = np.where(have, vals, np.inf).min(axis=1)
    level_dbm = np.where(np.all(have, axis=1), weakest - 0.5, spec.floor_dbm)
    level_w = 10.0 ** ((level_dbm - spec.offset_db) / 10.0)
    missing = (scn.n_cells - have.sum(axis=1)).astype(np.float64)
    return np.column_stack(
        [
            outage_with_tail(known, a * level_w, missing, scn.noise_w, scn.gamma_th)
            for a in TAIL_FRACTIONS
        ]
    )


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
) -> tuple[AnchorGrid, np.ndarray, np.ndarray, np.ndarray]:
    """The local tail fraction, as a fractional index into TAIL_FRACTIONS, on an anchor grid;
    the variance of the targets' error the match causes there, and the targets' mean slope.

    Around each anchor (250 m Gaussian kernel over the UAV's own rows) the mean of (bit -
    report outage at fraction a) falls as a grows; the fraction where it crosses zero is the
    one whose outages agree with the link bits there (moment matching, linear between the
    candidates; the ends where it does not cross). `out_xy`: where the outages were reported
    when that is not at the bits' rows (the link mode's held-out reports, matched to its
    training bits): then the two kernel means are taken apart.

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
    grid, phi, _var, _slope = tail_index(width_m, length_m, xy, bits, report_outages)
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


def modem_of(spec: ModelSpec) -> RsrpSpec | None:
    """The RSRP report a model spec's measurement mode asks for (None: the link mode)."""
    if spec.measurement != "rsrp":
        return None
    return RsrpSpec(
        cells=spec.rsrp_cells,
        error_db=spec.rsrp_error_db,
        bias_db=spec.rsrp_bias_db,
        floor_dbm=spec.rsrp_floor_dbm,
    )


def holdout_modem_of(spec: ModelSpec) -> RsrpSpec | None:
    """The report the held-out log carries: the RSRP mode's modem, or in the link mode the
    modem the spec's `holdout_report = "rsrp"` asks for (None: held-out bits only)."""
    if spec.measurement == "rsrp" or spec.holdout_report == "rsrp":
        return RsrpSpec(
            cells=spec.rsrp_cells,
            error_db=spec.rsrp_error_db,
            bias_db=spec.rsrp_bias_db,
            floor_dbm=spec.rsrp_floor_dbm,
        )
    return None


def log_columns(
    scn: Scenario,
    xy: np.ndarray,
    modem: RsrpSpec,
    rng: np.random.Generator,
    bias_db: float,
    true: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The modem's reports at xy as a data log's columns: outages (per tail fraction), cell
    ids, RSRP steps (`true` as in `measure`)."""
    rep = measure(scn, xy, modem, rng, bias_db, true)
    return {
        "report_outage": report_outage(scn, rep, modem).astype(np.float32),
        "cells": rep.cells,
        "rsrp": rep.rsrp_dbm.astype(np.int16),
    }
