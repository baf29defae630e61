"""Held-out measurements: a second link report at every k-th position, never trained on.

Physically: at every k-th measurement position of its flight (k = run-config `holdout-every`)
the UAV reports its link state twice, the second time more than a coherence time after the
first, so the second report sees an independent Rayleigh fading draw of the same large-scale
channel. The first report goes into the training log exactly as without held-out data (the
training rows, their fading stream and everything trained on them are bit-identical); the
second, drawn from its own random stream (seed, UAV id, 0xCA1), goes into `holdout/`, a DataLog
of its own that no training step reads. Its labels are therefore fresh draws whose mean is the
true outage at their positions, which is what common/calibration.py needs.

The evaluate step (`evaluate_holdout`) predicts with a given global model on the held-out rows
committed up to a given round and returns only sums: the kernel sums W, R, V, Q on the anchor
grid, the reliability histogram, the squared-error sum and the count. No row leaves the UAV.

With an RSRP report (the RSRP mode, or the link mode's holdout-report = rsrp) a held-out place
also gets HOLDOUT_REPORTS modem reports (their own error stream), and the evaluate step adds the
conformal residual histogram of common/conformal.py: target minus prediction per prediction
bin, the target being the reports' mean outage at the locally matched tail fraction. In the RSRP
mode the held-out place is half-way along the leg from the previous position, not on a
training place.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from uavfl.client.dataset import DataLog, logged_cells, read_committed, read_committed_rows
from uavfl.common import conformal, conformal_support, flight_weights, rsrp, tail_match
from uavfl.common.calibration import AnchorGrid, reliability_sums, residual_sums
from uavfl.common.channel import sample_labels
from uavfl.common.errors import DataLogError
from uavfl.common.scenario import Scenario

if TYPE_CHECKING:
    from uavfl.client.trainer import Trainer
    from uavfl.common.model import ModelSpec

HOLDOUT_DIR = "holdout"
STREAM = 0xCA1  # the held-out fading stream: np.random.default_rng([seed, uav_id, STREAM])
# RSRP reports per held-out place: the modem's L3 reports (one per 200 ms measurement period)
# over the 1.6 s the UAV takes to pass it, all put at the place itself (the UAV moves 8 m in
# that time). Their mean is the target; the difference of their two halves measures its noise,
# which common/conformal.py takes out of the residuals (the fewer reports, the more it must).
HOLDOUT_REPORTS = 8


def holdout_positions(first_index: int, n: int, every: int) -> np.ndarray:
    """Indices (0..n-1) of the new positions that are every `every`-th of the whole flight."""
    idx = np.arange(first_index, first_index + n)
    return np.flatnonzero((idx + 1) % every == 0)


class Holdout:
    """The UAV's held-out log and its own fading stream (state kept in the log's state.json)."""

    def __init__(
        self,
        scn: Scenario,
        data_dir: str | Path,
        identity: dict[str, Any],
        seed: int,
        uav_id: int,
        modem: rsrp.RsrpSpec | None = None,
        between: bool = False,
    ) -> None:
        """`modem`: the report held-out rows carry beside their bit (None: bits only);
        `between`: held-out places half-way between training places (the RSRP mode)."""
        self.scn = scn
        self.modem = modem
        self.between = between
        ident = {**identity, "log": "holdout"}
        if modem is not None:
            ident["modem"] = asdict(modem)
        self.log = DataLog(
            Path(data_dir) / HOLDOUT_DIR, ident, modem.cells if modem is not None else 0
        )
        self.fading = np.random.default_rng([seed, uav_id, STREAM])
        if "fading" in self.log.state:
            self.fading.bit_generator.state = self.log.state["fading"]
        self.modem_rng = np.random.default_rng([seed, uav_id, rsrp.HOLDOUT_MODEM_STREAM])
        if "modem" in self.log.state:
            self.modem_rng.bit_generator.state = self.log.state["modem"]
        self.modem_bias_db = rsrp.uav_bias_db(modem, seed, uav_id) if modem is not None else 0.0

    def record(
        self,
        xy: np.ndarray,
        first_index: int,
        every: int,
        server_round: int | None,
    ) -> int:
        """Second reports at the every-th positions among xy (training rows first_index...).

        Idempotent per round like the training log: a round already recorded is skipped, so a
        round sent again after a crash neither loses nor duplicates held-out rows. The rows
        committed by the end of each round are noted (`round_ends`), so an evaluate of round r
        reads exactly those, whatever the UAV measured since.
        """
        if server_round is not None and self.log.state.get("measured_round") == server_round:
            return 0
        picked = holdout_positions(first_index, len(xy), every)
        pts = np.asarray(xy)[picked]
        if self.between:
            # RSRP mode: the held-out place is half-way from the previous position (the UAV
            # flies through it 2.5 s earlier), not a training place: a map is checked between
            # the places it learned, where a planner asks it
            prev = np.asarray(xy)[np.maximum(picked - 1, 0)]
            pts = np.where((picked > 0)[:, None], 0.5 * (pts + prev), pts).astype(np.float32)
        labels = sample_labels(self.scn, pts, self.fading) if len(pts) else np.empty(0, np.int64)
        report = None
        if self.modem is not None:
            # HOLDOUT_REPORTS independent reports of the place, in two halves: the mean of all
            # is the target, half the halves' difference a draw of its noise (conformal.py)
            true = rsrp.true_rsrp_dbm(self.scn, pts, self.modem)  # the world, evaluated once
            halves = []
            for _ in range(2):
                cols = [
                    rsrp.log_columns(
                        self.scn, pts, self.modem, self.modem_rng, self.modem_bias_db, true
                    )
                    for _ in range(HOLDOUT_REPORTS // 2)
                ]
                halves.append(cols)
            report = dict(halves[0][0])  # the first report's cells and steps are kept
            for key, half in (("report_outage", halves[0]), ("twin_outage", halves[1])):
                report[key] = np.mean([c["report_outage"] for c in half], axis=0).astype(np.float32)
        extra: dict[str, Any] = {"fading": self.fading.bit_generator.state}
        if self.modem is not None:
            extra["modem"] = self.modem_rng.bit_generator.state
        if server_round is not None:
            ends = dict(self.log.state.get("round_ends", {}))
            ends[str(server_round)] = len(self.log) + len(pts)
            extra.update(measured_round=server_round, round_ends=ends)
        self.log.append(pts, labels, extra, report)
        return len(pts)


def _logged_report(data_dir: str | Path) -> bool:
    """Whether the held-out log's rows carry RSRP reports (its identity names a modem)."""
    import json

    try:
        state = json.loads((Path(data_dir) / HOLDOUT_DIR / "state.json").read_text())
    except (OSError, ValueError):
        return True  # no log yet: nothing to read either way
    return logged_cells(state) > 0


def _round_end(state: dict[str, Any], up_to_round: int | None, count: int) -> int:
    if up_to_round is None:
        return count
    ends = [n for r, n in state.get("round_ends", {}).items() if int(r) <= up_to_round]
    return max(ends, default=0)


def committed_holdout(
    data_dir: str | Path, up_to_round: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """The held-out rows committed by the end of round `up_to_round` (None: all), read only."""
    xy, labels, state = read_committed(Path(data_dir) / HOLDOUT_DIR)
    n = _round_end(state, up_to_round, len(xy))
    return xy[:n], labels[:n]


class HoldoutTargets(NamedTuple):
    """The held-out rows of a UAV with what the conformal bound needs of each."""

    xy: np.ndarray  # (n, 2) positions
    labels: np.ndarray  # (n,) link bits, 1 = connected
    target: np.ndarray  # (n,) soft outage targets
    weights: np.ndarray  # (n,) uniform weights (mean 1)
    noise: np.ndarray  # (n,) draws of each target's report noise (NaN: none)
    match_var: np.ndarray  # (n,) variance of each target's error from the tail match


def committed_holdout_targets(
    scn_width: float,
    scn_length: float,
    data_dir: str | Path,
    up_to_round: int | None,
    modem: rsrp.RsrpSpec,
) -> HoldoutTargets:
    """The held-out rows up to the round, read only, with their targets. A target is the mean
    of the place's reports' outages at the local tail fraction (common/rsrp.py `tail_match`),
    matched to the UAV's training bits: against the training rows' reports in the RSRP mode,
    against the held-out reports in the link mode (whose training rows carry none). Either way
    the match's error is one the model shares (it learned those bits, or targets matched to
    them), so its variance goes with the target. A noise draw is half the difference of the
    reports' two halves at that fraction, which has the law of the mean's own error; the
    weights make the held-out places stand for uniformly random ones (common/conformal.py
    `uniform_weights`, their density)."""
    folder = Path(data_dir)
    rows, state = read_committed_rows(folder / HOLDOUT_DIR)
    if len(rows) and logged_cells(state) != modem.cells:
        raise DataLogError(f"{folder / HOLDOUT_DIR}: its rows carry no {modem.cells}-cell reports")
    rows = rows[: _round_end(state, up_to_round, len(rows))]
    xy = np.column_stack([rows["x"], rows["y"]]).astype(np.float64).reshape(-1, 2)
    labels = rows["label"].astype(np.int64)
    if not len(rows):
        empty = np.empty(0)
        return HoldoutTargets(xy, labels, empty, empty, empty, empty)
    twin = rows["twin_outage"].astype(np.float64)
    own = rows["report_outage"].astype(np.float64)
    both = np.where(np.isfinite(twin), 0.5 * (own + twin), own)
    half_diff = np.where(np.isfinite(twin), 0.5 * (own - twin), np.nan)
    train, train_state = read_committed_rows(folder)
    train_xy = np.column_stack([train["x"], train["y"]]).astype(np.float64).reshape(-1, 2)
    if logged_cells(train_state) == modem.cells:  # the RSRP mode: its training rows' reports
        out_xy, outages = None, train["report_outage"]
    else:  # the link mode: the training bits against the held-out places' reports
        out_xy, outages = xy, both
    if not len(train):  # no training rows yet: the held-out rows' own bits
        train_xy, train_labels, out_xy, outages = xy, labels, None, both
    else:
        train_labels = train["label"]
    # once for target and noise
    phi, match_var = tail_match.tail_match(
        scn_width, scn_length, train_xy, train_labels, out_xy, outages, xy, both
    )
    target = np.clip(tail_match.at_tail(both, phi), 0.0, 1.0)
    noise = tail_match.at_tail(half_diff, phi)
    weights = flight_weights.uniform_weights(scn_width, scn_length, xy, xy)
    return HoldoutTargets(xy, labels, target, weights, noise, match_var)


def evaluate_holdout(
    trainer: Trainer,
    spec: ModelSpec,
    weights: dict[str, np.ndarray],
    data_dir: str | Path,
    server_round: int | None,
    grid: AnchorGrid,
    bandwidth_m: float,
) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]]]:
    """This UAV's sums for the global model `weights` over its held-out rows (up to the round).

    Returns ({"count", "sq_err"}, {"calibration": W/R/V/Q, "reliability": histogram}).
    """
    from uavfl.common.model import predict_outage, set_weights  # torch: the trainer has it

    modem = rsrp.holdout_modem_of(spec)
    if modem is not None and spec.measurement == "link" and not _logged_report(data_dir):
        modem = None  # the UAV's world allows no RSRP outage (Rician): its rows are bits only
    held: HoldoutTargets | None = None
    if modem is None:
        xy, labels = committed_holdout(data_dir, server_round)
    else:
        held = committed_holdout_targets(spec.width_m, spec.length_m, data_dir, server_round, modem)
        xy, labels = held.xy, held.labels
    outage = 1.0 - labels.astype(np.float64)  # label 1 = connected
    if len(xy):
        model = trainer.model(spec)
        set_weights(model, weights)
        pred = predict_outage(model, xy)
    else:
        pred = np.empty(0, np.float64)
    sums = residual_sums(xy, outage, pred, grid, bandwidth_m)
    rel = reliability_sums(outage, pred)
    sq_err = float(np.sum((np.clip(pred, 0.0, 1.0) - outage) ** 2))
    out: dict[str, dict[str, np.ndarray]] = {"calibration": sums, "reliability": rel}
    if held is not None:
        if len(held.target) != len(pred):
            empty = np.empty(0)
            held = HoldoutTargets(empty.reshape(0, 2), empty, empty, empty, empty, empty)
            pred = empty
        out["conformal"] = {
            **conformal.residual_histogram(
                pred,
                held.target,
                held.weights,
                held.noise,
                held.match_var,
                conformal_support.zone_of(held.xy, spec.width_m, spec.length_m),
            ),
            "support": conformal_support.support_counts(xy, spec.width_m, spec.length_m),
        }
    return {"count": len(xy), "sq_err": sq_err}, out


def evaluate_request(
    trainer: Trainer, data_dir: str | Path, cfg: dict[str, Any], weights: dict[str, np.ndarray]
) -> tuple[dict[str, Any], np.ndarray]:
    """Serve an evaluate message's config: ({"count", "sq_err"}, packed sums) for `weights`."""
    from uavfl.common.evalsums import BANDWIDTH_KEY, GRID_KEYS, pack_sums
    from uavfl.common.model import ModelSpec

    spec = ModelSpec(**{k[5:]: v for k, v in cfg.items() if k.startswith("spec.")})
    grid = AnchorGrid(*(float(cfg[k]) for k in GRID_KEYS))
    server_round = cfg.get("server-round")
    header, sums = evaluate_holdout(
        trainer,
        spec,
        weights,
        data_dir,
        None if server_round is None else int(server_round),
        grid,
        float(cfg[BANDWIDTH_KEY]),
    )
    return header, pack_sums(sums["calibration"], sums["reliability"], sums.get("conformal"))
