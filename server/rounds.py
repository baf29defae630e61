"""The federation's round loop (Algorithm 1, GBS side) as an object: one method per step.

`RoundLoop.run` reads in the order things happen and files are written. Each round r:

1. `sample`: the connected nodes, the round's config, Flower's sampling (configure_train).
2. `push_and_collect`: round r's TRAIN messages, and the previous round's evaluate step riding
   on them (EVALUATE messages to the UAVs round r does not sample, pushed first); the replies
   that come in time (server/exchange.py).
3. `write_previous`: round r - 1's model file and metrics row, calibrated from the held-out
   sums in those replies. So round r - 1's file is written while round r runs, once: it must
   carry the Calibration of exactly its own weights, which the UAVs evaluate with round r's
   messages (those carry the weights anyway). It is written even if round r then fails.
4. `aggregate`: who answered, who is lost, Flower's aggregate_train; a non-finite model or too
   few answers fail the round (RoundFailed / ModelFileError; the last model is kept).
5. `evaluate`: the new model's errors against the ground truth (server/evaluate.py).
6. `checkpoint` (a round calibrate-every picks: its weights and row go to the pending files,
   before round r + 1's messages go out, so a run resumed in between evaluates round r instead
   of training it again) or `write` (a round not picked: its file and row at once).

After the last round, `calibrate_last` asks every connected UAV for the last round's held-out
sums and writes it. `start` continues an output folder that already holds rounds, including a
round checkpointed but never calibrated (tests/server/test_resume.py).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from flwr.app import ArrayRecord, ConfigRecord, Message, MessageType
from flwr.serverapp import Grid
from flwr.serverapp.strategy import FedAvg

from uavfl.common.calibration import AnchorGrid, Calibration
from uavfl.common.conformal import ConformalCalibration
from uavfl.common.errors import ModelFileError, RoundFailed
from uavfl.common.evalsums import EVALUATE_ARRAYS, EVALUATE_KEY, EVALUATE_METRICS
from uavfl.common.model import build_model, get_weights
from uavfl.common.modelfile import ModelMeta
from uavfl.common.packing import FLAT_KEY, LAYOUT_KEY, pack, unpack
from uavfl.common.runconfig import RoundConfig, RunSettings
from uavfl.common.scenario import load_scenario
from uavfl.server.calibrate import combine, evaluate_config, evaluate_messages
from uavfl.server.evaluate import Evaluator
from uavfl.server.exchange import Batch, NodeSnapshot, exchange, typed, wait_for_nodes
from uavfl.server.output import OutputFolder
from uavfl.server.reliability import write_reliability

log = logging.getLogger("uavfl.server")


@dataclass
class Aggregated:
    """A round aggregated; its model file and metrics row may wait for its held-out sums."""

    round: int
    weights: dict[str, np.ndarray]
    row: dict[str, Any]
    evaluate_cfg: dict[str, Any] | None = None  # the evaluate step to ask for (held-out data)
    targets: list[int] = field(default_factory=list)  # the nodes to ask ([]: all connected)


@dataclass
class Round:
    """One round in flight: what was sent, what came back, and when (monotonic seconds)."""

    number: int
    config: RoundConfig
    layout: Any
    flat: np.ndarray
    sampled: list[Message]
    t_start: float
    t_send: float
    t_push_unix: float  # the replies' ClientApp timeline is relative to this
    train: Batch | None = None
    batches: list[Batch] = field(default_factory=list)
    valid: list[Message] = field(default_factory=list)  # train replies without an error
    answered: dict[int, int] = field(default_factory=dict)  # node id -> uav id
    lost: list[int] = field(default_factory=list)
    t_replies: float = 0.0
    t_agg: float = 0.0


class RoundLoop:
    """The ServerApp's whole run on one Grid: `RoundLoop(grid, rs, strategy).run()`."""

    def __init__(self, grid: Grid, rs: RunSettings, strategy: FedAvg) -> None:
        self.grid, self.rs, self.strategy = grid, rs, strategy
        self.scn = load_scenario(rs.scenario or None)
        self.out = OutputFolder(rs.out_dir)
        self.first = RoundConfig.build(rs, self.scn.width_m, self.scn.length_m, 1)
        self.evaluator = Evaluator(self.scn, rs.eval_grid, rs.eval_draws)
        self.anchors = AnchorGrid(self.scn.width_m, self.scn.length_m, rs.calibration_cell)
        self.known: dict[int, int] = {}  # node id -> uav id, learnt from replies
        self.suspects: set[int] = set()  # nodes that did not answer the last round
        self.nodes: list[int] = []
        self.weights: dict[str, np.ndarray] = {}  # the global model the next round trains
        self.done = 0  # rounds whose model is final (its file written or checkpointed)
        self.pending: Aggregated | None = None  # the last round, waiting for its held-out sums
        # A node counts as connected before its app has loaded (the simulation engine starts
        # its Ray actors, a cold executor imports torch, once the first message is there): the
        # run's first exchange also waits for that, so it gets node-wait-timeout on top.
        self.startup_s = rs.node_wait_timeout
        self.t_start = time.monotonic()

    def run(self) -> None:
        """Every round left, then the last one's calibration; the steps in their order."""
        if not self.start():
            return
        self.nodes = wait_for_nodes(
            self.grid, self.rs.num_uavs, self.rs.min_uavs, self.rs.node_wait_timeout
        )
        for server_round in range(self.done + 1, self.rs.num_server_rounds + 1):
            rnd = self.sample(server_round)
            self.push_and_collect(rnd)
            self.write_previous(rnd)
            agg = self.aggregate(rnd)
            self.evaluate(rnd, agg)
            if self.rs.calibrates(server_round):
                self.checkpoint(agg)
            else:
                self.write(agg)
            self.weights = agg.weights
        self.calibrate_last()

    # -- the steps ---------------------------------------------------------------------------
    def start(self) -> bool:
        """A new run (run info, initial model) or one continued after its last completed round
        (and a checkpointed round to calibrate); False if the folder holds the whole run."""
        rs, out = self.rs, self.out
        # An output folder that already holds rounds is continued: the last completed round's
        # model, and the round number (which fixes the learning-rate schedule's position).
        done, resumed = out.resume_point(rs.to_run_config())
        self.done = done
        if resumed is None:
            out.write_run_info(
                {
                    "run_config": rs.to_run_config(),
                    "scenario": self.scn.to_dict(),
                    "scenario_sha256": self.scn.sha256,
                }
            )
            self.weights = get_weights(build_model(self.first.spec, init_seed=rs.seed))
            return True
        self.weights = resumed
        log.info("resuming after round %d of %d", done, rs.num_server_rounds)
        if done >= rs.num_server_rounds:
            return False  # nothing left to do: the folder holds the whole run
        if rs.holdout_every > 0:
            # a round aggregated before the crash whose held-out sums never came: ask now
            checkpoint = out.pending_round(done)
            if checkpoint is not None:
                self.weights, saved_row = checkpoint
                self.done = done + 1
                cfg = self._evaluate_cfg(self.done)
                self.pending = Aggregated(self.done, self.weights, saved_row, cfg)
                log.info("round %d was aggregated before the crash: evaluating it now", self.done)
        return True

    def sample(self, server_round: int) -> Round:
        """The round's nodes and config, and Flower's sampling of the nodes to train."""
        t_start = time.monotonic()
        rs, grid = self.rs, self.grid
        self.nodes = sorted(grid.get_node_ids()) or self.nodes
        if len(self.nodes) < rs.min_uavs:  # Flower's sampling would wait for them forever
            self.nodes = wait_for_nodes(grid, rs.min_uavs, rs.min_uavs, rs.node_wait_timeout)
        rc = RoundConfig.build(rs, self.scn.width_m, self.scn.length_m, server_round)
        flat, layout = pack(self.weights)  # one Array: fewer Flower objects per message
        cfg: dict[str, Any] = {**rc.to_mapping(), LAYOUT_KEY: layout}
        sampled = list(
            self.strategy.configure_train(
                server_round,
                ArrayRecord({FLAT_KEY: _array(flat)}),
                ConfigRecord(cfg),  # configure_train adds "server-round"
                cast(Grid, NodeSnapshot(grid, self.nodes)),  # one node list for the whole call
            )
        )
        return Round(
            server_round, rc, layout, flat, sampled, t_start, time.monotonic(), time.time()
        )

    def push_and_collect(self, rnd: Round) -> None:
        """Push the round's TRAIN messages, with the previous round's evaluate step riding on
        them (same weights) and sent as EVALUATE messages to the UAVs this round does not
        sample (pushed first: each node pulls its messages in push order); collect replies."""
        pending = self.pending
        ask = pending.evaluate_cfg if pending is not None else None
        ride = {EVALUATE_KEY: ConfigRecord(ask)} if ask else {}
        limit_s, self.startup_s = self.rs.round_timeout + self.startup_s, 0.0
        rnd.train = Batch(typed(rnd.sampled, MessageType.TRAIN, rnd.number, ride), limit_s)
        rnd.batches = [rnd.train]
        if pending is not None and ask is not None:
            chosen = {m.metadata.dst_node_id for m in rnd.sampled}
            others = [n for n in (pending.targets or self.nodes) if n not in chosen]
            if others:
                msgs = evaluate_messages(others, rnd.flat, rnd.layout, ask)
                rnd.batches.insert(0, Batch(msgs, limit_s))
        exchange(self.grid, rnd.batches, self.suspects)

    def write_previous(self, rnd: Round) -> None:
        """The previous round's model file and row, calibrated from this exchange's replies
        (written before this round can fail); then the replies are left as Flower's
        aggregation wants them (one ArrayRecord, one MetricRecord)."""
        if self.pending is not None:
            self.write(self.pending, sum(len(b.messages) for b in rnd.batches), *rnd.batches)
            self.pending = None
        assert rnd.train is not None
        for m in rnd.train.replies:
            if not m.has_content():  # an error reply
                continue
            for key in (EVALUATE_ARRAYS, EVALUATE_METRICS):
                if key in m.content:
                    del m.content[key]
        # clients_s (rows' timing) ends here, as it always has: it includes this write
        rnd.t_replies = time.monotonic()

    def aggregate(self, rnd: Round) -> Aggregated:
        """Account for who answered and who is lost, then Flower's aggregate_train; the round
        fails with too few answers or a non-finite model (the last model is kept)."""
        assert rnd.train is not None
        rs, replies = self.rs, rnd.train.replies
        rnd.valid = [m for m in replies if not m.has_error()]
        asked = {m.metadata.dst_node_id for m in rnd.sampled}
        src = {m.metadata.src_node_id for m in rnd.valid}
        self.suspects = (self.suspects - asked) | (asked - src)
        rnd.answered = {m.metadata.src_node_id: _metric(m, "uav-id") for m in rnd.valid}
        self.known.update(rnd.answered)
        # lost: UAVs seen before that were asked and did not answer, or whose node is gone
        # (not those left out by the sampling, nor one back under a new node id)
        back = set(rnd.answered.values())
        rnd.lost = sorted(
            {
                u
                for n, u in self.known.items()
                if n not in rnd.answered and u not in back and (n in asked or n not in self.nodes)
            }
        )
        r = rnd.number
        if len(rnd.valid) < rs.min_uavs:
            failed = [str(m.error.reason) for m in replies if m.has_error()][:1]
            raise RoundFailed(
                f"round {r}: {len(rnd.valid)} UAV(s) answered, min-uavs is {rs.min_uavs}"
                f" (lost: {rnd.lost}); the model of round {r - 1} is kept"
                + (f"; a UAV replied: {failed[0][:300]}" if failed else "")
            )
        arrays, metrics = self.strategy.aggregate_train(r, rnd.valid)
        assert arrays is not None and metrics is not None
        flat = arrays[FLAT_KEY].numpy()
        weights = {k: v.copy() for k, v in unpack(flat, rnd.layout).items()}
        for k, v in weights.items():  # before any UAV evaluates or trains on them
            if not np.all(np.isfinite(v)):
                raise ModelFileError(
                    f"round {r}: the aggregated weights {k} are not finite; "
                    f"the model of round {r - 1} is kept"
                )
        rnd.t_agg = time.monotonic()
        row = {"round": r, "train_loss": float(cast(float, metrics["train-loss"]))}
        return Aggregated(r, weights, row)

    def evaluate(self, rnd: Round, agg: Aggregated) -> None:
        """The model's errors against the ground truth, and the round's metrics row."""
        errors = self.evaluator.errors(self.first.spec, agg.weights)
        t_eval = time.monotonic()
        valid = rnd.valid
        examples = {rnd.answered[m.metadata.src_node_id]: _metric(m, "num-examples") for m in valid}
        agg.row.update(
            {
                # train_loss (set by aggregate): the m_u-weighted mean loss, as FedAvg has it
                **errors,
                "num_examples": sum(examples.values()),
                "uav_examples": {str(k): v for k, v in sorted(examples.items())},
                "uavs_sampled": len(rnd.sampled),
                "uavs_connected": len(self.nodes),
                "uavs_answered": len(valid),
                "lost_uavs": rnd.lost,
                "learning_rate": rnd.config.train.learning_rate,
                "round_s": time.monotonic() - rnd.t_start,
                "prepare_s": rnd.t_send - rnd.t_start,
                "clients_s": rnd.t_replies - rnd.t_send,
                "aggregate_s": rnd.t_agg - rnd.t_replies,
                "evaluate_s": t_eval - rnd.t_agg,
                "reply_arrivals_s": [round(a, 3) for a in cast(Batch, rnd.train).arrivals],
                "clientapp_timeline_s": [
                    [
                        round(_metric(m, k, float) - rnd.t_push_unix, 3)
                        for k in ("t-clientapp-imported", "t-train-called", "t-train-done")
                    ]
                    for m in valid
                ],
                "clientapp_pids": [_metric(m, "clientapp-pid") for m in valid],
                "pushed_at": rnd.t_push_unix,
            }
        )

    def checkpoint(self, agg: Aggregated) -> None:
        """A round to calibrate: its weights and row to the pending files, before the next
        round's messages (which ask the UAVs for its held-out sums) go out."""
        agg.evaluate_cfg = self._evaluate_cfg(agg.round)
        agg.targets = sorted(self.grid.get_node_ids()) or self.nodes
        self.out.save_pending(agg.weights, self._meta(agg), agg.row)
        self.pending = agg

    def write(self, agg: Aggregated, asked: int = 0, *batches: Batch) -> None:
        """Write the round's model file (with the calibration from the held-out sums in the
        replies of `batches`, `asked` UAVs asked) and its metrics row."""
        rs, row = self.rs, agg.row
        calibration = None
        if agg.evaluate_cfg is not None:
            t0 = time.monotonic()
            replies = [m for b in batches for m in b.replies]
            calibration, fields, summary = combine(
                replies, self.anchors, rs.calibration_bandwidth, agg.round
            )
            write_reliability(self.out.root, summary)
            row.update(fields)
            row["evaluate_uavs_asked"] = asked
            if batches:
                pushed = min(b.pushed_at for b in batches)
                row["holdout_evaluate_s"] = max(b.done_at for b in batches) - pushed
                row["holdout_arrivals_s"] = sorted(
                    round(b.pushed_at - pushed + a, 3) for b in batches for a in b.arrivals
                )
            row["calibrate_s"] = time.monotonic() - t0
        keep = agg.round % rs.save_every == 0 or agg.round == rs.num_server_rounds
        meta = self.out.save_round(agg.weights, self._meta(agg, calibration), keep_round_file=keep)
        row["model_version"] = meta.version
        row["elapsed_s"] = time.monotonic() - self.t_start
        self.out.append_metrics(row)
        self.out.clear_pending()  # only round agg.round's can be there: the next is saved later
        log.info(
            "round %d/%d loss %.4f mae %.4f (%d UAVs, %.2f s)",
            agg.round,
            rs.num_server_rounds,
            row["train_loss"],
            row["mae"],
            row["uavs_answered"],
            row["round_s"],
        )

    def calibrate_last(self) -> None:
        """The last round's evaluate step, to every connected UAV, and its file and row."""
        pending = self.pending
        if pending is None:
            return
        assert pending.evaluate_cfg is not None
        flat, layout = pack(pending.weights)
        targets = sorted(self.grid.get_node_ids()) or pending.targets or self.nodes
        last = Batch(
            evaluate_messages(targets, flat, layout, pending.evaluate_cfg),
            self.rs.round_timeout + self.startup_s,
        )
        exchange(self.grid, [last], self.suspects)
        self.write(pending, len(last.messages), last)
        self.pending = None

    # -- helpers -----------------------------------------------------------------------------
    def _meta(
        self, agg: Aggregated, calibration: Calibration | ConformalCalibration | None = None
    ) -> ModelMeta:
        """The model file's metadata of an aggregated round."""
        keys = ("train_loss", "mae", "max_err", "brier", "cross_entropy")
        return ModelMeta(
            round=agg.round,
            scenario_name=self.scn.name,
            scenario_sha256=self.scn.sha256,
            spec=self.first.spec,
            metrics={k: float(agg.row[k]) for k in keys},
            calibration=calibration,
        )

    def _evaluate_cfg(self, server_round: int) -> dict[str, Any]:
        return evaluate_config(
            self.first.spec, server_round, self.anchors, self.rs.calibration_bandwidth
        )


def _metric(msg: Message, key: str, kind: type = int) -> Any:
    """One value of a reply's MetricRecord, converted to int (default) or float."""
    return kind(msg.content.metric_records["metrics"][key])


def _array(v: np.ndarray) -> Any:
    from flwr.app import Array

    return Array(np.ascontiguousarray(v))
