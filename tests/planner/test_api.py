"""The HTTP API in-process (TestClient) on a trained model: results, every bad input, swaps."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from plannertest_support import BAD_PLAN, GOOD, RAW_PLAN, TEST_RASTER_M, TrainedModels

from uavfl.common.model import predict_outage
from uavfl.common.modelfile import load_model
from uavfl.planner.model_store import ModelStore
from uavfl.planner.service import STATIC_DIR, create_app
from uavfl.planner.settings import Settings

MAX_BATCH = 50


@dataclass
class Api:
    client: TestClient
    store: ModelStore
    folder: Path
    start: list[float]
    goal: list[float]
    p0: float
    infeasible: tuple[list[float], list[float], float, float] | None


def _settings(folder: Path) -> Settings:
    return Settings(
        model=str(folder), raster_m=TEST_RASTER_M, poll_s=3600, warm_up=False, max_batch=MAX_BATCH
    )


def _low_points(store: ModelStore, n: int = 12) -> list[list[float]]:
    """Well-connected points spread over the map (the lowest outage per 2.5 km block)."""
    om = store.current().planner.omap  # type: ignore[union-attr]
    pts = []
    for by in range(4):
        for bx in range(4):
            ys = slice(by * 100, (by + 1) * 100)
            xs = slice(bx * 100, (bx + 1) * 100)
            block = om.upper[ys, xs]
            iy, ix = np.unravel_index(np.argmin(block), block.shape)
            pts.append(list(om.cell_center(by * 100 + int(iy), bx * 100 + int(ix))))
    return pts[:n] if n < len(pts) else pts


@pytest.fixture(scope="module")
def api(trained: TrainedModels, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    folder = tmp_path_factory.mktemp("out")
    shutil.copyfile(trained.round1, folder / "global_model.safetensors")
    settings = _settings(folder)
    store = ModelStore(folder, settings.raster_m, 25.0)
    assert store.poll()
    planner = store.current().planner  # type: ignore[union-attr]
    pts = _low_points(store)
    # A feasible cross-map pair, and (if the map has one) a pair split by an outage ridge.
    best = max(
        ((a, b) for a in pts for b in pts),
        key=lambda ab: (
            np.hypot(ab[0][0] - ab[1][0], ab[0][1] - ab[1][1])
            - 1e5 * ((planner.min_feasible_p0(tuple(ab[0]), tuple(ab[1])) or 1.0) > 0.6)
        ),
    )
    p0 = min(0.95, (planner.min_feasible_p0(tuple(best[0]), tuple(best[1])) or 0.9) + 0.05)
    infeasible = None
    for a in pts:
        for b in pts:
            ends = float(planner.omap.exact(np.array([a, b])).max())
            mfp = planner.min_feasible_p0(tuple(a), tuple(b))
            if mfp is not None and mfp > ends + 0.05:
                infeasible = (a, b, ends + 0.02, mfp)
                break
        if infeasible:
            break
    with TestClient(create_app(settings, store=store)) as client:
        yield Api(client, store, folder, best[0], best[1], p0, infeasible)


def _plan(api: Api, **kw: Any) -> Any:
    body = {"start": api.start, "goal": api.goal, "p0": api.p0, **kw}
    return api.client.post("/plan", json=body)


def test_plan_returns_a_verified_path(api: Api, trained: TrainedModels) -> None:
    r = _plan(api)
    assert r.status_code == 200, r.text
    d = r.json()
    wp = np.asarray(d["waypoints"])
    assert wp[0].tolist() == api.start and wp[-1].tolist() == api.goal
    steps = np.hypot(*np.diff(wp, axis=0).T)
    assert steps.max() <= 25.0 and d["max_step_m"] == pytest.approx(steps.max())
    assert d["length_m"] == pytest.approx(steps.sum())
    assert d["flight_time_s"] == pytest.approx(d["length_m"] / 5.0)
    model, meta = load_model(trained.round1)
    out = predict_outage(model, wp)  # the model itself, independent of the service
    assert np.all(out <= api.p0) and np.allclose(out, d["outage"], atol=1e-6)
    assert d["max_outage"] == pytest.approx(max(d["outage"]))
    assert d["mode"] == "fast" and d["iterations"] > 0 and d["planning_ms"] > 0
    assert d["model"] == {"version": meta.version, "round": 1}
    assert d["length_m"] >= np.hypot(api.goal[0] - api.start[0], api.goal[1] - api.start[1])


def test_plan_is_deterministic_per_seed_and_paper_mode_works(api: Api) -> None:
    a = _plan(api, seed=5).json()
    b = _plan(api, seed=5).json()
    assert a["waypoints"] == b["waypoints"]
    p = _plan(api, mode="paper", seed=1, time_budget_s=3.0)
    assert p.status_code in (200, 422), p.text
    if p.status_code == 200:
        d = p.json()
        assert d["mode"] == "paper" and d["max_step_m"] <= 25.0 and d["max_outage"] <= api.p0
        # The literal algorithm is not shorter than the fast one on a cross-map query.
        assert d["length_m"] >= a["length_m"] * 0.99
    else:
        assert p.json()["detail"]["reason"] == "budget_exhausted"


def test_domain_failures_say_why_and_from_which_p0(api: Api) -> None:
    pl = api.store.current().planner  # type: ignore[union-attr]
    om = pl.omap
    iy, ix = np.unravel_index(np.argmax(om.values), om.values.shape)
    worst = list(om.cell_center(int(iy), int(ix)))
    worst_p = float(om.exact(np.array([worst]))[0])
    r = api.client.post("/plan", json={"start": worst, "goal": api.goal, "p0": worst_p - 0.05})
    assert r.status_code == 422
    d = r.json()["detail"]
    assert d["reason"] == "start_in_outage" and d["min_feasible_p0"] >= worst_p - 1e-4
    r = api.client.post("/plan", json={"start": api.start, "goal": worst, "p0": worst_p - 0.05})
    assert r.json()["detail"]["reason"] == "goal_in_outage"
    r = api.client.post("/plan", json={"start": [10_000.5, 10.0], "goal": api.goal, "p0": 0.5})
    d = r.json()["detail"]
    assert r.status_code == 422 and d["reason"] == "out_of_area" and "start" in d["message"]
    if api.infeasible is None:
        pytest.skip("this trained map has no pair split by a ridge")
    a, b, p0, mfp = api.infeasible
    r = api.client.post("/plan", json={"start": a, "goal": b, "p0": p0})
    d = r.json()["detail"]
    assert r.status_code == 422 and d["reason"] == "infeasible"
    assert d["min_feasible_p0"] == pytest.approx(mfp) and str(mfp) in d["message"]
    ok = api.client.post("/plan", json={"start": a, "goal": b, "p0": min(mfp, 0.999)})
    assert ok.status_code == 200, ok.text


def test_budget_exhausted_is_reported(api: Api) -> None:
    r = _plan(api, mode="paper", time_budget_s=1e-6)
    assert r.status_code == 422
    assert r.json()["detail"]["reason"] == "budget_exhausted"


def _fields(r: Any) -> list[str]:
    return [e["field"] for e in r.json()["detail"]]


@pytest.mark.parametrize(("body", "field"), BAD_PLAN)
def test_bad_plan_bodies_get_422_naming_the_field(
    api: Api, body: dict[str, Any], field: str
) -> None:
    r = api.client.post("/plan", json=body)
    assert r.status_code == 422, r.text
    assert any(f == field or f.startswith(field + ".") for f in _fields(r)), r.text


@pytest.mark.parametrize(("raw", "field"), RAW_PLAN)
def test_non_json_numbers_and_broken_bodies_get_422(api: Api, raw: str, field: str) -> None:
    r = api.client.post("/plan", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    if field:
        assert field in _fields(r), r.text
    assert r.json()["detail"][0]["msg"]


def test_outage_matches_the_model(api: Api, trained: TrainedModels) -> None:
    pts = [[0.0, 0.0], [10_000.0, 10_000.0], [1234.5, 8765.4], api.start]
    r = api.client.post("/outage", json={"points": pts})
    assert r.status_code == 200, r.text
    model, _ = load_model(trained.round1)
    assert np.allclose(r.json()["outage"], predict_outage(model, np.array(pts)), atol=1e-7)


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({}, "points"),
        ({"points": []}, "points"),
        ({"points": [[1.0, 2.0, 3.0]]}, "points.0"),
        ({"points": [[1.0, "a"]]}, "points.0.1"),
        ({"points": "all"}, "points"),
        ({"points": [[1.0, 1.0]] * (MAX_BATCH + 1)}, "points"),
        ({"points": [[1.0, 1.0]], "extra": 1}, "extra"),
    ],
)
def test_bad_outage_requests(api: Api, body: dict[str, Any], field: str) -> None:
    r = api.client.post("/outage", json=body)
    assert r.status_code == 422, r.text
    assert any(f == field or f.startswith(field + ".") for f in _fields(r)), r.text


def test_outage_outside_the_area_and_nan(api: Api) -> None:
    r = api.client.post("/outage", json={"points": [[1.0, 1.0], [-1.0, 5.0]]})
    d = r.json()["detail"]
    assert r.status_code == 422 and d["reason"] == "out_of_area" and "points[1]" in d["message"]
    raw = '{"points": [[1.0, NaN]]}'
    r = api.client.post("/outage", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422 and "points.0.1" in _fields(r)


def test_map_json_and_png(api: Api, trained: TrainedModels) -> None:
    r = api.client.get("/map", params={"step_m": 500})
    assert r.status_code == 200
    d = r.json()
    assert len(d["xs"]) == 20 and len(d["ys"]) == 20 and d["step_m"] == 500
    model, _ = load_model(trained.round1)
    gx, gy = np.meshgrid(d["xs"], d["ys"])
    want = predict_outage(model, np.column_stack([gx.ravel(), gy.ravel()])).reshape(20, 20)
    assert np.allclose(np.asarray(d["outage"]), want, atol=1e-7)
    png = api.client.get("/map", params={"step_m": 250, "format": "png"})
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert png.content[:8] == b"\x89PNG\r\n\x1a\n" and len(png.content) > 5000


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"step_m": 0}, "step_m"),
        ({"step_m": -5}, "step_m"),
        ({"step_m": "nan"}, "step_m"),
        ({"step_m": "inf"}, "step_m"),
        ({"step_m": "abc"}, "step_m"),
        ({"step_m": 1}, "step_m"),  # 10^8 points: over the limit
        ({"step_m": 1e-320}, "step_m"),  # would overflow a naive grid size
        ({"format": "gif"}, "format"),
    ],
)
def test_bad_map_queries(api: Api, params: dict[str, Any], field: str) -> None:
    r = api.client.get("/map", params=params)
    assert r.status_code == 422, r.text
    assert field in _fields(r)


def test_model_health_metrics_docs(api: Api, trained: TrainedModels) -> None:
    _, meta = load_model(trained.round1)
    m = api.client.get("/model").json()
    for k in ("version", "round", "created_at", "scenario_name", "scenario_sha256", "metrics"):
        assert m[k] == meta.to_dict()[k]
    assert m["planner"]["step_m"] == 25.0 and m["scenario_matches"] is True
    h = api.client.get("/healthz")
    assert h.status_code == 200 and h.json()["status"] == "ok"
    _plan(api)
    api.client.post("/plan", json={**GOOD, "p0": 2})
    text = api.client.get("/metrics").text
    assert 'uavfl_plans_total{mode="fast",outcome="ok"}' in text
    assert 'uavfl_http_requests_total{method="POST",route="/plan",status="422"}' in text
    assert "uavfl_http_request_duration_seconds_bucket" in text
    assert "uavfl_model_round 1.0" in text
    assert api.client.get("/docs").status_code == 200
    assert "/plan" in api.client.get("/openapi.json").json()["paths"]


def test_static_console_does_not_shadow_the_api(api: Api) -> None:
    if not STATIC_DIR.is_dir():
        pytest.skip("planner/static is not there")
    page = api.client.get("/")
    assert page.status_code == 200 and "html" in page.headers["content-type"]
    assert api.client.get("/healthz").json()["status"] == "ok"


def test_swap_to_a_newer_model_and_refuse_a_corrupt_one(api: Api, trained: TrainedModels) -> None:
    target = api.folder / "global_model.safetensors"
    tmp = api.folder / ".incoming"
    shutil.copyfile(trained.round2, tmp)
    tmp.replace(target)  # what the training run does: an atomic rename
    assert api.store.poll()
    assert api.client.get("/model").json()["round"] == 2
    r = _plan(api)
    assert r.status_code in (200, 422) and r.json().get("model", {"round": 2})["round"] == 2
    blob = bytearray(target.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    tmp.write_bytes(bytes(blob))
    tmp.replace(target)
    assert not api.store.poll()
    h = api.client.get("/healthz").json()
    assert h["status"] == "ok" and h["model"]["round"] == 2 and "corrupt" in h["last_error"]
    assert api.client.get("/model").json()["round"] == 2
    assert "uavfl_model_load_failures_total 1.0" in api.client.get("/metrics").text


def test_no_model_yet_gives_503_then_picks_it_up(trained: TrainedModels, tmp_path: Path) -> None:
    folder = tmp_path / "not-yet"  # the training run has not even created its folder
    settings = _settings(folder)
    store = ModelStore(folder, settings.raster_m, 25.0)
    with TestClient(create_app(settings, store=store)) as client:
        h = client.get("/healthz")
        assert h.status_code == 503 and h.json()["status"] == "no_model"
        assert str(folder) in h.json()["message"]
        for r in (
            client.post("/plan", json=GOOD),
            client.post("/outage", json={"points": [[1.0, 1.0]]}),
            client.get("/map"),
            client.get("/model"),
        ):
            assert r.status_code == 503 and "no model loaded yet" in r.json()["detail"]["message"]
        assert client.post("/plan", json={**GOOD, "p0": 7}).status_code == 422  # input first
        folder.mkdir()
        shutil.copyfile(trained.round1, folder / "global_model.safetensors")
        assert store.poll()
        assert client.get("/healthz").status_code == 200
        assert json.loads(client.get("/model").text)["round"] == 1
