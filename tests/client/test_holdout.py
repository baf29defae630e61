"""Held-out measurements: training data unchanged, own stream, idempotent rounds, exact sums."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from uavfl.client import wire
from uavfl.client.dataset import read_committed
from uavfl.client.holdout import HOLDOUT_DIR, committed_holdout, evaluate_holdout
from uavfl.client.trainer import Trainer
from uavfl.client.uav import UAV
from uavfl.client.worker import serve
from uavfl.common.calibration import AnchorGrid, reliability_sums, residual_sums
from uavfl.common.errors import PackingError
from uavfl.common.evalsums import SUMS_KEY, pack_sums, split_conformal, unpack_sums
from uavfl.common.model import ModelSpec, build_model, get_weights, predict_outage, set_weights
from uavfl.common.runconfig import RoundConfig, RunSettings, TrainConfig
from uavfl.common.scenario import load_scenario


def _rows(folder: Path) -> np.ndarray:
    xy, labels, _ = read_committed(folder)
    return np.column_stack([xy, labels])


def test_training_log_is_identical_with_holdout_on_and_off(tmp_path: Path) -> None:
    """Bit-identical training rows (and mini-batch stream: same weights); the held-out rows
    are every 5th position, with labels of their own stream (not copies of the training ones)."""
    scn = load_scenario()
    spec = ModelSpec(encoding="none")
    w0 = get_weights(build_model(spec))
    cfg = TrainConfig(local_steps=2, batch_size=64)
    on, off = UAV(scn, 1, 3, tmp_path / "on", seed=2), UAV(scn, 1, 3, tmp_path / "off", seed=2)
    for r in (1, 2, 3):
        a = on.train_round(spec, w0, cfg, 123, r, holdout_every=5)
        b = off.train_round(spec, w0, cfg, 123, r, holdout_every=0)
        assert all(np.array_equal(a.weights[k], b.weights[k]) for k in a.weights)
    assert (tmp_path / "on" / "measurements.bin").read_bytes() == (
        tmp_path / "off" / "measurements.bin"
    ).read_bytes()
    assert not (tmp_path / "off" / HOLDOUT_DIR).exists()
    train, held = _rows(tmp_path / "on"), _rows(tmp_path / "on" / HOLDOUT_DIR)
    assert len(train) == 369 and len(held) == 369 // 5
    np.testing.assert_array_equal(held[:, :2], train[4::5, :2])  # the 5th, 10th, ... positions
    assert not np.array_equal(held[:, 2], train[4::5, 2])  # an independent fading draw
    state = json.loads((tmp_path / "on" / HOLDOUT_DIR / "state.json").read_text())
    assert state["round_ends"] == {"1": 24, "2": 49, "3": 73}
    assert len(committed_holdout(tmp_path / "on", 2)[0]) == 49


def test_holdout_resume_neither_loses_nor_duplicates(tmp_path: Path) -> None:
    """A round sent again adds no held-out rows, also when the crash came between the two
    commits (held-out committed, training not); a restarted UAV continues the stream."""
    scn = load_scenario()
    ref = UAV(scn, 0, 2, tmp_path / "ref", seed=1)
    for r in (1, 2, 3):
        ref.measure(100, r, holdout_every=4)
    uav = UAV(scn, 0, 2, tmp_path / "run", seed=1)
    uav.measure(100, 1, holdout_every=4)
    assert uav.measure(100, 1, holdout_every=4) == 0
    # crash after the held-out commit of round 2, before the training commit
    state_path = tmp_path / "run" / "state.json"
    before = state_path.read_bytes()
    uav.measure(100, 2, holdout_every=4)
    state_path.write_bytes(before)  # the training log's commit of round 2 never happened
    again = UAV(scn, 0, 2, tmp_path / "run", seed=1)
    assert len(again.log) == 100
    assert again.measure(100, 2, holdout_every=4) == 100  # replayed: same flight, same draws
    again = UAV(scn, 0, 2, tmp_path / "run", seed=1)
    again.measure(100, 3, holdout_every=4)
    np.testing.assert_array_equal(_rows(tmp_path / "run"), _rows(tmp_path / "ref"))
    np.testing.assert_array_equal(
        _rows(tmp_path / "run" / HOLDOUT_DIR), _rows(tmp_path / "ref" / HOLDOUT_DIR)
    )
    assert len(_rows(tmp_path / "run" / HOLDOUT_DIR)) == 75


def test_evaluate_returns_exact_sums_of_the_committed_rows(tmp_path: Path) -> None:
    scn = load_scenario()
    spec = ModelSpec()
    model = build_model(spec, init_seed=3)
    w = get_weights(model)
    uav = UAV(scn, 2, 4, tmp_path, seed=0)
    for r in (1, 2):
        uav.measure(400, r, holdout_every=5)
    grid = AnchorGrid(scn.width_m, scn.length_m, 100.0)
    header, sums = evaluate_holdout(Trainer(), spec, w, tmp_path, 1, grid, 250.0)
    xy, labels = committed_holdout(tmp_path, 1)
    assert header["count"] == len(xy) == 80
    set_weights(model, w)
    pred = predict_outage(model, xy)
    want = residual_sums(xy, 1.0 - labels, pred, grid, 250.0)
    for k, v in want.items():
        np.testing.assert_allclose(sums["calibration"][k], v, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(
        sums["reliability"]["count"], reliability_sums(1.0 - labels, pred)["count"]
    )
    assert header["sq_err"] == pytest.approx(float(np.sum((pred - (1 - labels)) ** 2)))
    cal, rel = unpack_sums(pack_sums(sums["calibration"], sums["reliability"]), grid.shape)
    for k in cal:  # float32 on the way: rounded once
        np.testing.assert_allclose(cal[k], sums["calibration"][k], rtol=1e-7, atol=1e-30)
    np.testing.assert_array_equal(rel["count"], sums["reliability"]["count"])
    # a UAV without held-out rows answers zeros, not an error
    empty, zeros = evaluate_holdout(Trainer(), spec, w, tmp_path / "none", 1, grid, 250.0)
    assert empty["count"] == 0 and not np.any(zeros["calibration"]["weight"])


def test_worker_evaluate_op_answers_the_sums(tmp_path: Path) -> None:
    scn = load_scenario()
    ready = tmp_path / "ready"
    t = threading.Thread(target=serve, args=(scn, 0, 2, tmp_path, 0, ready), daemon=True)
    t.start()
    deadline = time.monotonic() + 60
    while not ready.exists():
        assert time.monotonic() < deadline and t.is_alive()
        time.sleep(0.05)
    rs = RunSettings(local_steps=1, measurements_per_round=50, holdout_every=5)
    rc = RoundConfig.build(rs, scn.width_m, scn.length_m, 1)
    w = get_weights(build_model(rc.spec))
    cfg = {**rc.to_mapping(), "server-round": 1}
    wire.call(tmp_path, {"op": "train", "config": cfg}, w)
    ecfg = {
        **{f"spec.{k}": v for k, v in rc.spec.to_dict().items()},
        "server-round": 1,
        "calibration.width-m": scn.width_m,
        "calibration.length-m": scn.length_m,
        "calibration.cell-m": 500.0,
        "calibration.bandwidth-m": 250.0,
    }
    reply, out = wire.call(tmp_path, {"op": "evaluate", "config": ecfg}, w)
    assert reply["count"] == 10 and reply["uav_id"] == 0
    grid = AnchorGrid(scn.width_m, scn.length_m, 500.0)
    direct, sums = evaluate_holdout(Trainer(), rc.spec, w, tmp_path, 1, grid, 250.0)
    assert direct["count"] == 10 and float(sums["calibration"]["weight"].sum()) > 0
    # the very numbers the UAV computed, rounded once to float32
    # (the held-out log reports RSRP by default: holdout-report = rsrp, the conformal sums)
    np.testing.assert_array_equal(
        out[SUMS_KEY], pack_sums(sums["calibration"], sums["reliability"], sums["conformal"])
    )
    base, conf = split_conformal(out[SUMS_KEY], scn.width_m, scn.length_m, grid.shape)
    assert conf is not None and float(conf["counts"].sum()) == pytest.approx(10.0)
    with pytest.raises(PackingError, match="expected"):
        unpack_sums(base[:-1], grid.shape)
