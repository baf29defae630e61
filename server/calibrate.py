"""The evaluate step, GBS side: ask every UAV for its held-out sums, add them into a Calibration.

After a round's aggregation every connected UAV is asked for its held-out sums of the new
global weights: in the next round's TRAIN message, which carries those weights anyway (one
message less per UAV and round), or in an EVALUATE message to a UAV the next round does not
sample, and to every UAV after the last round. It replies the kernel sums W, R, V, Q of its
held-out residuals on the anchor grid, its reliability histogram, its squared-error sum and
its held-out count (client/holdout.py). Sums are additive, so the server's Calibration is the
one of all UAVs' held-out rows together (common/calibration.py). A UAV that does not answer, or
answers with an error, is left out of that round's sums and the count says so.
"""

from __future__ import annotations

import logging
from typing import Any, cast

import numpy as np
from flwr.app import Array, ArrayRecord, ConfigRecord, Message, MessageType, RecordDict

from uavfl.common.calibration import (
    RELIABILITY_BINS,
    SUM_KEYS,
    AnchorGrid,
    Calibration,
    add_sums,
    calibration_from_sums,
)
from uavfl.common.conformal import ConformalCalibration, conformal_from_parts
from uavfl.common.errors import PackingError
from uavfl.common.evalsums import (
    BANDWIDTH_KEY,
    EVALUATE_ARRAYS,
    EVALUATE_METRICS,
    GRID_KEYS,
    RELIABILITY_KEYS,
    SUMS_KEY,
    split_conformal,
    unpack_sums,
)
from uavfl.common.model import ModelSpec
from uavfl.common.packing import FLAT_KEY, LAYOUT_KEY
from uavfl.server.reliability import reliability_summary

log = logging.getLogger("uavfl.server")


def evaluate_config(
    spec: ModelSpec, server_round: int, grid: AnchorGrid, bandwidth_m: float
) -> dict[str, Any]:
    """What a UAV needs to sum its held-out residuals of round `server_round`'s weights."""
    cfg: dict[str, Any] = {f"spec.{k}": v for k, v in spec.to_dict().items()}
    cfg.update(
        {
            "server-round": server_round,
            GRID_KEYS[0]: float(grid.width_m),
            GRID_KEYS[1]: float(grid.length_m),
            GRID_KEYS[2]: float(grid.cell_m),
            BANDWIDTH_KEY: float(bandwidth_m),
        }
    )
    return cfg


def evaluate_messages(
    nodes: list[int], flat: np.ndarray, layout: str, cfg: dict[str, Any]
) -> list[Message]:
    """One EVALUATE message per node with the round's global weights and `evaluate_config`."""
    content = RecordDict(
        {
            "arrays": ArrayRecord({FLAT_KEY: Array(np.ascontiguousarray(flat))}),
            "config": ConfigRecord({**cfg, LAYOUT_KEY: layout}),
        }
    )
    return [
        Message(
            content=content,
            dst_node_id=n,
            message_type=MessageType.EVALUATE,
            group_id=str(cfg["server-round"]),
        )
        for n in nodes
    ]


def held_out_records(m: Message) -> tuple[Any, Any]:
    """(metrics, arrays) of a reply's held-out sums: an EVALUATE reply's own records, or a
    TRAIN reply's EVALUATE_METRICS / EVALUATE_ARRAYS (the evaluate step sent with the train
    message); KeyError if the reply carries none."""
    content = m.content
    if EVALUATE_METRICS in content.metric_records:
        return content.metric_records[EVALUATE_METRICS], content.array_records[EVALUATE_ARRAYS]
    if m.metadata.message_type == MessageType.TRAIN:
        raise KeyError("a train reply without held-out sums")
    return content.metric_records["metrics"], content.array_records["arrays"]


def combine(
    replies: list[Message], grid: AnchorGrid, bandwidth_m: float, model_round: int
) -> tuple[Calibration | ConformalCalibration, dict[str, Any], dict[str, Any]]:
    """(the round's calibration, metrics-row fields, reliability summary) from the replies.

    Replies of UAVs whose held-out log reports RSRP carry conformal residual counts
    (common/conformal.py) after the kernel sums: then the calibration is the conformal one. A
    round where only some UAVs sent them (mixed versions, or held-out logs of another report)
    uses theirs, with a warning; the count is theirs too.
    """
    cal_parts: list[dict[str, np.ndarray]] = []
    conf_parts: list[dict[str, np.ndarray]] = []
    conf_count = 0
    rel_parts: list[dict[str, np.ndarray]] = []
    count, sq_err, uav_s, uavs = 0, 0.0, [], []
    for m in replies:
        if m.has_error():
            log.warning("round %d: a UAV's evaluate failed: %s", model_round, m.error.reason)
            continue
        try:
            metrics, arrays = held_out_records(m)
            base, conf = split_conformal(
                arrays[SUMS_KEY].numpy(), grid.width_m, grid.length_m, grid.shape
            )
            cal, rel = unpack_sums(base, grid.shape)
            n, sq = int(_num(metrics["holdout-count"])), _num(metrics["holdout-sq-err"])
        except (PackingError, KeyError, TypeError, ValueError) as err:
            log.warning("round %d: an evaluate reply is unusable: %s", model_round, err)
            continue
        cal_parts.append(cal)
        rel_parts.append(rel)
        if conf is not None:
            conf_parts.append(conf)
            conf_count += n
        count += n
        sq_err += sq
        uavs.append(int(_num(metrics["uav-id"])))
        uav_s.append(
            round(
                _num(metrics["t-evaluate-done"]) - _num(metrics["t-evaluate-called"]),
                4,
            )
        )
    if cal_parts:
        sums, hist = add_sums(cal_parts), add_sums(rel_parts)
    else:  # nobody answered: no evidence anywhere, so the bound is 1 everywhere
        sums = {k: np.zeros(grid.shape) for k in SUM_KEYS}
        hist = {k: np.zeros(RELIABILITY_BINS) for k in RELIABILITY_KEYS}
    calibration: Calibration | ConformalCalibration
    if conf_parts and len(conf_parts) != len(cal_parts):
        log.warning(
            "round %d: %d of %d UAVs sent RSRP residuals; the bound uses theirs only",
            model_round,
            len(conf_parts),
            len(cal_parts),
        )
    if conf_parts:
        calibration = conformal_from_parts(
            conf_parts, conf_count, model_round, grid.width_m, grid.length_m
        )
    else:
        calibration = calibration_from_sums(sums, grid, bandwidth_m, count, model_round)
    summary = reliability_summary(hist, count, sq_err, model_round)
    fields = {
        "holdout_count": count,
        "holdout_brier": summary["brier"],
        "holdout_ece": summary["ece"],
        "holdout_uavs": sorted(uavs),
        "evaluate_uavs_answered": len(cal_parts),
        "evaluate_uav_s": uav_s,
    }
    return calibration, fields, summary


def _num(value: Any) -> float:
    """A MetricRecord value (int or float) as a float."""
    return float(cast(float, value))
