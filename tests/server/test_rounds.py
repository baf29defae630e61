"""The round loop's order of writes (server/rounds.py), on a Grid stand-in that answers at once.

No Flower process runs: the stand-in answers each pushed message as a UAV would in shape (a
train reply returns the weights it got; an evaluate step returns zero held-out sums), and the
output folder's writes are recorded. What is checked is when each file is written relative to
the pushes: a round that calibrate-every picks is checkpointed before the next round's messages
go out and written once the next exchange is in; a run that stopped after a checkpoint resumes
by evaluating that round, not by training it again (the federation-level proof:
tests/server/test_resume.py, tests/server/test_federation.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from flwr.app import Array, ArrayRecord, Message, MessageType, MetricRecord, RecordDict

from uavfl.common.calibration import RELIABILITY_BINS, SUM_KEYS, AnchorGrid
from uavfl.common.evalsums import (
    EVALUATE_ARRAYS,
    EVALUATE_KEY,
    EVALUATE_METRICS,
    RELIABILITY_KEYS,
    SUMS_KEY,
)
from uavfl.common.modelfile import load_model
from uavfl.common.packing import FLAT_KEY
from uavfl.common.runconfig import RunSettings
from uavfl.common.scenario import load_scenario
from uavfl.server.app import make_strategy
from uavfl.server.output import OutputFolder, read_metrics
from uavfl.server.rounds import RoundLoop

NODES = [11, 12]


class _Stop(Exception):
    """The stand-in's 'crash': raised on a push it was told to fail."""


class _EchoGrid:
    """A Grid stand-in: every pushed message is answered at once."""

    def __init__(self, events: list[Any], sums_size: int, fail_push: int = 0) -> None:
        self.events, self.sums_size, self.fail_push = events, sums_size, fail_push
        self.waiting: dict[str, Message] = {}
        self.pushes = 0

    def get_node_ids(self) -> list[int]:
        return list(NODES)

    def push_messages(self, messages: list[Message]) -> list[str]:
        self.pushes += 1
        if self.pushes == self.fail_push:
            raise _Stop
        ids = []
        for m in messages:
            mid = f"m{len(self.waiting)}-{self.pushes}"
            m.metadata.__dict__["_message_id"] = mid  # as Flower's grids set it
            self.waiting[mid] = m
            ids.append(mid)
        kinds = sorted({(m.metadata.message_type, int(m.metadata.group_id)) for m in messages})
        self.events.append(("push", kinds))
        return ids

    def pull_messages(self, ids: list[str]) -> list[Message]:
        return [self._reply(self.waiting.pop(i)) for i in ids if i in self.waiting]

    def _sums(self, node: int) -> tuple[MetricRecord, ArrayRecord]:
        metrics = {"holdout-count": 1, "holdout-sq-err": 0.0, "uav-id": node - NODES[0]}
        metrics |= {"t-evaluate-called": 0.0, "t-evaluate-done": 0.0}
        sums = np.zeros(self.sums_size, np.float32)
        return MetricRecord(metrics), ArrayRecord({SUMS_KEY: Array(sums)})

    def _reply(self, m: Message) -> Message:
        node = m.metadata.dst_node_id
        if m.metadata.message_type == MessageType.EVALUATE:
            metrics, arrays = self._sums(node)
            return Message(RecordDict({"metrics": metrics, "arrays": arrays}), reply_to=m)
        flat = m.content.array_records["arrays"][FLAT_KEY].numpy()
        stats = {"train-loss": 0.5, "num-examples": 10, "uav-id": node - NODES[0]}
        stats |= {"clientapp-pid": 1, "t-clientapp-imported": 0.0}
        stats |= {"t-train-called": 0.0, "t-train-done": 0.0}
        content: dict[str, Any] = {
            "arrays": ArrayRecord({FLAT_KEY: Array(flat * 0.5)}),
            "metrics": MetricRecord(stats),
        }
        if EVALUATE_KEY in m.content:  # the previous round's evaluate step rode along
            content[EVALUATE_METRICS], content[EVALUATE_ARRAYS] = self._sums(node)
        return Message(RecordDict(content), reply_to=m)


@pytest.fixture
def events(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Every write of the output folder, in order, next to the grid's pushes."""
    from flwr.supercore.task_identity import TaskIdentity

    # a Message needs the process's task identity, which Flower sets in the ServerApp process
    monkeypatch.setattr(TaskIdentity, "_run_id", 1)
    monkeypatch.setattr(TaskIdentity, "_node_id", 0)
    monkeypatch.setattr(TaskIdentity, "_task_id", 1)
    seen: list[Any] = []

    def record(name: str, round_of: Any) -> None:
        real = getattr(OutputFolder, name)

        def wrapper(self: OutputFolder, *args: Any, **kwargs: Any) -> Any:
            seen.append((name, round_of(*args)))
            return real(self, *args, **kwargs)

        monkeypatch.setattr(OutputFolder, name, wrapper)

    record("save_round", lambda _w, meta, **_: meta.round)
    record("save_pending", lambda _w, meta, _row: meta.round)
    record("append_metrics", lambda row: row["round"])
    return seen


def _settings(out: Path) -> RunSettings:
    # rounds 2 and 3 are calibrated (every 2nd and the last); round 1 is written at once
    return RunSettings(
        num_uavs=2,
        num_server_rounds=3,
        min_uavs=2,
        calibrate_every=2,
        eval_grid=8,
        eval_draws=50,
        out_dir=str(out),
    )


def _sums_size(rs: RunSettings) -> int:
    scn = load_scenario(rs.scenario or None)
    ny, nx = AnchorGrid(scn.width_m, scn.length_m, rs.calibration_cell).shape
    return len(SUM_KEYS) * ny * nx + len(RELIABILITY_KEYS) * RELIABILITY_BINS


def _run(rs: RunSettings, events: list[Any], fail_push: int = 0) -> None:
    grid = _EchoGrid(events, _sums_size(rs), fail_push)
    RoundLoop(grid, rs, make_strategy(rs)).run()  # type: ignore[arg-type]


def test_each_round_is_written_once_its_calibration_is_in_and_checkpointed_before(
    tmp_path: Path, events: list[Any]
) -> None:
    rs = _settings(tmp_path)
    _run(rs, events)
    train, evaluate = MessageType.TRAIN, MessageType.EVALUATE
    assert events == [
        ("push", [(train, 1)]),
        ("save_round", 1),  # not calibrated: written at once
        ("append_metrics", 1),
        ("push", [(train, 2)]),
        ("save_pending", 2),  # before round 3's messages, which ask for its held-out sums
        ("push", [(train, 3)]),  # every UAV sampled: the evaluate step rides on TRAIN
        ("save_round", 2),
        ("append_metrics", 2),
        ("save_pending", 3),
        ("push", [(evaluate, 3)]),  # the last round's evaluate step
        ("save_round", 3),
        ("append_metrics", 3),
    ]
    rows = read_metrics(tmp_path)
    assert [r["round"] for r in rows] == [1, 2, 3]
    assert "evaluate_uavs_asked" not in rows[0]
    assert rows[1]["evaluate_uavs_asked"] == rows[2]["evaluate_uavs_asked"] == 2
    assert rows[1]["holdout_count"] == 2  # both UAVs' sums, from round 3's train replies
    for r in (2, 3):  # each calibrated file carries the calibration of its own round
        _, meta = load_model(tmp_path / "models" / f"round-{r:04d}.safetensors")
        assert meta.calibration is not None and meta.calibration.round == r
    assert not (tmp_path / "pending_round.json").exists()


def test_a_run_stopped_after_a_checkpoint_resumes_by_evaluating_that_round(
    tmp_path: Path, events: list[Any]
) -> None:
    rs = _settings(tmp_path)
    with pytest.raises(_Stop):
        _run(rs, events, fail_push=3)  # round 3's push fails: round 2 is only checkpointed
    assert events[-1] == ("save_pending", 2)
    assert [r["round"] for r in read_metrics(tmp_path)] == [1]
    events.clear()
    _run(rs, events)
    train, evaluate = MessageType.TRAIN, MessageType.EVALUATE
    assert events == [
        ("push", [(train, 3)]),  # round 2 is not trained again: its sums ride on round 3
        ("save_round", 2),
        ("append_metrics", 2),
        ("save_pending", 3),
        ("push", [(evaluate, 3)]),
        ("save_round", 3),
        ("append_metrics", 3),
    ]
    assert [r["round"] for r in read_metrics(tmp_path)] == [1, 2, 3]


def test_the_uavs_a_round_does_not_sample_get_the_evaluate_step_in_the_same_push(
    tmp_path: Path, events: list[Any]
) -> None:
    from dataclasses import replace

    rs = replace(_settings(tmp_path), fraction_train=0.5, min_uavs=1)  # one UAV a round
    _run(rs, events)
    train, evaluate = MessageType.TRAIN, MessageType.EVALUATE
    pushes = [e for e in events if e[0] == "push"]
    assert pushes == [
        ("push", [(train, 1)]),
        ("push", [(train, 2)]),
        ("push", [(evaluate, 2), (train, 3)]),  # round 2's step: riding, and to the other UAV
        ("push", [(evaluate, 3)]),
    ]
    rows = read_metrics(tmp_path)
    assert [r["uavs_sampled"] for r in rows] == [1, 1, 1]
    assert rows[1]["evaluate_uavs_asked"] == 2 and rows[1]["holdout_count"] == 2
