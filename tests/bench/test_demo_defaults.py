"""The emulation's FedAdam / FedYogi (study/emulate.py, which bench.demo_defaults and the study
use) is Flower's: the same weights, round after round."""

from __future__ import annotations

from typing import cast

import numpy as np
import pytest
from flwr.app import Array, ArrayRecord, ConfigRecord, Message, MetricRecord, RecordDict
from flwr.serverapp import Grid

from bench.demo_defaults import candidates
from uavfl.common.runconfig import RunSettings
from uavfl.server.app import make_strategy
from uavfl.study.emulate import ServerStep


class _Grid:
    def get_node_ids(self) -> list[int]:
        return [11, 12]


def _record(w: dict[str, np.ndarray]) -> ArrayRecord:
    return ArrayRecord({k: Array(v) for k, v in w.items()})


@pytest.mark.parametrize("strategy", ["fedadam", "fedyogi"])
def test_the_emulations_server_step_matches_flowers(
    strategy: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from flwr.supercore.task_identity import TaskIdentity

    # a Message needs the process's task identity, which Flower sets in the ServerApp process
    monkeypatch.setattr(TaskIdentity, "_run_id", 1)
    monkeypatch.setattr(TaskIdentity, "_node_id", 0)
    monkeypatch.setattr(TaskIdentity, "_task_id", 1)
    rs = RunSettings(strategy=strategy, server_lr=0.04, min_uavs=2)
    flower, mine = make_strategy(rs), ServerStep(strategy, rs.server_lr)
    rng = np.random.default_rng(0)
    w = {k: rng.normal(size=shape).astype(np.float32) for k, shape in (("a", (3, 2)), ("b", 4))}
    m_u = [100, 300]
    for r in (1, 2, 3, 4):
        sent = list(flower.configure_train(r, _record(w), ConfigRecord({}), cast(Grid, _Grid())))
        outs = [
            {k: v + 0.1 * rng.normal(size=v.shape).astype(np.float32) for k, v in w.items()}
            for _ in m_u
        ]
        replies = [
            Message(
                RecordDict({"arrays": _record(o), "metrics": MetricRecord({"num-examples": m})}),
                reply_to=msg,
            )
            for o, m, msg in zip(outs, m_u, sent, strict=True)
        ]
        arrays, _ = flower.aggregate_train(r, replies)
        assert arrays is not None
        theirs = {k: a.numpy() for k, a in arrays.items()}
        mean = {k: (m_u[0] * outs[0][k] + m_u[1] * outs[1][k]) / sum(m_u) for k in w}
        ours = mine(r, w, mean)
        for k in w:
            np.testing.assert_allclose(ours[k], theirs[k], rtol=0, atol=1e-6)
            assert np.abs(ours[k] - w[k]).max() > 1e-3  # the step moved the model
        w = {k: v.astype(np.float32) for k, v in theirs.items()}


def test_candidates_move_one_knob_from_the_defaults() -> None:
    base = RunSettings(local_steps=20, server_lr=0.04, strategy="fedadam")
    got = {(c.local_steps, c.server_lr) for c in candidates(base).values()}  # type: ignore[attr-defined]
    assert got == {(20, 0.04), (10, 0.04), (30, 0.04), (20, 0.03), (20, 0.05)}
