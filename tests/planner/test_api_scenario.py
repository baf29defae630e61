"""GET /scenario: the served model's scenario and its buildings, in-process and over real HTTP."""

from __future__ import annotations

import gzip
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from tests.planner.plannertest_support import Server, run_server, untrained_model
from uavfl.common.scenario import city_buildings, load_scenario
from uavfl.planner import scenario_view
from uavfl.planner.model_store import ModelStore
from uavfl.planner.schemas import MAX_BUILDINGS
from uavfl.planner.service import create_app
from uavfl.planner.settings import Settings

KEY = "scenario-test-key"
COLUMNS = ("x0", "y0", "x1", "y1", "height_m")


def _client(folder: Path, scenario: str = "", **kw: Any) -> TestClient:
    settings = Settings(
        model=str(folder), scenario=scenario, raster_m=25.0, poll_s=3600, warm_up=False, **kw
    )
    return TestClient(create_app(settings))


def _wait_served(client: TestClient) -> None:
    deadline = time.monotonic() + 120
    while client.get("/healthz").status_code != 200:
        assert time.monotonic() < deadline, client.get("/healthz").json()
        time.sleep(0.1)


def _table(doc: dict[str, Any]) -> np.ndarray:
    return np.column_stack([doc["buildings"][k] for k in COLUMNS]).reshape(-1, 5)


@pytest.fixture(scope="module")
def city_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("city-model")
    untrained_model(folder / "global_model.safetensors", "city-18")
    return folder


@pytest.fixture(scope="module")
def city_client(city_folder: Path) -> Iterator[TestClient]:
    with _client(city_folder, "city-18", api_key=KEY) as client:
        _wait_served(client)
        yield client


AUTH = {"Authorization": f"Bearer {KEY}"}


def test_city_model_sends_every_building_of_its_scenario(city_client: TestClient) -> None:
    r = city_client.get("/scenario", headers=AUTH)
    assert r.status_code == 200, r.text
    doc = r.json()
    scn = load_scenario("city-18")
    want = city_buildings(scn)
    assert (doc["name"], doc["sha256"], doc["known"]) == ("city-18", scn.sha256, True)
    assert (doc["width_m"], doc["length_m"], doc["altitude_m"]) == (10_000.0, 10_000.0, 100.0)
    b = doc["buildings"]
    assert b["count"] == b["sent"] == len(want) > 25_000
    assert b["max_height_m"] == pytest.approx(want[:, 4].max(), abs=0.05)
    # the same rectangles and heights, in the scenario's order, to 0.1 m
    np.testing.assert_allclose(_table(doc), want, atol=0.05 + 1e-9)
    # the model the service reports is of that scenario
    meta = city_client.get("/model", headers=AUTH).json()
    assert meta["scenario_sha256"] == doc["sha256"]


def test_gzip_only_when_accepted(city_client: TestClient) -> None:
    plain = city_client.get("/scenario", headers={**AUTH, "Accept-Encoding": "identity"})
    assert plain.status_code == 200 and "content-encoding" not in plain.headers
    packed = city_client.get("/scenario", headers={**AUTH, "Accept-Encoding": "gzip, br"})
    assert packed.headers["content-encoding"] == "gzip"
    assert packed.headers["vary"] == "Accept-Encoding"
    assert packed.json() == plain.json()  # httpx decodes the gzip body
    refused = city_client.get("/scenario", headers={**AUTH, "Accept-Encoding": "gzip;q=0"})
    assert "content-encoding" not in refused.headers


@pytest.mark.parametrize(
    ("header", "gzip_ok"),
    [
        ("gzip", True),
        ("deflate, gzip;q=0.5", True),
        ("GZIP", True),
        ("*", True),
        ("gzip;q=0", False),
        ("*;q=0", False),
        ("identity", False),
        ("", False),
        ("gzip;q=x", False),
    ],
)
def test_accept_encoding_is_read_as_http_says(header: str, gzip_ok: bool) -> None:
    assert scenario_view.accepts_gzip(header) is gzip_ok


def test_scenario_needs_the_key_like_the_other_routes(city_client: TestClient) -> None:
    assert city_client.get("/scenario").status_code == 401
    wrong = city_client.get("/scenario", headers={"Authorization": "Bearer nope"})
    assert wrong.status_code == 401
    assert city_client.post("/scenario", headers=AUTH).status_code == 405
    doc = city_client.get("/openapi.json").json()
    op = doc["paths"]["/scenario"]["get"]
    assert {"200", "401", "503"} <= set(op["responses"])
    assert op["responses"]["200"]["content"]["application/json"]["schema"]["$ref"].endswith(
        "/ScenarioResponse"
    )
    cols = doc["components"]["schemas"]["Buildings"]["properties"]
    assert all(cols[k]["maxItems"] == MAX_BUILDINGS for k in COLUMNS)


def test_paper_model_has_no_buildings(tmp_path: Path) -> None:
    untrained_model(tmp_path / "global_model.safetensors", "paper-18")
    with _client(tmp_path) as client:
        _wait_served(client)
        doc = client.get("/scenario").json()
    scn = load_scenario("paper-18")
    assert (doc["name"], doc["sha256"], doc["known"]) == ("paper-18", scn.sha256, True)
    assert doc["buildings"]["count"] == doc["buildings"]["sent"] == 0
    assert all(doc["buildings"][k] == [] for k in COLUMNS)


def test_a_model_of_an_embedded_city_on_a_service_without_a_scenario(city_folder: Path) -> None:
    """A store that admits any model (no scenario pinned): the model's embedded scenario is
    found by name and checked by sha256."""
    store = ModelStore(city_folder, 25.0, 25.0)
    assert store.poll()
    settings = Settings(model=str(city_folder), raster_m=25.0, poll_s=3600, warm_up=False)
    with TestClient(create_app(settings, store=store)) as client:
        doc = client.get("/scenario").json()
    assert doc["known"] is True and doc["buildings"]["count"] > 25_000


def test_an_unknown_scenario_is_said_so(tmp_path: Path) -> None:
    from dataclasses import replace

    from uavfl.common.model import get_weights
    from uavfl.common.modelfile import load_model, save_model

    src = untrained_model(tmp_path / "src.safetensors", "city-18")
    model, meta = load_model(src)
    folder = tmp_path / "out"
    folder.mkdir()
    # a city scenario file the service never saw (another seed): same name, other sha256
    save_model(
        folder / "global_model.safetensors",
        get_weights(model),
        replace(meta, scenario_sha256="0" * 64, version=""),
    )
    store = ModelStore(folder, 25.0, 25.0)
    assert store.poll()
    settings = Settings(model=str(folder), raster_m=25.0, poll_s=3600, warm_up=False)
    with TestClient(create_app(settings, store=store)) as client:
        doc = client.get("/scenario").json()
    assert doc["known"] is False and doc["name"] == "city-18" and doc["altitude_m"] is None
    assert doc["buildings"]["count"] == 0 and doc["width_m"] == 10_000.0


def test_no_model_yet_is_503(tmp_path: Path) -> None:
    with _client(tmp_path / "nothing-yet") as client:
        r = client.get("/scenario")
    assert r.status_code == 503 and r.json()["detail"]["reason"] == "no_model"


def test_more_buildings_than_the_cap_sends_the_tallest(monkeypatch: pytest.MonkeyPatch) -> None:
    scn = load_scenario("city-18")
    b = city_buildings(scn)
    monkeypatch.setattr(scenario_view, "MAX_BUILDINGS", 1000)
    doc = {"buildings": scenario_view.buildings_columns(scn)}
    got = _table(doc)
    assert doc["buildings"]["count"] == len(b) and doc["buildings"]["sent"] == 1000
    # the 1000 tallest (ties at the 90 m clip broken by table order), in table order
    keep = np.sort(np.argsort(-b[:, 4], kind="stable")[:1000])
    np.testing.assert_allclose(got, b[keep], atol=0.05 + 1e-9)
    assert got[:, 4].min() >= np.sort(b[:, 4])[-1000] - 0.05


# ---------------------------------------------------------------- over real HTTP


@pytest.fixture(scope="module")
def city_server(city_folder: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    log = tmp_path_factory.mktemp("scenario-serve") / "serve.log"
    with run_server(city_folder, log, "--scenario", "city-18") as srv:
        yield srv


def test_scenario_over_http_gzip_and_plain(city_server: Server) -> None:
    want = city_buildings(load_scenario("city-18"))
    with httpx.Client(timeout=30) as c:
        r = c.get(city_server.base + "/scenario")  # httpx asks for gzip and decodes it
        assert r.status_code == 200 and r.headers["content-encoding"] == "gzip"
        doc = r.json()
        assert doc["name"] == "city-18" and doc["buildings"]["count"] == len(want)
        np.testing.assert_allclose(_table(doc), want, atol=0.05 + 1e-9)
        # the bytes on the wire are the gzipped JSON: a few tens of kB for ~30,000 buildings
        with c.stream("GET", city_server.base + "/scenario") as raw:
            wire = b"".join(raw.iter_raw())
        assert json.loads(gzip.decompress(wire)) == doc and len(wire) < 200_000
        plain = c.get(city_server.base + "/scenario", headers={"Accept-Encoding": "identity"})
        assert "content-encoding" not in plain.headers and plain.json() == doc
        head = c.request("DELETE", city_server.base + "/scenario")
        assert head.status_code == 405 and head.headers["allow"] == "GET"
    assert "Traceback" not in city_server.log.read_text(), city_server.log_tail()
