"""Many UAVs: Flower's FedAvg samples a fraction of them per round.

Real processes on 127.0.0.1; every wait bounded; every process started here stopped by PID.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from uavfl.common.runconfig import RunSettings
from uavfl.server.local_run import train_local

pytestmark = pytest.mark.federation

SMALL = dict(
    local_steps=2,
    measurements_per_round=100,
    eval_grid=10,
    eval_draws=50,
    round_timeout=60.0,
    node_wait_timeout=120.0,
)


def test_each_round_trains_a_sampled_fraction_weighted_by_their_m_u(
    tmp_path: Path, leftover_processes: Any
) -> None:
    out = tmp_path / "sampled"
    rs = RunSettings(num_uavs=6, num_server_rounds=4, fraction_train=0.5, out_dir=str(out), **SMALL)
    res = train_local(rs, "simulation")
    assert [r["round"] for r in res.rows] == [1, 2, 3, 4]
    for r in res.rows:
        assert r["uavs_connected"] == 6 and r["uavs_sampled"] == 3 == r["uavs_answered"]
        assert len(r["uav_examples"]) == 3 and r["lost_uavs"] == []
        assert r["num_examples"] == sum(r["uav_examples"].values())
    # over 4 rounds of 3 of 6, more than 3 distinct UAVs trained (the sample changes)
    trained = {u for r in res.rows for u in r["uav_examples"]}
    assert len(trained) > 3
    # a UAV's m_u counts only its own rounds: 100 measurements per round it was sampled in
    for u in trained:
        rounds_in = [r for r in res.rows if u in r["uav_examples"]]
        assert [r["uav_examples"][u] for r in rounds_in] == [
            100 * k for k in range(1, len(rounds_in) + 1)
        ]
    assert leftover_processes(str(out)) == []
