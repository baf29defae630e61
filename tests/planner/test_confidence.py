"""Planning at a confidence: the calibrated bound in every answer, refusal kinds, exact least P0."""

from __future__ import annotations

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
    TEST_RASTER_M,
    TrainedModels,
    calibrate_model,
    check_model_info,
    constant_calibration,
)
from uavfl.common.errors import PlanFailure
from uavfl.common.model import predict_outage
from uavfl.common.modelfile import load_model
from uavfl.planner.confidence import DEFAULT_CONFIDENCE, ConfidencePlanners
from uavfl.planner.core import Planner
from uavfl.planner.model_store import ModelStore, Served
from uavfl.planner.service import create_app
from uavfl.planner.settings import Settings


@dataclass
class Client:
    client: TestClient
    store: ModelStore

    @property
    def served(self) -> Served:
        cur = self.store.current()
        assert cur is not None
        return cur

    @property
    def planners(self) -> ConfidencePlanners:
        assert self.served.planners is not None
        return self.served.planners

    def plan(self, **body: Any) -> Any:
        return self.client.post("/plan", json=body)


def _client(model: Path, folder: Path, **settings: Any) -> Iterator[Client]:
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(model, folder / "global_model.safetensors")
    s = Settings(model=str(folder), raster_m=TEST_RASTER_M, poll_s=3600, warm_up=False, **settings)
    store = ModelStore(folder, s.raster_m, 25.0, bound_planners=s.bound_planners)
    assert store.poll()
    with TestClient(create_app(s, store=store)) as client:
        yield Client(client, store)


@pytest.fixture(scope="module")
def cal(trained: TrainedModels, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Client]:
    """The calibrated round-1 model (held-out sums as the UAVs make them)."""
    yield from _client(trained.round1, tmp_path_factory.mktemp("cal"), bound_planners=3)


@pytest.fixture(scope="module")
def plus5(trained: TrainedModels, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Client]:
    """The same weights with a calibration that says "+0.05 everywhere"."""
    d = tmp_path_factory.mktemp("plus5")
    model = calibrate_model(
        trained.uncalibrated, d / "m.safetensors", constant_calibration(10_000.0, 10_000.0, 0.05)
    )
    yield from _client(model, d / "out")


@pytest.fixture(scope="module")
def bare(trained: TrainedModels, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Client]:
    """A model trained without held-out measurements: no calibration."""
    yield from _client(trained.uncalibrated, tmp_path_factory.mktemp("bare"))


def _pairs(pl: Planner, n: int = 12, seed: int = 0) -> list[tuple[tuple[float, float], ...]]:
    """Pairs 3-8 km apart between points of low predicted outage, whose straight segment is
    not connected at their least P0 (so the search and the certificate decide)."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(200.0, 9800.0, (400, 2))
    pts = pts[pl.omap.exact(pts) < 0.3]
    out: list[tuple[tuple[float, float], ...]] = []
    for i in range(len(pts) - 1):
        a, b = (float(pts[i][0]), float(pts[i][1])), (float(pts[i + 1][0]), float(pts[i + 1][1]))
        if 3000.0 <= math.dist(a, b) <= 8000.0:
            out.append((a, b))
        if len(out) >= n:
            break
    return out


# ------------------------------------------------------------- the exact least P0 (item 2)


@pytest.mark.parametrize("confidence", [None, DEFAULT_CONFIDENCE])
def test_least_p0_is_exact_on_the_mean_and_on_the_bound(
    cal: Client, confidence: float | None
) -> None:
    ps = cal.planners
    pl = ps.get(confidence)
    checked = 0
    for a, b in _pairs(pl, 8):
        mfp = pl.min_feasible_p0(a, b)
        if mfp is None or mfp >= 0.999:
            continue
        res = ps.plan(a, b, mfp, confidence)  # exactly the reported P0: a path
        assert float(res.outage.max()) <= mfp and np.array_equal(res.waypoints[0], a)
        with pytest.raises(PlanFailure) as e:
            ps.plan(a, b, mfp - 1e-6, confidence)  # a hair below: a refusal naming the same P0
        assert e.value.min_feasible_p0 == mfp
        checked += 1
    assert checked >= 4
    # The same through the API, with the refusal's own number.
    a, b = _pairs(pl, 1, seed=3)[0]
    r = cal.plan(start=list(a), goal=list(b), p0=0.01, confidence=confidence)
    assert r.status_code == 409, r.text
    mfp = r.json()["detail"]["min_feasible_p0"]
    assert cal.plan(start=list(a), goal=list(b), p0=mfp, confidence=confidence).status_code == 200
    below = cal.plan(start=list(a), goal=list(b), p0=mfp - 1e-6, confidence=confidence)
    assert below.status_code == 409 and below.json()["detail"]["min_feasible_p0"] == mfp


# ------------------------------------------------------------- confidence off = the paper's planner


def test_confidence_null_is_the_mean_map_planner_bit_for_bit(cal: Client) -> None:
    # A planner of its own (own connectivity, caches) over the served mean map's rasters.
    ref = Planner(cal.served.planner.omap, 25.0)
    for (a, b), mode in zip(_pairs(ref, 3, seed=5), ["fast", "paper", "fast"], strict=True):
        p0 = ref.min_feasible_p0(a, b)
        assert p0 is not None
        p0 = min(0.99, p0 + 0.03)
        want = ref.plan(a, b, p0, mode=mode, seed=2, budget_s=10.0)
        body = {"start": list(a), "goal": list(b), "p0": p0, "confidence": None}
        r = cal.plan(**body, mode=mode, seed=2, time_budget_s=10.0)
        assert r.status_code == 200, r.text
        d = r.json()
        assert d["waypoints"] == want.waypoints.tolist() and d["outage"] == want.outage.tolist()
        assert d["iterations"] == want.iterations and d["max_outage"] == want.max_outage
        assert d["bound"] is None and d["max_bound"] is None and d["confidence"] is None
    # A refusal too: the same reason and least P0 as the mean planner's.
    a, b = _pairs(ref, 1, seed=9)[0]
    with pytest.raises(PlanFailure) as e:
        ref.plan(a, b, 0.02)
    r = cal.plan(start=list(a), goal=list(b), p0=0.02, confidence=None)
    d = r.json()["detail"]
    assert d["reason"] == e.value.reason and d["min_feasible_p0"] == e.value.min_feasible_p0


# ------------------------------------------------------------- answers carry the bound (item 3)


def test_default_confidence_answer_reports_outage_bound_and_expected_time(
    cal: Client, trained: TrainedModels
) -> None:
    ps = cal.planners
    a, b = _pairs(ps.get(DEFAULT_CONFIDENCE), 1, seed=11)[0]
    p0 = ps.get(DEFAULT_CONFIDENCE).min_feasible_p0(a, b)
    assert p0 is not None and p0 < 0.97
    r = cal.plan(start=list(a), goal=list(b), p0=p0 + 0.02)  # no confidence field: 0.95
    assert r.status_code == 200, r.text
    d = r.json()
    model, meta = load_model(trained.round1)
    wp = np.asarray(d["waypoints"])
    mean = predict_outage(model, wp)
    assert meta.calibration is not None
    bound = meta.calibration.bound(wp, mean, 0.95)
    assert d["confidence"] == 0.95
    assert np.allclose(d["outage"], mean, atol=1e-6) and np.allclose(d["bound"], bound, atol=1e-6)
    assert max(d["bound"]) <= p0 + 0.02 and d["max_bound"] == max(d["bound"])
    assert d["expected_outage_time_s"] == pytest.approx(5.0 * float(mean.sum()), rel=1e-5)


def test_outage_returns_the_bound_at_its_own_confidence(
    cal: Client, trained: TrainedModels
) -> None:
    pts = [[0.0, 0.0], [5000.0, 5000.0], [1234.5, 8765.4]]
    model, meta = load_model(trained.round1)
    assert meta.calibration is not None
    mean = predict_outage(model, np.array(pts))
    for conf in (0.9, 0.95, 0.99):
        body: dict[str, Any] = {"points": pts}
        if conf != 0.95:
            body["confidence"] = conf
        d = cal.client.post("/outage", json=body).json()
        assert d["confidence"] == conf
        want = meta.calibration.bound(np.array(pts), mean, conf)
        assert np.allclose(d["bound"], want, atol=1e-7) and np.allclose(d["outage"], mean)
    d = cal.client.post("/outage", json={"points": pts, "confidence": None}).json()
    assert d["bound"] is None and d["confidence"] is None
    r = cal.client.post("/outage", json={"points": pts, "confidence": 1.0})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "confidence"


def test_map_returns_the_bound_grid_when_asked(cal: Client, trained: TrainedModels) -> None:
    d = cal.client.get("/map", params={"step_m": 1000, "confidence": 0.9}).json()
    model, meta = load_model(trained.round1)
    assert meta.calibration is not None and d["confidence"] == 0.9
    gx, gy = np.meshgrid(d["xs"], d["ys"])
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    want = meta.calibration.bound(pts, predict_outage(model, pts), 0.9).reshape(10, 10)
    assert np.allclose(d["bound"], want, atol=1e-6)
    assert cal.client.get("/map", params={"step_m": 1000}).json()["bound"] is None
    r = cal.client.get("/map", params={"step_m": 1000, "confidence": 0.4})
    assert r.status_code == 422


# ------------------------------------------------------------- refusal kinds (item 1)


def test_a_pair_feasible_on_the_mean_only_says_so(cal: Client) -> None:
    ps = cal.planners
    mean, bound = ps.get(None), ps.get(DEFAULT_CONFIDENCE)
    for a, b in _pairs(mean, 12, seed=21):
        m, u = mean.min_feasible_p0(a, b), bound.min_feasible_p0(a, b)
        if m is None or u is None or u - m < 0.01:
            continue
        p0 = 0.5 * (m + u)
        r = cal.plan(start=list(a), goal=list(b), p0=p0)
        assert r.status_code == 409, r.text
        d = r.json()["detail"]
        assert d["reason"].endswith("_at_confidence"), d
        assert d["min_feasible_p0"] == u and d["min_feasible_p0_mean"] == m
        assert d["confidence"] == 0.95 and "confidence null" in d["message"]
        # Below both: the reason says it fails on the predicted outage itself.
        r = cal.plan(start=list(a), goal=list(b), p0=m - 0.005)
        d = r.json()["detail"]
        assert d["reason"] in ("infeasible", "start_in_outage", "goal_in_outage"), d
        assert d["min_feasible_p0"] == u and d["min_feasible_p0_mean"] == m
        # And with confidence null at p0 the mean's planner answers.
        ok = cal.plan(start=list(a), goal=list(b), p0=p0, confidence=None)
        assert ok.status_code == 200, ok.text
        return
    raise AssertionError("no pair whose least P0 differs between the mean and the bound")


def test_a_model_without_calibration_refuses_a_confidence_clearly(bare: Client) -> None:
    body = {"start": [1000.0, 1000.0], "goal": [1500.0, 1200.0], "p0": 0.9}
    r = bare.plan(**body)  # the default confidence 0.95
    assert r.status_code == 409
    d = r.json()["detail"]
    assert d["reason"] == "uncalibrated" and "holdout-every" in d["message"]
    assert "confidence null" in d["message"]
    r = bare.client.post("/outage", json={"points": [[1.0, 1.0]]})
    assert r.status_code == 409 and r.json()["detail"]["reason"] == "uncalibrated"
    assert bare.plan(**body, confidence=None).status_code == 200
    d = bare.client.post("/outage", json={"points": [[1.0, 1.0]], "confidence": None}).json()
    assert d["bound"] is None
    info = check_model_info(bare.client.get("/openapi.json").json(), bare.client.get("/model").text)
    assert info["calibration"] is None and info["planner"]["calibrated"] is False


# ------------------------------------------------------------- "+0.05 everywhere" (item 7)


def test_plus_005_calibration_fails_or_detours_and_keeps_every_bound_below_p0(
    plus5: Client,
) -> None:
    ps = plus5.planners
    mean = ps.get(None)
    outcomes = {"refused": 0, "detour": 0}
    for a, b in _pairs(mean, 10, seed=31):
        m = mean.min_feasible_p0(a, b)
        if m is None or m > 0.9:
            continue
        p0 = m + 0.01  # planned without confidence, with 0.01 to spare
        base = plus5.plan(start=list(a), goal=list(b), p0=p0, confidence=None)
        assert base.status_code == 200, base.text
        assert max(base.json()["outage"]) > p0 - 0.05  # it comes within 0.05 of P0
        r = plus5.plan(start=list(a), goal=list(b), p0=p0, confidence=0.95)
        if r.status_code == 409:
            d = r.json()["detail"]
            assert d["reason"].endswith("_at_confidence") and d["min_feasible_p0_mean"] == m
            assert d["min_feasible_p0"] == pytest.approx(m + 0.05, abs=1e-6)
            outcomes["refused"] += 1
            continue
        assert r.status_code == 200, r.text
        d = r.json()
        assert max(d["bound"]) <= p0
        assert np.allclose(d["bound"], np.minimum(1.0, np.asarray(d["outage"]) + 0.05))
        assert d["waypoints"] != base.json()["waypoints"]
        outcomes["detour"] += 1
    assert outcomes["refused"] + outcomes["detour"] >= 5, outcomes


# ------------------------------------------------------------- the planners' cache


def test_bound_planners_are_built_lazily_cached_and_bounded(cal: Client) -> None:
    ps = cal.planners
    assert DEFAULT_CONFIDENCE in ps.cached()  # built at load: the first request is fast
    body = {"start": [1000.0, 1000.0], "goal": [1100.0, 1000.0], "p0": 0.99}
    for c in (0.6, 0.7, 0.8, 0.9):
        assert cal.plan(**body, confidence=c).status_code in (200, 409)
    assert ps.cached() == [0.7, 0.8, 0.9]  # the LRU holds bound_planners = 3
    built = [c for c, _ in ps.builds]
    cal.plan(**body, confidence=0.9)
    assert [c for c, _ in ps.builds] == built  # a hit builds nothing
    assert cal.client.get("/model").json()["planner"]["bound_planners"] == [0.7, 0.8, 0.9]
