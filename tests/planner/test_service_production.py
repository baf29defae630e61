"""The service as a production service: cost per answer, model admission, access control, limits,
raster cache, and `uavfl serve --workers 2` over HTTPS with an API key and a hot swap."""

from __future__ import annotations

import math
import shutil
import ssl
import subprocess
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from tests.planner.plannertest_support import REPO, UAVFL, TrainedModels, run_server
from uavfl.common.errors import ConfigError
from uavfl.common.model import get_weights
from uavfl.common.modelfile import load_model, save_model
from uavfl.planner.core import FREE_CACHE_SIZE, Planner
from uavfl.planner.model_store import ModelStore, check_source
from uavfl.planner.outage_map import OutageMap
from uavfl.planner.rastercache import cached_map
from uavfl.planner.service import create_app
from uavfl.planner.settings import Settings

KEY = "test-key-0123456789"


# ---------------------------------------------------------------- cost follows the answer


def test_connected_straight_pair_is_answered_without_search_or_raster(
    obstacle_map: OutageMap,
) -> None:
    pl = Planner(obstacle_map, 25.0)
    start, goal = (100.0, 100.0), (700.0, 150.0)  # 600 m, far from the obstacle
    res = pl.plan(start, goal, 0.5)
    assert res.iterations == 0 and "straight segment connected" in res.notes
    assert res.length_m == pytest.approx(math.dist(start, goal), rel=1e-12)  # the optimum
    assert res.max_step_m <= 25.0 and res.max_outage <= 0.5
    assert pl.free_cache_misses == 0  # no free mask was built: nothing scanned the map
    times = []
    for _ in range(20):
        times.append(pl.plan(start, goal, 0.5).planning_ms)
    assert float(np.median(times)) <= 5.0, times
    # Around the obstacle: a search, over one cached free mask per P0.
    around = pl.plan((200.0, 1000.0), (1800.0, 1000.0), 0.5)
    assert around.iterations > 0 and pl.free_cache_misses == 1
    pl.plan((200.0, 1000.0), (1800.0, 1010.0), 0.5)
    assert pl.free_cache_misses == 1  # same P0: the cached mask


def test_free_mask_cache_is_bounded(obstacle_map: OutageMap) -> None:
    pl = Planner(obstacle_map, 25.0)
    for k in range(FREE_CACHE_SIZE + 5):
        pl.free_mask(0.3 + 0.01 * k)
    assert len(pl._free_cache) == FREE_CACHE_SIZE
    assert pl.free_cache_misses == FREE_CACHE_SIZE + 5


# ---------------------------------------------------------------- model admission


def _write_round(src: Path, dst: Path, round_: int, scenario_sha256: str | None = None) -> None:
    model, meta = load_model(src)
    meta = replace(meta, round=round_, version="")
    if scenario_sha256 is not None:
        meta = replace(meta, scenario_sha256=scenario_sha256)
    tmp = dst.with_name(".incoming")
    save_model(tmp, get_weights(model), meta)
    tmp.replace(dst)


def test_foreign_scenario_and_older_round_are_refused(
    trained: TrainedModels, tmp_path: Path
) -> None:
    folder = tmp_path / "out"
    folder.mkdir()
    target = folder / "global_model.safetensors"
    _, meta = load_model(trained.round2)
    store = ModelStore(folder, 25.0, 25.0, scenario_sha256=meta.scenario_sha256)
    _write_round(trained.round1, target, 1, scenario_sha256="f" * 64)
    assert not store.poll() and store.current() is None
    assert "scenario" in (store.last_error or "") and "refused" in store.status_message()
    shutil.copyfile(trained.round2, folder / ".incoming")
    (folder / ".incoming").replace(target)
    assert store.poll() and store.current().meta.round == 2  # type: ignore[union-attr]
    _write_round(trained.round1, target, 1)
    assert not store.poll()
    assert "older than the served round 2" in (store.last_error or "")
    assert store.current().meta.round == 2  # type: ignore[union-attr]
    settings = Settings(model=str(folder), raster_m=25.0, poll_s=3600, warm_up=False)
    with TestClient(create_app(settings, store=store)) as client:
        h = client.get("/healthz").json()
        assert h["model"]["round"] == 2 and "older" in h["last_error"]


def test_model_path_that_cannot_appear_is_an_error(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    with pytest.raises(ConfigError, match="can never appear"):
        check_source(blocker / "runs" / "latest")
    msg = check_source(tmp_path / "not-yet")
    assert msg is not None and "waiting for a model at" in msg
    proc = subprocess.run(
        [*UAVFL, "serve", "--model", str(blocker / "x"), "--port", "0"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert proc.returncode != 0 and "can never appear" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_raster_cache_is_reused(trained: TrainedModels, tmp_path: Path) -> None:
    from uavfl.common.model import predict_outage
    from uavfl.planner.outage_map import build_map

    model, meta = load_model(trained.round1)

    def fn(xy: np.ndarray) -> np.ndarray:
        return predict_outage(model, xy)

    def build() -> OutageMap:
        return build_map(fn, meta.spec.width_m, meta.spec.length_m, 50.0)

    a, ca, hit_a = cached_map(tmp_path, "ab" * 32, 50.0, 25.0, fn, build)
    b, cb, hit_b = cached_map(tmp_path, "ab" * 32, 50.0, 25.0, fn, build)
    assert not hit_a and hit_b
    assert np.array_equal(a.upper, b.upper) and np.array_equal(ca.level, cb.level)
    assert Planner(b, 25.0, conn=cb).min_feasible_p0((500.0, 500.0), (9000.0, 9000.0)) == (
        Planner(a, 25.0, conn=ca).min_feasible_p0((500.0, 500.0), (9000.0, 9000.0))
    )


# ---------------------------------------------------------------- access control and limits


@pytest.fixture(scope="module")
def keyed(trained: TrainedModels, tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    folder = tmp_path_factory.mktemp("keyed")
    shutil.copyfile(trained.round1, folder / "global_model.safetensors")
    settings = Settings(
        model=str(folder),
        raster_m=25.0,
        poll_s=3600,
        warm_up=False,
        api_key=KEY,
        max_body_bytes=4096,
        max_batch=50,
    )
    store = ModelStore(folder, 25.0, 25.0)
    assert store.poll()
    with TestClient(create_app(settings, store=store)) as client:
        yield client


def test_api_key_is_required_except_for_health_and_pages(keyed: TestClient) -> None:
    body = {"start": [1000.0, 1000.0], "goal": [1300.0, 1000.0], "p0": 0.99}
    r = keyed.post("/plan", json=body)
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert "API key" in r.json()["detail"]["message"]
    r = keyed.post("/plan", json=body, headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 401 and "wrong" in r.json()["detail"]["message"]
    ok = {"Authorization": f"Bearer {KEY}"}
    assert keyed.post("/plan", json=body, headers=ok).status_code == 200
    for path in ("/model", "/metrics", "/map?step_m=500"):
        assert keyed.get(path).status_code == 401, path
        assert keyed.get(path, headers=ok).status_code == 200, path
    assert keyed.get("/healthz").status_code == 200
    assert keyed.get("/").status_code == 200  # the console page, which then asks for the key
    doc = keyed.get("/openapi.json").json()
    assert doc["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    assert "401" in doc["paths"]["/plan"]["post"]["responses"]


def test_body_and_batch_limits_say_what_is_wrong(keyed: TestClient) -> None:
    ok = {"Authorization": f"Bearer {KEY}", "content-type": "application/json"}
    r = keyed.post("/outage", content=b"[" + b"1," * 4000 + b"1]", headers=ok)
    assert r.status_code == 413 and r.json()["detail"]["reason"] == "body_too_large"
    assert "4096 bytes" in r.json()["detail"]["message"]

    def chunks() -> Iterator[bytes]:  # no Content-Length: counted as it streams in
        yield b'{"points": ['
        for _ in range(400):
            yield b"[1.0, 1.0],"
        yield b"[1.0, 1.0]]}"

    r = keyed.post("/outage", content=chunks(), headers=ok)
    assert r.status_code == 413, r.text
    r = keyed.post("/outage", json={"points": [[1.0, 1.0]] * 51}, headers=ok)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "points"
    assert "at most 50" in r.json()["detail"][0]["msg"]


def test_405_says_what_is_allowed_and_limits_are_in_the_schema(keyed: TestClient) -> None:
    r = keyed.delete("/plan")
    assert r.status_code == 405 and r.headers["allow"] == "POST"
    r = keyed.put("/healthz")
    assert r.status_code == 405 and r.headers["allow"] == "GET"
    r = keyed.post("/index.html")
    assert r.status_code == 405 and "GET" in r.headers["allow"]
    doc = keyed.get("/openapi.json").json()
    schemas = doc["components"]["schemas"]
    plan = schemas["PlanRequest"]["properties"]
    assert plan["start"]["items"]["maximum"] == 10_000.0
    budget = plan["time_budget_s"]["anyOf"][0]
    assert budget["maximum"] == 10.0
    assert schemas["OutageRequest"]["properties"]["points"]["maxItems"] == 50
    step = next(p for p in doc["paths"]["/map"]["get"]["parameters"] if p["name"] == "step_m")
    assert step["schema"]["minimum"] == 50.0  # 40,000 grid points over the 10 km area
    metrics = doc["paths"]["/metrics"]["get"]["responses"]["200"]["content"]
    assert list(metrics) == [
        keyed.get("/metrics", headers={"Authorization": f"Bearer {KEY}"}).headers["content-type"]
    ]
    refusal = doc["paths"]["/plan"]["post"]["responses"]
    assert refusal["409"]["content"]["application/json"]["schema"]["$ref"].endswith("/Failure")
    assert refusal["422"]["content"]["application/json"]["schema"]["$ref"].endswith(
        "/ValidationErrors"
    )


# ---------------------------------------------------------------- workers, TLS, key, hot swap


def _certs(d: Path) -> Path:
    subprocess.run(
        [str(REPO / "scripts" / "make-certs"), str(d), "1"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    return d


def test_workers_over_tls_with_key_all_swap_models(trained: TrainedModels, tmp_path: Path) -> None:
    certs = _certs(tmp_path / "certs")
    keyfile = tmp_path / "api-key"
    keyfile.write_text(KEY + "\n")
    folder = tmp_path / "OUT"
    folder.mkdir()
    shutil.copyfile(trained.round1, folder / "global_model.safetensors")
    ca = ssl.create_default_context(cafile=str(certs / "ca.crt"))
    args = ["--workers", "2", "--api-key-file", str(keyfile)]
    args += [
        "--ssl-certfile",
        str(certs / "server.pem"),
        "--ssl-keyfile",
        str(certs / "server.key"),
    ]
    with run_server(folder, tmp_path / "serve.log", *args, scheme="https", verify=ca) as srv:
        auth = {"Authorization": f"Bearer {KEY}"}
        with httpx.Client(verify=ca, timeout=10) as c:

            def rounds(want: int, deadline_s: float) -> dict[int, int]:
                """Worker pid -> served round, until both workers answered with `want`."""
                seen: dict[int, int] = {}
                deadline = time.monotonic() + deadline_s
                for _ in range(5000):
                    # A fresh connection each time, so the kernel spreads them over the workers.
                    h = httpx.get(srv.base + "/healthz", verify=ca, timeout=10).json()
                    if h["model"] is not None:
                        seen[h["worker_pid"]] = h["model"]["round"]
                    if len(seen) >= 2 and all(r == want for r in seen.values()):
                        return seen
                    if time.monotonic() > deadline:
                        break
                    time.sleep(0.02)
                raise AssertionError(f"workers {seen}, want all on round {want}: {srv.log_tail()}")

            # run_server is ready once one worker answers; the other may still be loading its
            # model (a CI run's /model got 503 there), so both are waited for before the checks
            before = rounds(1, 90)
            assert c.get(srv.base + "/model").status_code == 401
            assert c.get(srv.base + "/model", headers=auth).status_code == 200
            shutil.copyfile(trained.round2, folder / ".tmp")
            (folder / ".tmp").replace(folder / "global_model.safetensors")
            after = rounds(2, 90)
            # the same two processes serve round 2: each swapped the model itself, none was
            # restarted or replaced
            assert len(before) == 2 and set(after) == set(before), (before, after)
    assert "2 workers" in srv.log.read_text()
