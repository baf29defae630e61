"""The ServerApp's aggregation strategy is Flower's own class for each run-config `strategy`."""

from __future__ import annotations

import pytest
from flwr.serverapp.strategy import FedAdam, FedAvg, FedYogi

from uavfl.common.runconfig import RunSettings
from uavfl.server.app import make_strategy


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
