"""`uavfl serve` without --scenario plans over its model's own scenario, end to end.

A model file names the scenario it was trained on; a real `uavfl serve` process of a city-18
model must serve it (it used to plan over paper-18 and refuse the model for ever), refuse at
start-up a model whose scenario is no embedded one, and say at start-up when the --scenario
given is not the model's.
"""

from __future__ import annotations

import subprocess
from dataclasses import replace
from pathlib import Path

import httpx
import pytest

from tests.planner.plannertest_support import REPO, UAVFL, free_port, run_server, untrained_model
from uavfl.common.scenario import load_scenario


@pytest.fixture(scope="module")
def city_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("city-model")
    untrained_model(folder / "global_model.safetensors", "city-18")
    return folder


def test_a_city_model_is_served_on_its_own_scenario(city_folder: Path, tmp_path: Path) -> None:
    city = load_scenario("city-18")
    with run_server(city_folder, tmp_path / "serve.log") as srv:  # waits for /healthz 200
        info = httpx.get(srv.base + "/model", timeout=30).json()
        assert (info["scenario_name"], info["scenario_matches"]) == ("city-18", True)
        assert info["planner"]["step_m"] == city.step_m
        # the request schema is the city's area (10 km), not paper-18's
        x = city.width_m - 1.0
        r = httpx.post(srv.base + "/outage", json={"points": [[x, x]], "confidence": None})
        assert r.status_code == 200, r.text
        assert "planning over scenario city-18 (the model's own)" in srv.log_tail()


def test_a_model_of_an_unknown_scenario_is_refused_at_start(
    city_folder: Path, tmp_path: Path
) -> None:
    from uavfl.common.model import get_weights
    from uavfl.common.modelfile import load_model, save_model

    model, meta = load_model(city_folder / "global_model.safetensors")
    folder = tmp_path / "out"
    folder.mkdir()
    # a city file the embedded scenarios do not hold (another seed): same name, other sha256
    save_model(
        folder / "global_model.safetensors",
        get_weights(model),
        replace(meta, scenario_sha256="0" * 64, version=""),
    )
    cmd = [*UAVFL, "serve", "--model", str(folder), "--port", str(free_port())]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "trained on scenario city-18 (000000000000)" in lines[0]
    assert "none of the embedded scenarios" in lines[0] and "--scenario" in lines[0]


def test_another_scenario_than_the_models_is_said_at_start(
    city_folder: Path, tmp_path: Path
) -> None:
    log = tmp_path / "serve.log"
    with run_server(city_folder, log, "--scenario", "paper-18", wait_model=False) as srv:
        assert "WARNING: the model at" in srv.log_tail()
        assert "trained on scenario city-18" in srv.log_tail()
        assert httpx.get(srv.base + "/healthz", timeout=30).status_code == 503
