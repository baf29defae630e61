"""The ServerApp's aggregation strategy is Flower's own class for each run-config `strategy`."""

from __future__ import annotations

import contextlib
import threading
from typing import cast

import numpy as np
import pytest
from flwr.app import Array, ArrayRecord, ConfigRecord
from flwr.serverapp import Grid
from flwr.serverapp.strategy import FedAdam, FedAvg, FedYogi

from uavfl.common.runconfig import RunSettings
from uavfl.server.app import make_strategy
from uavfl.server.exchange import NodeSnapshot


def test_each_strategy_is_flowers_with_the_sampling_and_the_server_lr() -> None:
    avg = make_strategy(RunSettings(strategy="fedavg", fraction_train=0.5, min_uavs=3))
    assert type(avg) is FedAvg
    assert (avg.fraction_train, avg.min_train_nodes, avg.min_available_nodes) == (0.5, 3, 3)
    for name, cls in (("fedadam", FedAdam), ("fedyogi", FedYogi)):
        s = make_strategy(RunSettings(strategy=name, server_lr=0.05, learning_rate=0.002))
        assert type(s) is cls
        assert (s.eta, s.eta_l) == (0.05, 0.002)
        assert s.weighted_by_key == "num-examples"  # still FedAvg's m_u weighting underneath


def test_bad_strategy_and_server_lr_are_config_errors() -> None:
    with pytest.raises(ValueError, match="strategy must be one of"):
        RunSettings(strategy="fedprox")
    with pytest.raises(ValueError, match="server-lr"):
        RunSettings(server_lr=0.0)


class _LeavingGrid:
    """A Grid stand-in whose third node leaves right after the first get_node_ids."""

    def __init__(self) -> None:
        self.reads = 0
        self.stop = threading.Event()

    def get_node_ids(self) -> list[int]:
        if self.stop.is_set():
            raise RuntimeError("test over")  # ends a sampling loop left waiting
        self.reads += 1
        return [11, 12, 13] if self.reads == 1 else [11, 12]


@pytest.mark.parametrize("name", ["fedavg", "fedadam"])
def test_a_uav_leaving_while_the_round_is_sampled_does_not_hang_it(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Flower 1.42's configure_train reads the node list twice and then waits, with no timeout,
    for as many nodes as the first read saw. On the real Grid a UAV leaving in between hangs
    it; on the ServerApp's NodeSnapshot it samples the snapshot and returns at once."""
    from flwr.supercore.task_identity import TaskIdentity

    # a Message needs the process's task identity, which Flower sets in the ServerApp process
    monkeypatch.setattr(TaskIdentity, "_run_id", 1)
    monkeypatch.setattr(TaskIdentity, "_node_id", 0)
    monkeypatch.setattr(TaskIdentity, "_task_id", 1)
    strategy = make_strategy(RunSettings(strategy=name, min_uavs=2))
    arrays, config = ArrayRecord({"w": Array(np.zeros(3, np.float32))}), ConfigRecord({})

    bare = _LeavingGrid()

    def sample_bare() -> None:
        with contextlib.suppress(RuntimeError):  # "test over", once the check below is done
            list(strategy.configure_train(1, arrays, config, cast(Grid, bare)))

    hung = threading.Thread(target=sample_bare, daemon=True)
    hung.start()
    hung.join(timeout=3.0)
    try:
        assert hung.is_alive()  # Flower's own loop still waiting for the third node
    finally:
        bare.stop.set()
        hung.join(timeout=5.0)

    grid = _LeavingGrid()
    grid.get_node_ids()  # the ServerApp's read, before the snapshot
    snap = cast(Grid, NodeSnapshot(cast(Grid, grid), [11, 12, 13]))
    messages = list(strategy.configure_train(1, arrays, config, snap))
    assert sorted(m.metadata.dst_node_id for m in messages) == [11, 12, 13]
    assert grid.reads == 1  # configure_train never saw the shrinking list
