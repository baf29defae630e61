"""`uavfl scenarios`: the embedded worlds listed (as a user runs it) and one printed as TOML."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

from uavfl.common.scenario import EMBEDDED, load_scenario


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "uavfl", "scenarios", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_scenarios_lists_the_three_embedded_worlds() -> None:
    proc = run()
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].split() == [
        "name", "model", "fading", "sites", "cells", "file", "sha256", "description"
    ]  # fmt: skip
    for name, model, cells, file in [
        ("paper-18", "paper", "18", "paper18.toml"),
        ("uma-av-18", "uma-av", "54", "uma_av18.toml"),
        ("city-18", "city", "54", "city18.toml"),
    ]:
        row = next(line for line in lines if line.startswith(name + " "))
        cols = row.split()
        assert cols[1 + (cols[1] == "*") :][:6] == [
            model, "rayleigh", "18", cells, file, load_scenario(name).sha256[:12]
        ]  # fmt: skip
    assert "ITU-R" not in proc.stdout and "statistical city" in proc.stdout  # the description
    assert next(line for line in lines if line.startswith("paper-18")).startswith("paper-18 *")


def test_scenarios_json_and_one_world_as_toml(tmp_path: Path) -> None:
    rows = json.loads(run("--json").stdout)
    assert [r["name"] for r in rows] == list(EMBEDDED)
    assert all(Path(r["file"]).is_file() for r in rows)
    assert {r["name"]: r["sha256"] for r in rows}["city-18"] == load_scenario("city-18").sha256
    proc = run("uma-av-18")
    assert proc.returncode == 0 and tomllib.loads(proc.stdout)["name"] == "uma-av-18"
    (tmp_path / "mine.toml").write_text(proc.stdout)
    assert load_scenario(tmp_path / "mine.toml").sha256 == load_scenario("uma-av-18").sha256


def test_an_unknown_name_is_one_line_naming_the_embedded_ones() -> None:
    proc = run("paper-19")
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "paper-18, uma-av-18, city-18" in proc.stderr
