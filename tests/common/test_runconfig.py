"""Run configuration: the app's TOML defaults, validation, learning-rate schedule."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

from uavfl.common.runconfig import RoundConfig, RunSettings

# A valid value other than the default for every run-config key (the choices' other members).
OTHER_VALUES: dict[str, Any] = {
    "num-uavs": 7,
    "num-server-rounds": 9,
    "min-uavs": 2,
    "fraction-train": 0.5,
    "local-steps": 4,
    "batch-size": 64,
    "learning-rate": 0.02,
    "lr-schedule": "constant",
    "lr-final": 0.001,
    "optimizer": "sgd",
    "momentum": 0.5,
    "strategy": "fedyogi",
    "server-lr": 0.2,
    "encoding": "none",
    "fourier-features": 16,
    "fourier-scale": 3.0,
    "measurements-per-round": 123,
    "measurement": "rsrp",
    "rsrp-cells": 6,
    "rsrp-error-db": 2.0,
    "rsrp-bias-db": 0.0,
    "rsrp-floor-dbm": -120.0,
    "holdout-report": "link",
    "rsrp-fourier-features": 32,
    "rsrp-fourier-scale": 2.0,
    "seed": 11,
    "scenario": "uma-av-18",
    "out-dir": "runs/other",
    "save-every": 3,
    "eval-grid": 12,
    "eval-draws": 50,
    "round-timeout": 30.0,
    "node-wait-timeout": 45.0,
    "holdout-every": 0,
    "calibrate-every": 4,
    "calibration-cell": 25.0,
    "calibration-bandwidth": 400.0,
    "ray-address": "auto",
}


def test_every_key_reaches_its_own_field_and_back() -> None:
    """from_mapping puts each key into its own field (and nowhere else), to_run_config reads
    it back under the same key: one key at a time, so a swapped or dropped key fails."""
    defaults = RunSettings().to_run_config()
    assert set(OTHER_VALUES) == set(defaults)  # a new key needs a value here
    for key, value in OTHER_VALUES.items():
        assert value != defaults[key], key
        got = RunSettings.from_mapping({key: value}).to_run_config()
        assert got == {**defaults, key: value}, key
    # all at once too (min-uavs <= num-uavs etc. hold for these values together)
    assert RunSettings.from_mapping(OTHER_VALUES).to_run_config() == OTHER_VALUES
    # TOML writes 30 for a float key as an integer: it is taken as 30.0, a float
    assert RunSettings.from_mapping({"round-timeout": 30}).round_timeout == 30.0
    with pytest.raises(ValueError, match="num-uavs"):
        RunSettings.from_mapping({"num-uavs": "many"})


def test_validation_messages() -> None:
    with pytest.raises(ValueError, match="unknown run-config key 'rounds'"):
        RunSettings.from_mapping({"rounds": 3})
    with pytest.raises(ValueError, match="min-uavs"):
        RunSettings(num_uavs=2, min_uavs=3)
    with pytest.raises(ValueError, match="optimizer"):
        RunSettings(optimizer="lbfgs")


def test_cosine_schedule_and_round_config_round_trip() -> None:
    rs = RunSettings(num_server_rounds=11, learning_rate=0.1, lr_final=0.01, lr_schedule="cosine")
    assert rs.learning_rate_at(1) == pytest.approx(0.1)
    assert rs.learning_rate_at(6) == pytest.approx(0.055)
    assert rs.learning_rate_at(11) == pytest.approx(0.01)
    rc = RoundConfig.build(rs, 10_000.0, 10_000.0, 6)
    assert RoundConfig.from_mapping(rc.to_mapping()) == rc


def test_one_table_of_defaults_nothing_drifts(tmp_path: Path) -> None:
    """pyproject's [tool.flwr.app.config] is what the package reads; the documented table
    (docs/configuration.md) and the FAB follow it."""
    import re

    from uavfl.common.runconfig import TrainConfig, app_config_defaults
    from uavfl.server.flwrctl import write_app_dir

    repo = Path(__file__).parents[2]
    table = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["flwr"]["app"]["config"]
    assert app_config_defaults() == table  # the shipped copy is the project's own table
    assert RunSettings().to_run_config() == table
    tc, rs = TrainConfig(), RunSettings()
    assert (tc.local_steps, tc.batch_size, tc.learning_rate, tc.optimizer, tc.momentum) == (
        rs.local_steps,
        rs.batch_size,
        rs.learning_rate,
        rs.optimizer,
        rs.momentum,
    )
    # The documented run-config table: "| `key` | default |" or "| `k1` / `k2` | d1 / d2 |".
    readme = (repo / "docs" / "configuration.md").read_text()
    seen = {}
    for keys, values in re.findall(
        r"^\| (`[a-z0-9-]+`(?: / `[a-z0-9-]+`)*) \| ([^|]+) \|", readme, re.M
    ):
        names = re.findall(r"`([a-z0-9-]+)`", keys)
        vals = [v.strip() for v in values.split(" / ")]
        if all(n in table for n in names) and len(vals) == len(names):
            seen.update(zip(names, vals, strict=True))
    assert set(seen) == set(table), set(table) ^ set(seen)
    for key, text in seen.items():
        assert text.strip('"') == str(table[key]) or float(text) == table[key], key
    # The generated FAB declares the run's values under the same keys.
    fab = write_app_dir(tmp_path / "app", rs)
    fab_table = tomllib.loads((fab / "pyproject.toml").read_text())["tool"]["flwr"]["app"]
    assert fab_table["config"] == table


def test_a_run_may_take_the_node_wait_twice_and_every_round_timeout() -> None:
    """The launcher's limit covers wait_for_nodes, round 1's start-up allowance (node-wait-
    timeout again) and each round's timeout, plus 120 s for start and stop."""
    rs = RunSettings(num_server_rounds=7, round_timeout=30.0, node_wait_timeout=50.0)
    assert rs.run_limit_s() == 2 * 50.0 + 120.0 + 7 * 30.0


def test_calibrate_every_picks_each_kth_round_and_always_the_last() -> None:
    every_2 = RunSettings(num_server_rounds=5, holdout_every=5, calibrate_every=2)
    assert [r for r in range(1, 6) if every_2.calibrates(r)] == [2, 4, 5]
    last_only = RunSettings(num_server_rounds=5, holdout_every=5, calibrate_every=0)
    assert [r for r in range(1, 6) if last_only.calibrates(r)] == [5]
    assert all(RunSettings(num_server_rounds=3, holdout_every=5).calibrates(r) for r in (1, 2, 3))
    # without held-out data there is nothing to calibrate from
    assert not any(RunSettings(num_server_rounds=3, holdout_every=0).calibrates(r) for r in (1, 3))
    with pytest.raises(ValueError, match="calibrate-every must be >= 0"):
        RunSettings(calibrate_every=-1)
