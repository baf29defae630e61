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
locally (common/tail_match.py: where the 250 m kernel mean of bit - report outage crosses zero). The
tail varies slowly; the strongest cells, which do not, stay each place's own. Measured: targets
unbiased, per-measurement MAE 0.032 against the exact truth on uma-av-18 and city-18 (an
additive correction of the zero-tail outage gave 0.04-0.05, with errors correlated with the
map's own: docs/design/rsrp.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavfl.common.channel import mean_rx_power
from uavfl.common.errors import ConfigError
from uavfl.common.modelspec import ModelSpec
from uavfl.common.outage_exact import outage_with_tail
from uavfl.common.scenario import Scenario

NO_CELL = -1  # cell id of an empty report slot (fewer cells above the floor than slots)
# Each unreported cell's power as a fraction of its censoring level: the report's outage is
# computed at each, and the UAV's own link bits pick the fraction locally (common/tail_match.py).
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
