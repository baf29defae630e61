"""A UAV's rounds: data grows, training lowers the loss, the worker speaks the wire format."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from uavfl.client import wire
from uavfl.client.uav import UAV, RoundResult
from uavfl.client.worker import serve
from uavfl.common.model import ModelSpec, build_model, get_weights
from uavfl.common.runconfig import RoundConfig, RunSettings, TrainConfig
from uavfl.common.scenario import load_scenario


def test_rounds_grow_the_data_and_resume_after_restart(tmp_path: Path) -> None:
    scn = load_scenario()
    spec = ModelSpec(encoding="none")
    w = get_weights(build_model(spec))
    uav = UAV(scn, 0, 4, tmp_path, seed=1)
    r1 = uav.train_round(spec, w, TrainConfig(local_steps=2, batch_size=64), 100)
    r2 = uav.train_round(spec, r1.weights, TrainConfig(local_steps=2, batch_size=64), 100)
    assert (r1.num_examples, r2.num_examples) == (100, 200)
    # A restarted UAV continues the same flight and the same random streams.
    again = UAV(scn, 0, 4, tmp_path, seed=1)
    r3 = again.train_round(spec, r2.weights, TrainConfig(local_steps=2, batch_size=64), 100)
    ref = UAV(scn, 0, 4, tmp_path / "ref", seed=1)
    for _ in range(2):
        ref.train_round(spec, w, TrainConfig(local_steps=2, batch_size=64), 100)
    ref3 = ref.train_round(spec, r2.weights, TrainConfig(local_steps=2, batch_size=64), 100)
    assert r3.num_examples == 300
    assert np.array_equal(again.log.xy, ref.log.xy)
    assert all(np.array_equal(r3.weights[k], ref3.weights[k]) for k in r3.weights)


def test_local_training_learns_the_map(tmp_path: Path) -> None:
    from uavfl.common.model import predict_outage, set_weights
    from uavfl.common.truth import map_errors, truth_grid

    scn = load_scenario()
    spec = ModelSpec(encoding="fourier", fourier_features=32, fourier_scale=1.0)
    truth = truth_grid(scn, n=30, draws=500)
    model = build_model(spec)
    w = get_weights(model)
    before = map_errors(predict_outage(model, truth.points), truth.outage)["mae"]
    uav = UAV(scn, 0, 1, tmp_path, seed=0)
    cfg = TrainConfig(local_steps=50, batch_size=500, learning_rate=3e-3, optimizer="adam")
    for _ in range(8):
        w = uav.train_round(spec, w, cfg, 2000).weights
    set_weights(model, w)
    after = map_errors(predict_outage(model, truth.points), truth.outage)["mae"]
    assert after < 0.7 * before, (before, after)


def test_worker_round_trip_and_errors(tmp_path: Path) -> None:
    scn = load_scenario()
    ready = tmp_path / "ready"
    t = threading.Thread(target=serve, args=(scn, 1, 3, tmp_path, 0, ready), daemon=True)
    t.start()
    deadline = time.monotonic() + 60
    while not ready.exists():
        assert time.monotonic() < deadline and t.is_alive()
        time.sleep(0.05)
    rs = RunSettings(local_steps=1, measurements_per_round=50, encoding="none")
    rc = RoundConfig.build(rs, scn.width_m, scn.length_m, 1)
    w = get_weights(build_model(rc.spec))
    reply, out = wire.call(tmp_path, {"op": "train", "config": rc.to_mapping()}, w)
    assert reply["num_examples"] == 50 and reply["uav_id"] == 1
    assert set(out) == set(w) and all(out[k].shape == w[k].shape for k in w)
    with pytest.raises(wire.WireError, match="failed"):
        wire.call(tmp_path, {"op": "train", "config": rc.to_mapping()}, {"bogus": w["mlp.0.bias"]})
    with pytest.raises(wire.WireError, match="unknown op"):
        wire.call(tmp_path, {"op": "nope"}, {})
    (tmp_path / wire.KEY_NAME).write_bytes(b"wrong key")
    with pytest.raises(wire.WireError, match="not reachable"):
        wire.call(tmp_path, {"op": "ping"}, {})


def test_a_round_sent_again_reuses_its_measurements(tmp_path: Path) -> None:
    """Resume after a crash mid-round: the UAV measured for round r already, so the round sent
    again adds no rows (none lost, none duplicated); the next round flies on."""
    scn = load_scenario(None)
    uav = UAV(scn, 0, 2, tmp_path, seed=1)
    assert uav.measure(50, 1) == 50 and uav.measure(50, 1) == 0
    again = UAV(scn, 0, 2, tmp_path, seed=1)  # the restarted process
    assert again.measure(50, 1) == 0 and len(again.log) == 50
    assert again.measure(50, 2) == 50 and len(again.log) == 100
    ref = UAV(scn, 0, 2, tmp_path / "ref", seed=1)
    ref.measure(100)
    np.testing.assert_array_equal(again.log.xy, ref.log.xy)


def test_a_round_trained_again_after_a_crash_gives_the_same_model(tmp_path: Path) -> None:
    """The UAV trained round 2 and committed it, then its reply was lost (launcher killed): the
    resumed run sends round 2 again, and the restarted UAV trains on the same mini-batches, so
    its weights and loss are those of the first time (the resumed run stays the uninterrupted
    one), and round 3 goes on as in a run without the crash."""
    scn = load_scenario(None)
    spec = ModelSpec(encoding="none")
    w = get_weights(build_model(spec))
    cfg = TrainConfig(local_steps=3, batch_size=64)

    def rounds(uav: UAV, first: int, last: int) -> list[RoundResult]:
        return [uav.train_round(spec, w, cfg, 100, r) for r in range(first, last + 1)]

    ref = rounds(UAV(scn, 0, 2, tmp_path / "ref", seed=1), 1, 3)
    crashed = UAV(scn, 0, 2, tmp_path / "run", seed=1)
    rounds(crashed, 1, 2)  # round 2 trained and committed, its reply never aggregated
    again = rounds(UAV(scn, 0, 2, tmp_path / "run", seed=1), 2, 3)  # restarted, resumed at 2
    for a, b in zip(again, ref[1:], strict=True):
        assert a.train_loss == b.train_loss and a.num_examples == b.num_examples
        assert all(np.array_equal(a.weights[k], b.weights[k]) for k in a.weights)
