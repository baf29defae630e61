"""The HTTP API in-process (TestClient) on a trained model: results, every bad input, swaps."""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from tests.planner.plannertest_support import (
    BAD_PLAN,
    GOOD,
    RAW_PLAN,
    TEST_RASTER_M,
    TrainedModels,
    check_model_info,
)
from uavfl.common.model import predict_outage
from uavfl.common.modelfile import load_model
from uavfl.planner.confidence import DEFAULT_CONFIDENCE
from uavfl.planner.core import Planner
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
    near: tuple[list[float], list[float], float]  # a feasible pair 1.5-3.5 km apart, its P0
    split: tuple[list[float], list[float], float, float]  # ends in coverage, a ridge between


def _settings(folder: Path) -> Settings:
    return Settings(
        model=str(folder), raster_m=TEST_RASTER_M, poll_s=3600, warm_up=False, max_batch=MAX_BATCH
    )


def _low_points(planner: Planner, blocks: int = 4) -> list[list[float]]:
    """Well-connected points spread over the map (the lowest outage per block of a grid)."""
    om = planner.omap
    ny, nx = om.shape
    pts = []
    for by in range(blocks):
        for bx in range(blocks):
            ys = slice(by * ny // blocks, (by + 1) * ny // blocks)
            xs = slice(bx * nx // blocks, (bx + 1) * nx // blocks)
            block = om.upper[ys, xs]
            iy, ix = np.unravel_index(np.argmin(block), block.shape)
            pts.append(list(om.cell_center(ys.start + int(iy), xs.start + int(ix))))
    return pts


def _pairs(planner: Planner) -> tuple[Any, Any, Any]:
    """Pairs with known answers on the fixture model, in a fixed order (no skips): the longest
    pair joined below P0 0.6, a short feasible pair, a pair split by an outage ridge."""
    pts = _low_points(planner, 4)
    # The raster bottleneck (cheap) picks the pairs; the exact least P0 (a certificate search
    # each) is asked only of the two chosen, and the P0 used leaves 0.05 above it.
    raw = {
        (i, j): planner._bottleneck(tuple(a), tuple(b))
        for i, a in enumerate(pts)
        for j, b in enumerate(pts)
        if i != j
    }
    ok = [ij for ij, p in raw.items() if p <= 0.6]

    def with_p0(ij: tuple[int, int]) -> tuple[list[float], list[float], float]:
        p = planner.min_feasible_p0(tuple(pts[ij[0]]), tuple(pts[ij[1]]))
        assert p is not None
        return pts[ij[0]], pts[ij[1]], min(0.95, p + 0.05)

    cross = with_p0(max(ok, key=lambda t: math.dist(pts[t[0]], pts[t[1]])))
    short = [ij for ij in ok if 1500.0 <= math.dist(pts[ij[0]], pts[ij[1]]) <= 3500.0]
    assert short, "the fixture model has no short feasible pair"
    near = with_p0(short[0])
    many = _low_points(planner, 10)
    ex = planner.omap.exact(np.array(many))
    for i, a in enumerate(many):
        for j, b in enumerate(many):
            ends = float(max(ex[i], ex[j]))
            if planner._bottleneck(tuple(a), tuple(b)) <= ends + 0.05:  # cheap: no search
                continue
            m = planner.min_feasible_p0(tuple(a), tuple(b))
            if m is not None and m > ends + 0.05:
                return cross, near, (a, b, ends + 0.02, m)
    raise AssertionError("the fixture model has no pair split by an outage ridge")


@pytest.fixture(scope="module")
def api(trained: TrainedModels, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    folder = tmp_path_factory.mktemp("out")
    shutil.copyfile(trained.round1, folder / "global_model.safetensors")
    settings = _settings(folder)
    store = ModelStore(folder, settings.raster_m, 25.0)
    assert store.poll()
    cur = store.current()
    assert cur is not None and cur.planners is not None
    # Requests default to confidence 0.95: the pairs with known answers are the bound's, the
    # ridge-split pair (asked with confidence null) the mean map's.
    cross, near, _ = _pairs(cur.planners.get(DEFAULT_CONFIDENCE))
    split = _pairs(cur.planner)[2]
    with TestClient(create_app(settings, store=store)) as client:
        yield Api(client, store, folder, *cross, near, split)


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
    # The promise is the bound's: the calibration in the file, recomputed here.
    assert meta.calibration is not None and d["confidence"] == DEFAULT_CONFIDENCE
    bound = meta.calibration.bound(wp, out, DEFAULT_CONFIDENCE)
    assert np.allclose(bound, d["bound"], atol=1e-6) and max(d["bound"]) <= api.p0
    assert np.all(np.asarray(d["bound"]) >= np.asarray(d["outage"]))
    assert d["max_bound"] == pytest.approx(max(d["bound"]))
    assert d["expected_outage_time_s"] == pytest.approx(5.0 * float(np.sum(out)), rel=1e-5)
    assert d["mode"] == "fast" and d["iterations"] > 0 and d["planning_ms"] > 0
    assert d["model"] == {"version": meta.version, "round": 1}
    assert d["length_m"] >= np.hypot(api.goal[0] - api.start[0], api.goal[1] - api.start[1])


def test_plan_is_deterministic_per_seed(api: Api) -> None:
    a = _plan(api, seed=5).json()
    b = _plan(api, seed=5).json()
    assert a["waypoints"] == b["waypoints"] and a["iterations"] == b["iterations"]


def test_paper_mode_returns_a_verified_path(api: Api, trained: TrainedModels) -> None:
    start, goal, p0 = api.near
    body = {"start": start, "goal": goal, "p0": p0, "seed": 1, "time_budget_s": 5.0}
    r = api.client.post("/plan", json={**body, "mode": "paper"})
    assert r.status_code == 200, r.text  # a 1.5-3.5 km pair: found well within the budget
    d = r.json()
    wp = np.asarray(d["waypoints"])
    assert d["mode"] == "paper" and wp[0].tolist() == start and wp[-1].tolist() == goal
    assert np.hypot(*np.diff(wp, axis=0).T).max() <= 25.0 and d["max_step_m"] <= 25.0
    model, _ = load_model(trained.round1)
    assert np.all(predict_outage(model, wp) <= p0) and d["max_outage"] <= p0
    fast = api.client.post("/plan", json={**body, "mode": "fast"})
    assert fast.status_code == 200, fast.text
    # The literal algorithm is not shorter than the fast one (which is near the optimum).
    assert d["length_m"] >= fast.json()["length_m"] * 0.99


def test_domain_failures_say_why_and_from_which_p0(api: Api) -> None:
    pl = api.store.current().planner  # type: ignore[union-attr]
    om = pl.omap
    iy, ix = np.unravel_index(np.argmax(om.values), om.values.shape)
    worst = list(om.cell_center(int(iy), int(ix)))
    worst_p = float(om.exact(np.array([worst]))[0])
    r = api.client.post("/plan", json={"start": worst, "goal": api.goal, "p0": worst_p - 0.05})
    assert r.status_code == 409  # a refusal that is an answer, not an invalid request
    d = r.json()["detail"]
    assert d["reason"] == "start_in_outage" and d["min_feasible_p0"] >= worst_p - 1e-4
    r = api.client.post("/plan", json={"start": api.start, "goal": worst, "p0": worst_p - 0.05})
    assert r.json()["detail"]["reason"] == "goal_in_outage"
    # The area is in the schema: a point outside it is an invalid request naming the coordinate.
    r = api.client.post("/plan", json={"start": [10_000.5, 10.0], "goal": api.goal, "p0": 0.5})
    assert r.status_code == 422 and "start.0" in _fields(r), r.text
    a, b, p0, mfp = api.split  # chosen in a fixed order on the fixture model: never skipped
    off = {"start": a, "goal": b, "confidence": None}
    r = api.client.post("/plan", json={**off, "p0": p0})
    d = r.json()["detail"]
    assert r.status_code == 409 and d["reason"] == "infeasible"
    assert d["min_feasible_p0"] == mfp and repr(mfp) in d["message"]
    assert d["min_feasible_p0_mean"] == mfp and d["confidence"] is None
    ok = api.client.post("/plan", json={**off, "p0": mfp})  # exactly the reported P0
    assert ok.status_code == 200, ok.text
    below = api.client.post("/plan", json={**off, "p0": mfp - 1e-6})
    assert below.status_code == 409 and below.json()["detail"]["reason"] == "infeasible"


def test_budget_exhausted_is_reported(api: Api) -> None:
    r = _plan(api, mode="paper", time_budget_s=1e-6)
    assert r.status_code == 409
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
    assert r.status_code == 422 and "points.1.0" in _fields(r), r.text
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
    m = check_model_info(api.client.get("/openapi.json").json(), api.client.get("/model").text)
    # Every key of the model file's metadata reaches the answer (the response model drops none).
    for k, v in meta.to_dict().items():
        assert m[k] == v, k
    assert m["path"] == str(api.folder / "global_model.safetensors")
    assert m["planner"]["calibrated"] is True and m["planner"]["max_batch"] == MAX_BATCH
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


def test_swap_to_a_newer_model_and_refuse_a_corrupt_one(
    api: Api, trained: TrainedModels, tmp_path: Path
) -> None:
    """On its own app and folder (the module's `api` stays on round 1 whatever the order)."""
    folder = tmp_path / "out"
    folder.mkdir()
    target = folder / "global_model.safetensors"
    shutil.copyfile(trained.round1, target)
    settings = _settings(folder)
    store = ModelStore(folder, settings.raster_m, 25.0)
    assert store.poll()
    m1, meta1 = load_model(trained.round1)
    m2, meta2 = load_model(trained.round2)
    assert meta1.version != meta2.version
    with TestClient(create_app(settings, store=store)) as client:
        body = {"start": api.start, "goal": api.goal, "p0": api.p0}
        before = client.post("/plan", json=body)
        assert before.status_code == 200 and before.json()["model"]["round"] == 1, before.text
        tmp = folder / ".incoming"
        shutil.copyfile(trained.round2, tmp)
        tmp.replace(target)  # what the training run does: an atomic rename
        assert store.poll()
        assert client.get("/model").json()["version"] == meta2.version
        # Round 2 predicts more outage: ask at the P0 the new model needs for this pair.
        cur = store.current()
        assert cur is not None and cur.planners is not None
        p0 = cur.planners.get(DEFAULT_CONFIDENCE).min_feasible_p0(tuple(api.start), tuple(api.goal))
        assert p0 is not None
        r = client.post("/plan", json={**body, "p0": p0})
        assert r.status_code == 200, r.text
        d = r.json()
        assert d["model"] == {"version": meta2.version, "round": 2}
        wp = np.asarray(d["waypoints"])
        assert np.allclose(d["outage"], predict_outage(m2, wp), atol=1e-6)  # the new model's
        assert not np.allclose(d["outage"], predict_outage(m1, wp), atol=1e-3)
        blob = bytearray(target.read_bytes())
        blob[len(blob) // 2] ^= 0xFF
        tmp.write_bytes(bytes(blob))
        tmp.replace(target)
        assert not store.poll()
        h = client.get("/healthz").json()
        assert h["status"] == "ok" and h["model"]["round"] == 2 and "corrupt" in h["last_error"]
        assert client.get("/model").json()["round"] == 2
        assert client.post("/plan", json={**body, "p0": p0}).json()["model"]["round"] == 2
        assert "uavfl_model_load_failures_total 1.0" in client.get("/metrics").text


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
