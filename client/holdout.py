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
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from uavfl.client.dataset import DataLog, read_committed
from uavfl.common.calibration import AnchorGrid, reliability_sums, residual_sums
from uavfl.common.channel import sample_labels
from uavfl.common.scenario import Scenario

if TYPE_CHECKING:
    from uavfl.client.trainer import Trainer
    from uavfl.common.model import ModelSpec

HOLDOUT_DIR = "holdout"
STREAM = 0xCA1  # the held-out fading stream: np.random.default_rng([seed, uav_id, STREAM])


def holdout_positions(first_index: int, n: int, every: int) -> np.ndarray:
    """Indices (0..n-1) of the new positions that are every `every`-th of the whole flight."""
    idx = np.arange(first_index, first_index + n)
    return np.flatnonzero((idx + 1) % every == 0)


class Holdout:
    """The UAV's held-out log and its own fading stream (state kept in the log's state.json)."""

    def __init__(
        self, scn: Scenario, data_dir: str | Path, identity: dict[str, Any], seed: int, uav_id: int
    ) -> None:
        self.scn = scn
        self.log = DataLog(Path(data_dir) / HOLDOUT_DIR, {**identity, "log": "holdout"})
        self.fading = np.random.default_rng([seed, uav_id, STREAM])
        if "fading" in self.log.state:
            self.fading.bit_generator.state = self.log.state["fading"]

    def record(self, xy: np.ndarray, first_index: int, every: int, server_round: int | None) -> int:
        """Second reports at the every-th positions among xy (training rows first_index...).

        Idempotent per round like the training log: a round already recorded is skipped, so a
        round sent again after a crash neither loses nor duplicates held-out rows. The rows
        committed by the end of each round are noted (`round_ends`), so an evaluate of round r
        reads exactly those, whatever the UAV measured since.
        """
        if server_round is not None and self.log.state.get("measured_round") == server_round:
            return 0
        pts = np.asarray(xy)[holdout_positions(first_index, len(xy), every)]
        labels = sample_labels(self.scn, pts, self.fading) if len(pts) else np.empty(0, np.int64)
        extra: dict[str, Any] = {"fading": self.fading.bit_generator.state}
        if server_round is not None:
            ends = dict(self.log.state.get("round_ends", {}))
            ends[str(server_round)] = len(self.log) + len(pts)
            extra.update(measured_round=server_round, round_ends=ends)
        self.log.append(pts, labels, extra)
        return len(pts)


def committed_holdout(
    data_dir: str | Path, up_to_round: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """The held-out rows committed by the end of round `up_to_round` (None: all), read only."""
    xy, labels, state = read_committed(Path(data_dir) / HOLDOUT_DIR)
    if up_to_round is None:
        return xy, labels
    ends = [n for r, n in state.get("round_ends", {}).items() if int(r) <= up_to_round]
    n = max(ends, default=0)
    return xy[:n], labels[:n]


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

    xy, labels = committed_holdout(data_dir, server_round)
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
    return {"count": len(xy), "sq_err": sq_err}, {"calibration": sums, "reliability": rel}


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
    return header, pack_sums(sums["calibration"], sums["reliability"])
