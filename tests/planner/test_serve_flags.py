"""`uavfl serve`'s flags are made from the service's Settings: one per field, with its help."""

from __future__ import annotations

import argparse

import pytest

from uavfl.cli import build_parser
from uavfl.planner.settings import Settings


def _serve_parser() -> argparse.ArgumentParser:
    root = build_parser("serve")
    sub = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices["serve"]  # type: ignore[no-any-return]


def test_every_setting_but_the_key_is_a_flag_with_its_description() -> None:
    actions = {a.dest: a for a in _serve_parser()._actions if a.dest != "help"}
    fields = Settings.model_fields
    assert set(actions) == set(fields) - {"api_key"}  # a flag's value is visible in `ps`
    for name, action in actions.items():
        info = fields[name]
        assert info.description and action.help, name
        assert info.description in action.help and f"UAVFL_{name.upper()}" in action.help
        assert repr(info.default) in action.help, name
    flags = [f for a in actions.values() for f in a.option_strings]
    assert len(flags) == len(set(flags))
    # the flags users know keep their names
    assert actions["default_budget_s"].option_strings == ["--budget"]
    assert actions["poll_s"].option_strings == ["--poll"]
    assert actions["raster_m"].option_strings == ["--raster-m"]


def test_flags_parse_to_the_settings_types_and_unset_ones_stay_out() -> None:
    p = _serve_parser()
    args = p.parse_args(
        ["--budget", "3", "--max-batch", "7", "--no-warm-up", "--log-level", "warning"]
    )
    given = vars(args)
    assert given == {
        "default_budget_s": 3.0,
        "max_batch": 7,
        "warm_up": False,
        "log_level": "warning",
        "func": given["func"],
    }
    s = Settings(**{k: v for k, v in given.items() if k in Settings.model_fields})
    assert (s.default_budget_s, s.max_batch, s.warm_up, s.log_level) == (3.0, 7, False, "warning")
    with pytest.raises(SystemExit):
        p.parse_args(["--log-level", "loud"])
    # no flag sets the key itself (argparse reads `--api-key` as short for --api-key-file)
    assert "api_key" not in vars(p.parse_args(["--api-key", "secret"]))


def test_an_unset_flag_leaves_the_environment_in_charge(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("UAVFL_MAX_BATCH", "123")
    monkeypatch.setenv("UAVFL_LOG_LEVEL", "DEBUG")
    args = vars(_serve_parser().parse_args(["--port", "9"]))
    s = Settings(**{k: v for k, v in args.items() if k in Settings.model_fields})
    assert (s.port, s.max_batch, s.log_level) == (9, 123, "debug")
