"""The UAV ClientApp: a thin Flower front for the UAV's long-running worker process.

It runs in uavfl's warm executor (client/executor.py, loaded once per run) or in Flower's
SuperExec, which starts a fresh process for every message; so it imports only flwr and numpy
and forwards the round to the UAV worker named in the node config (`data-dir`), which keeps
the flight, the data log and a warm torch trainer. Without a worker (Flower's simulation
runtime) the same UAV logic runs in-process, one warm trainer per Ray actor.
"""

from __future__ import annotations

import os
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
from flwr.app import Array, ArrayRecord, Context, Message, MetricRecord, RecordDict
from flwr.clientapp import ClientApp

from uavfl.common.evalsums import EVALUATE_ARRAYS, EVALUATE_KEY, EVALUATE_METRICS, SUMS_KEY
from uavfl.common.packing import FLAT_KEY, LAYOUT_KEY, pack, unpack

_IMPORTED_AT = time.time()  # with the spawn time, tells where a round's seconds go

app = ClientApp()

_WARM: dict[str, Any] = {}  # simulation runtime: per-actor warm objects
UAV_CACHE = 64


def _actor_uav(context: Context) -> tuple[Any, int, Path]:
    """This message's run settings, UAV id and data folder; makes the actor's warm trainer once."""
    from uavfl.common.runconfig import RunSettings

    rs = RunSettings.from_mapping(context.run_config)
    uav_id = int(context.node_config["partition-id"])
    if "trainer" not in _WARM:
        from uavfl.client.trainer import Trainer

        _WARM["trainer"] = Trainer()
        _WARM["uavs"] = OrderedDict()
    return rs, uav_id, Path(rs.out_dir) / "uavs" / f"uav-{uav_id:02d}"


def _train_in_process(
    context: Context, cfg: dict[str, Any], weights: dict[str, np.ndarray]
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    from uavfl.client.uav import UAV
    from uavfl.common.runconfig import RoundConfig
    from uavfl.common.scenario import load_scenario

    rs, uav_id, data_dir = _actor_uav(context)
    num = int(context.node_config["num-partitions"])
    uav = _cached_uav(
        data_dir,
        lambda: UAV(
            load_scenario(rs.scenario or None), uav_id, num, data_dir, rs.seed, _WARM["trainer"]
        ),
    )
    rc = RoundConfig.from_mapping(cfg)
    server_round = cfg.get("server-round")
    res = uav.train_round(
        rc.spec,
        weights,
        rc.train,
        rc.measurements_per_round,
        None if server_round is None else int(server_round),
        rc.holdout_every,
    )
    _remember(data_dir, uav)
    header = {
        "uav_id": uav_id,
        "num_examples": res.num_examples,
        "train_loss": res.train_loss,
        "new_measurements": res.new_measurements,
    }
    return header, res.weights


def _evaluate_in_process(
    context: Context, cfg: dict[str, Any], weights: dict[str, np.ndarray]
) -> tuple[dict[str, Any], np.ndarray]:
    """The worker's `evaluate` op in this actor; reads the held-out log without opening the UAV.

    Read-only on purpose: the simulation runtime may run this UAV's next training round in
    another actor at the same time, and the rows of the evaluated round are committed already.
    """
    from uavfl.client.holdout import evaluate_request

    _rs, uav_id, data_dir = _actor_uav(context)
    header, sums = evaluate_request(_WARM["trainer"], data_dir, cfg, weights)
    return {"uav_id": uav_id, **header}, sums


def _stamp(data_dir: Path) -> tuple[int, int] | None:
    try:
        st = (data_dir / "state.json").stat()
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size


def _cached_uav(data_dir: Path, make: Any) -> Any:
    """This actor's UAV object for data_dir, if the folder has not changed since it was used.

    Actors may serve different partitions over time, and another actor may have trained this
    UAV since: the cached object is reused only while state.json is the one it wrote last (its
    mtime and size), else the UAV is reopened from its folder. So a round costs O(new
    measurements + H x batch) in steady state, not a reload of the whole log. At most
    UAV_CACHE UAVs are kept per actor (1,000 virtual UAVs do not all stay in memory).
    """
    cache: OrderedDict[str, tuple[Any, Any]] = _WARM["uavs"]
    key = str(data_dir)
    hit = cache.pop(key, None)
    uav = hit[1] if hit is not None and hit[0] == _stamp(data_dir) else make()
    return uav


def _remember(data_dir: Path, uav: Any) -> None:
    cache: OrderedDict[str, tuple[Any, Any]] = _WARM["uavs"]
    cache[str(data_dir)] = (_stamp(data_dir), uav)
    while len(cache) > UAV_CACHE:
        cache.popitem(last=False)


def _weights_of(msg: Message) -> dict[str, np.ndarray]:
    """The packed global weights of a train or evaluate message."""
    arrays = msg.content.array_records["arrays"]
    layout = msg.content["config"].get(LAYOUT_KEY)
    if layout is None or FLAT_KEY not in arrays:
        raise ValueError(
            f"{msg.metadata.message_type} message without packed weights ('{FLAT_KEY}' + "
            f"'{LAYOUT_KEY}'): the ServerApp and this UAV run different uavfl versions"
        )
    return unpack(arrays[FLAT_KEY].numpy(), str(layout))


@app.train()
def train(msg: Message, context: Context) -> Message:
    """One round of Algorithm 1 on this UAV; replies weights, num-examples = m_u, loss.

    A train message that also carries an `evaluate` ConfigRecord (the server's evaluate step of
    the round that made these weights, server/calibrate.py) is answered with this UAV's
    held-out sums of the received weights too, computed before it trains: one message instead
    of an EVALUATE plus a TRAIN, with the same weights in both.
    """
    called_at = time.time()
    weights = _weights_of(msg)
    held_out = None
    if EVALUATE_KEY in msg.content.config_records:
        held_out = _evaluate(dict(msg.content.config_records[EVALUATE_KEY]), weights, context)
    cfg = dict(msg.content["config"])
    cfg.pop(LAYOUT_KEY, None)
    data_dir = context.node_config.get("data-dir")
    if data_dir:
        from uavfl.client import wire

        header, new_weights = wire.call(str(data_dir), {"op": "train", "config": cfg}, weights)
    else:
        header, new_weights = _train_in_process(context, cfg, weights)
    metrics = MetricRecord(
        {
            "num-examples": int(header["num_examples"]),
            "train-loss": float(header["train_loss"]),
            "uav-id": int(header["uav_id"]),
            "new-measurements": int(header["new_measurements"]),
            "clientapp-pid": os.getpid(),  # tells a warm executor from a process per message
            "t-clientapp-imported": _IMPORTED_AT,
            "t-train-called": called_at,
            "t-train-done": time.time(),
        }
    )
    flat, _layout = pack({k: new_weights[k] for k in weights})  # same order as received
    out: dict[str, Any] = {"arrays": ArrayRecord({FLAT_KEY: Array(flat)}), "metrics": metrics}
    if held_out is not None:
        out[EVALUATE_ARRAYS], out[EVALUATE_METRICS] = held_out
    return Message(RecordDict(out), reply_to=msg)


@app.evaluate()
def evaluate(msg: Message, context: Context) -> Message:
    """The global model on this UAV's held-out rows: replies sums only (client/holdout.py)."""
    cfg = dict(msg.content["config"])
    cfg.pop(LAYOUT_KEY, None)
    arrays, metrics = _evaluate(cfg, _weights_of(msg), context)
    return Message(RecordDict({"arrays": arrays, "metrics": metrics}), reply_to=msg)


def _evaluate(
    cfg: dict[str, Any], weights: dict[str, np.ndarray], context: Context
) -> tuple[ArrayRecord, MetricRecord]:
    """The held-out sums of `weights` (an evaluate config) and their metrics, as replied."""
    called_at = time.time()
    data_dir = context.node_config.get("data-dir")
    if data_dir:
        from uavfl.client import wire

        header, out = wire.call(str(data_dir), {"op": "evaluate", "config": cfg}, weights)
        sums = out[SUMS_KEY]
    else:
        header, sums = _evaluate_in_process(context, cfg, weights)
    metrics = MetricRecord(
        {
            "uav-id": int(header["uav_id"]),
            "holdout-count": int(header["count"]),
            "holdout-sq-err": float(header["sq_err"]),
            "t-evaluate-called": called_at,
            "t-evaluate-done": time.time(),
        }
    )
    arrays = ArrayRecord({SUMS_KEY: Array(np.ascontiguousarray(sums, dtype=np.float32))})
    return arrays, metrics
