"""The GBS side as a Flower ServerApp: FedAvg (m_u / M) or FedAdam/FedYogi, a model file a round.

The round loop pushes and pulls messages itself (server/exchange.py, polled every 50-500 ms)
instead of Strategy.start(), whose Grid.send_and_receive sleeps a fixed 3 s between pulls;
aggregation is Flower's own FedAvg.aggregate_train (weighted by the
"num-examples" metric; FedAdam / FedYogi step from that mean, see `make_strategy`). Weights
travel as one flat vector (common/packing.py). After each aggregation an evaluate step on the
UAVs' held-out measurements gives the round's model its calibrated bound (server/calibrate.py).
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from flwr.app import ArrayRecord, ConfigRecord, Context, Message, MessageType
from flwr.serverapp import Grid, ServerApp
from flwr.serverapp.strategy import FedAdam, FedAvg, FedYogi

from uavfl.common.calibration import AnchorGrid, Calibration
from uavfl.common.errors import ModelFileError, RoundFailed
from uavfl.common.evalsums import EVALUATE_ARRAYS, EVALUATE_KEY, EVALUATE_METRICS
from uavfl.common.model import build_model, get_weights
from uavfl.common.modelfile import ModelMeta
from uavfl.common.packing import FLAT_KEY, LAYOUT_KEY, pack, unpack
from uavfl.common.processes import die_with_parent
from uavfl.common.runconfig import RoundConfig, RunSettings
from uavfl.common.scenario import Scenario, load_scenario
from uavfl.server.calibrate import combine, evaluate_config, evaluate_messages
from uavfl.server.evaluate import Evaluator
from uavfl.server.exchange import Batch, NodeSnapshot, exchange, typed, wait_for_nodes
from uavfl.server.flower_pull import bound_reply_pulls, reply_pull_limit_s
from uavfl.server.output import OutputFolder
from uavfl.server.reliability import write_reliability

log = logging.getLogger("uavfl.server")

app = ServerApp()


def make_strategy(rs: RunSettings) -> FedAvg:
    """Flower's FedAvg, or its FedAdam / FedYogi (run-config `strategy`, `server-lr`).

    Each samples the round's UAVs (fraction-train of the connected nodes, at least min-uavs)
    and takes the mean of their updates weighted by m_u over the sampled UAVs; FedAdam and
    FedYogi then step from the round's global model along that mean's difference with Adam /
    Yogi moments (Reddi et al. 2021, Flower's defaults for beta_1, beta_2 and tau). Their
    moments live in this process: a resumed run starts them afresh.
    """
    frac, least = rs.fraction_train, rs.min_uavs
    adaptive = {"fedadam": FedAdam, "fedyogi": FedYogi}.get(rs.strategy)
    if adaptive is not None:
        return adaptive(
            fraction_train=frac,
            min_train_nodes=least,
            min_available_nodes=least,
            eta=rs.server_lr,
            eta_l=rs.learning_rate,
        )
    return FedAvg(fraction_train=frac, min_train_nodes=least, min_available_nodes=least)


@dataclass
class _Aggregated:
    """A round aggregated; its model file and metrics row wait for its held-out sums."""

    round: int
    weights: dict[str, np.ndarray]
    row: dict[str, Any]
    evaluate_cfg: dict[str, Any] | None = None  # the evaluate step to ask for (held-out data)
    targets: list[int] = field(default_factory=list)  # the nodes to ask ([]: all connected)


@app.main()
def main(grid: Grid, context: Context) -> None:
    """Algorithm 1, GBS side, for num-server-rounds rounds (continuing a resumed run).

    With held-out data (holdout-every > 0), every UAV is asked for its held-out sums of the
    aggregated weights of each round that calibrate-every picks (every k-th and the last;
    server/calibrate.py): inside round r + 1's train messages, which carry those weights
    anyway, and in EVALUATE messages to the UAVs round r + 1 does not sample and after the last
    round. Round r's model file, written once, carries the Calibration of exactly those
    weights; it and round r's metrics row are written once round r + 1's replies are in (even
    if round r + 1 then fails). Round r's weights and row are checkpointed before round r + 1's
    messages go out (OutputFolder.save_pending), so a run resumed in between evaluates round r
    instead of training it again. A round not picked is written at once, without calibration.
    """
    rs = RunSettings.from_mapping(context.run_config)
    bound_reply_pulls(reply_pull_limit_s(rs.round_timeout))  # a UAV killed mid-upload
    if Path(sys.argv[0]).name == "flwr-serverapp":
        # Its own process, started by the SuperExec: stop with it. Without this it outlived a
        # SIGKILLed launcher by ~5 s, retrying calls to the SuperLink that went down with it.
        die_with_parent()
    scn = load_scenario(rs.scenario or None)
    out = OutputFolder(rs.out_dir)
    first = RoundConfig.build(rs, scn.width_m, scn.length_m, 1)
    # An output folder that already holds rounds is continued: the last completed round's
    # model, and the round number (which fixes the learning-rate schedule's position).
    done, resumed = out.resume_point(rs.to_run_config())
    if resumed is None:
        out.write_run_info(
            {
                "run_config": rs.to_run_config(),
                "scenario": scn.to_dict(),
                "scenario_sha256": scn.sha256,
            }
        )
        weights = get_weights(build_model(first.spec, init_seed=rs.seed))
    else:
        weights = resumed
        log.info("resuming after round %d of %d", done, rs.num_server_rounds)
        if done >= rs.num_server_rounds:
            return  # nothing left to do: the folder holds the whole run
    evaluator = Evaluator(scn, rs.eval_grid, rs.eval_draws)
    anchors = AnchorGrid(scn.width_m, scn.length_m, rs.calibration_cell)
    strategy = make_strategy(rs)
    known: dict[int, int] = {}  # node id -> uav id, learnt from replies
    suspects: set[int] = set()  # nodes that did not answer the last round
    t_start = time.monotonic()

    def finish(agg: _Aggregated, asked: int = 0, *batches: Batch) -> None:
        """Write the round's model file (with the calibration from the held-out sums in the
        replies of `batches`, `asked` UAVs asked) and its metrics row."""
        row = agg.row
        calibration = None
        if agg.evaluate_cfg is not None:
            t0 = time.monotonic()
            replies = [m for b in batches for m in b.replies]
            calibration, fields, summary = combine(
                replies, anchors, rs.calibration_bandwidth, agg.round
            )
            write_reliability(out.root, summary)
            row.update(fields)
            row["evaluate_uavs_asked"] = asked
            if batches:
                pushed = min(b.pushed_at for b in batches)
                row["holdout_evaluate_s"] = max(b.done_at for b in batches) - pushed
                row["holdout_arrivals_s"] = sorted(
                    round(b.pushed_at - pushed + a, 3) for b in batches for a in b.arrivals
                )
            row["calibrate_s"] = time.monotonic() - t0
        meta = _meta(agg, scn, first, calibration)
        keep = agg.round % rs.save_every == 0 or agg.round == rs.num_server_rounds
        meta = out.save_round(agg.weights, meta, keep_round_file=keep)
        row["model_version"] = meta.version
        row["elapsed_s"] = time.monotonic() - t_start
        out.append_metrics(row)
        out.clear_pending()  # only round agg.round's can be there: the next is saved later
        log.info(
            "round %d/%d loss %.4f mae %.4f (%d UAVs, %.2f s)",
            agg.round,
            rs.num_server_rounds,
            row["train_loss"],
            row["mae"],
            row["uavs_answered"],
            row["round_s"],
        )

    pending: _Aggregated | None = None  # the last round, waiting for its held-out sums
    if resumed is not None and rs.holdout_every > 0:
        # a round aggregated before the crash whose held-out sums never came: ask for them now
        checkpoint = out.pending_round(done)
        if checkpoint is not None:
            weights, saved_row = checkpoint
            done += 1
            cfg_done = _evaluate_cfg(rs, first, done, anchors)
            pending = _Aggregated(done, weights, saved_row, cfg_done)
            log.info("round %d was aggregated before the crash: evaluating it now", done)
    nodes = wait_for_nodes(grid, rs.num_uavs, rs.min_uavs, rs.node_wait_timeout)
    # A node counts as connected before its app has loaded (the simulation engine starts its Ray
    # actors, a cold executor imports torch, once the first message is there): the run's first
    # exchange also waits for that, so it gets node-wait-timeout on top of the round's.
    startup_s = rs.node_wait_timeout
    for server_round in range(done + 1, rs.num_server_rounds + 1):
        t_round = time.monotonic()
        nodes = sorted(grid.get_node_ids()) or nodes
        if len(nodes) < rs.min_uavs:  # Flower's sampling would wait for them forever
            nodes = wait_for_nodes(grid, rs.min_uavs, rs.min_uavs, rs.node_wait_timeout)
        rc = RoundConfig.build(rs, scn.width_m, scn.length_m, server_round)
        flat, layout = pack(weights)  # one Array: fewer Flower objects per message
        cfg: dict[str, Any] = {**rc.to_mapping(), LAYOUT_KEY: layout}
        sampled = list(
            strategy.configure_train(
                server_round,
                ArrayRecord({FLAT_KEY: _array(flat)}),
                ConfigRecord(cfg),  # configure_train adds "server-round"
                cast(Grid, NodeSnapshot(grid, nodes)),  # one node list for the whole call
            )
        )
        t_send = time.monotonic()
        t_push_unix = time.time()
        # The previous round's evaluate step rides on this round's train messages (same
        # weights); the UAVs this round does not sample get it as EVALUATE messages, pushed
        # first (each node pulls its messages in push order).
        ride = (
            {EVALUATE_KEY: ConfigRecord(pending.evaluate_cfg)}
            if pending and pending.evaluate_cfg
            else {}
        )
        limit_s, startup_s = rs.round_timeout + startup_s, 0.0
        train = Batch(typed(sampled, MessageType.TRAIN, server_round, ride), limit_s)
        batches = [train]
        if pending is not None and pending.evaluate_cfg is not None:
            chosen = {m.metadata.dst_node_id for m in sampled}
            others = [n for n in (pending.targets or nodes) if n not in chosen]
            if others:
                msgs = evaluate_messages(others, flat, layout, pending.evaluate_cfg)
                batches.insert(0, Batch(msgs, limit_s))
        exchange(grid, batches, suspects)
        if pending is not None:  # written even if this round fails below
            finish(pending, sum(len(b.messages) for b in batches), *batches)
            pending = None
        for m in train.replies:  # Flower's aggregation wants one ArrayRecord, one MetricRecord
            if not m.has_content():  # an error reply
                continue
            for key in (EVALUATE_ARRAYS, EVALUATE_METRICS):
                if key in m.content:
                    del m.content[key]
        replies, arrivals = train.replies, train.arrivals
        t_replies = time.monotonic()
        valid = [m for m in replies if not m.has_error()]
        asked = {m.metadata.dst_node_id for m in sampled}
        suspects = (suspects - asked) | (asked - {m.metadata.src_node_id for m in valid})
        answered = {m.metadata.src_node_id: _metric(m, "uav-id") for m in valid}
        known.update(answered)
        # lost: UAVs seen before that were asked and did not answer, or whose node is gone
        # (not those left out by the sampling, nor one back under a new node id)
        back = set(answered.values())
        lost = sorted(
            {
                u
                for n, u in known.items()
                if n not in answered and u not in back and (n in asked or n not in nodes)
            }
        )
        if len(valid) < rs.min_uavs:
            failed = [str(m.error.reason) for m in replies if m.has_error()][:1]
            raise RoundFailed(
                f"round {server_round}: {len(valid)} UAV(s) answered, min-uavs is {rs.min_uavs}"
                f" (lost: {lost}); the model of round {server_round - 1} is kept"
                + (f"; a UAV replied: {failed[0][:300]}" if failed else "")
            )
        arrays, metrics = strategy.aggregate_train(server_round, valid)
        assert arrays is not None and metrics is not None
        new_weights = {k: v.copy() for k, v in unpack(arrays[FLAT_KEY].numpy(), layout).items()}
        for k, v in new_weights.items():  # before any UAV evaluates or trains on them
            if not np.all(np.isfinite(v)):
                raise ModelFileError(
                    f"round {server_round}: the aggregated weights {k} are not finite; "
                    f"the model of round {server_round - 1} is kept"
                )
        t_agg = time.monotonic()
        errors = evaluator.errors(first.spec, new_weights)
        t_eval = time.monotonic()
        examples = {answered[m.metadata.src_node_id]: _metric(m, "num-examples") for m in valid}
        row: dict[str, Any] = {
            "round": server_round,
            # the m_u-weighted mean loss, as FedAvg aggregates it
            "train_loss": float(cast(float, metrics["train-loss"])),
            **errors,
            "num_examples": sum(examples.values()),
            "uav_examples": {str(k): v for k, v in sorted(examples.items())},
            "uavs_sampled": len(sampled),
            "uavs_connected": len(nodes),
            "uavs_answered": len(valid),
            "lost_uavs": lost,
            "learning_rate": rc.train.learning_rate,
            "round_s": time.monotonic() - t_round,
            "prepare_s": t_send - t_round,
            "clients_s": t_replies - t_send,
            "aggregate_s": t_agg - t_replies,
            "evaluate_s": t_eval - t_agg,
            "reply_arrivals_s": [round(a, 3) for a in arrivals],
            "clientapp_timeline_s": [
                [
                    round(_metric(m, k, float) - t_push_unix, 3)
                    for k in ("t-clientapp-imported", "t-train-called", "t-train-done")
                ]
                for m in valid
            ],
            "clientapp_pids": [_metric(m, "clientapp-pid") for m in valid],
            "pushed_at": t_push_unix,
        }
        agg = _Aggregated(server_round, new_weights, row)
        if rs.calibrates(server_round):
            agg.evaluate_cfg = _evaluate_cfg(rs, first, server_round, anchors)
            agg.targets = sorted(grid.get_node_ids()) or nodes
            out.save_pending(agg.weights, _meta(agg, scn, first), row)
            pending = agg
        else:
            finish(agg)
        weights = new_weights
    if pending is not None:  # the last round's evaluate step: every connected UAV
        flat, layout = pack(pending.weights)
        assert pending.evaluate_cfg is not None
        targets = sorted(grid.get_node_ids()) or pending.targets or nodes
        last = Batch(
            evaluate_messages(targets, flat, layout, pending.evaluate_cfg),
            rs.round_timeout + startup_s,
        )
        exchange(grid, [last], suspects)
        finish(pending, len(last.messages), last)


def _meta(
    agg: _Aggregated, scn: Scenario, first: RoundConfig, calibration: Calibration | None = None
) -> ModelMeta:
    """The model file's metadata of an aggregated round."""
    return ModelMeta(
        round=agg.round,
        scenario_name=scn.name,
        scenario_sha256=scn.sha256,
        spec=first.spec,
        metrics={
            k: float(agg.row[k]) for k in ("train_loss", "mae", "max_err", "brier", "cross_entropy")
        },
        calibration=calibration,
    )


def _evaluate_cfg(
    rs: RunSettings, first: RoundConfig, server_round: int, anchors: AnchorGrid
) -> dict[str, Any]:
    return evaluate_config(first.spec, server_round, anchors, rs.calibration_bandwidth)


def _metric(msg: Message, key: str, kind: type = int) -> Any:
    """One value of a reply's MetricRecord, converted to int (default) or float."""
    return kind(msg.content.metric_records["metrics"][key])


def _array(v: np.ndarray) -> Any:
    from flwr.app import Array

    return Array(np.ascontiguousarray(v))
