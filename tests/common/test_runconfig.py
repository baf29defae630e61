"""Run configuration: the app's TOML defaults, validation, learning-rate schedule."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from uavfl.common.runconfig import RoundConfig, RunSettings


def test_pyproject_app_config_matches_the_defaults() -> None:
    data = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())
    cfg = data["tool"]["flwr"]["app"]["config"]
    assert RunSettings.from_mapping(cfg) == RunSettings()
    assert set(cfg) == set(RunSettings().to_run_config())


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
