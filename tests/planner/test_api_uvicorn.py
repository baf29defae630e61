"""The API over real HTTP: `uavfl serve` in a subprocess, started before any model exists."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.planner.plannertest_support import (
    BAD_PLAN,
    RAW_PLAN,
    REPO,
    TEST_RASTER_M,
    UAVFL,
    Server,
    TrainedModels,
    check_model_info,
    free_port,
    run_server,
)
from uavfl.common.model import predict_outage
from uavfl.common.modelfile import load_model
from uavfl.planner.confidence import DEFAULT_CONFIDENCE
from uavfl.planner.model_store import ModelStore


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("serve") / "OUT"  # created later, as a training run would


@pytest.fixture(scope="module")
def server(folder: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    log = tmp_path_factory.mktemp("serve-log") / "serve.log"
    with run_server(folder, log, "--max-batch", "50", wait_model=False) as srv:
        yield srv


def _wait(cond: Any, what: str, srv: Server, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}: {srv.log_tail()}")
        time.sleep(0.1)


@pytest.fixture(scope="module")
def pair(server: Server, folder: Path, trained: TrainedModels) -> dict[str, Any]:
    """Phase 1 (no model yet) -> the model appears -> a feasible cross-map query."""
    h = httpx.get(server.base + "/healthz", timeout=10)
    assert h.status_code == 503 and h.json()["status"] == "no_model"
    body = {"start": [1000.0, 1000.0], "goal": [9000.0, 9000.0], "p0": 0.5}
    r = httpx.post(server.base + "/plan", json=body, timeout=10)
    assert r.status_code == 503 and "no model loaded yet" in r.json()["detail"]["message"]
    folder.mkdir(parents=True)
    shutil.copyfile(trained.round1, folder / ".tmp")
    (folder / ".tmp").replace(folder / "global_model.safetensors")
    _wait(
        lambda: httpx.get(server.base + "/healthz", timeout=10).status_code == 200, "model", server
    )
    grid = httpx.get(server.base + "/map", params={"step_m": 250}, timeout=30).json()
    out = np.asarray(grid["outage"])
    lo = np.unravel_index(np.argmin(out[:16, :16]), (16, 16))
    hi = np.unravel_index(np.argmin(out[24:, 24:]), (16, 16))
    start = [grid["xs"][lo[1]], grid["ys"][lo[0]]]
    goal = [grid["xs"][24 + hi[1]], grid["ys"][24 + hi[0]]]
    p0 = 0.5
    r = httpx.post(server.base + "/plan", json={"start": start, "goal": goal, "p0": p0}, timeout=30)
    if r.status_code == 409:
        # The service says from which P0 on the pair works: that value must then work.
        p0 = r.json()["detail"]["min_feasible_p0"]
        assert p0 is not None, r.text
    return {"start": start, "goal": goal, "p0": p0}


def test_plan_over_http_is_verified_against_the_model(
    server: Server, pair: dict[str, Any], trained: TrainedModels
) -> None:
    r = httpx.post(server.base + "/plan", json=pair, timeout=30)
    assert r.status_code == 200, r.text
    d = r.json()
    wp = np.asarray(d["waypoints"])
    assert wp[0].tolist() == pair["start"] and wp[-1].tolist() == pair["goal"]
    assert np.hypot(*np.diff(wp, axis=0).T).max() <= 25.0
    model, meta = load_model(trained.round1)
    assert np.all(predict_outage(model, wp) <= pair["p0"])
    assert d["model"]["version"] == meta.version
    again = httpx.post(server.base + "/plan", json=pair, timeout=30).json()
    assert again["waypoints"] == d["waypoints"]


def test_confidence_over_http_bound_refusals_and_exact_least_p0(
    server: Server, pair: dict[str, Any], trained: TrainedModels
) -> None:
    b = server.base
    d = httpx.post(b + "/plan", json=pair, timeout=30).json()  # default confidence 0.95
    model, meta = load_model(trained.round1)
    assert meta.calibration is not None and d["confidence"] == 0.95
    wp = np.asarray(d["waypoints"])
    mean = predict_outage(model, wp)
    assert np.allclose(d["bound"], meta.calibration.bound(wp, mean, 0.95), atol=1e-6)
    assert max(d["bound"]) <= pair["p0"]
    assert d["expected_outage_time_s"] == pytest.approx(5.0 * float(mean.sum()), rel=1e-5)
    off = httpx.post(b + "/plan", json={**pair, "confidence": None}, timeout=30).json()
    assert off["confidence"] is None and off["bound"] is None
    # The refusal's least P0 is exact: at it a path, a hair below a refusal, at both levels.
    for conf in (0.95, None):
        body = {**pair, "p0": 0.02, "confidence": conf}
        r = httpx.post(b + "/plan", json=body, timeout=30)
        assert r.status_code == 409, r.text
        det = r.json()["detail"]
        mfp = det["min_feasible_p0"]
        assert det["confidence"] == conf and det["min_feasible_p0_mean"] <= mfp
        ok = httpx.post(b + "/plan", json={**body, "p0": mfp}, timeout=30)
        assert ok.status_code == 200, ok.text
        no = httpx.post(b + "/plan", json={**body, "p0": mfp - 1e-6}, timeout=30)
        assert no.status_code == 409 and no.json()["detail"]["min_feasible_p0"] == mfp
    o = httpx.post(b + "/outage", json={"points": [pair["start"]], "confidence": 0.99}, timeout=10)
    assert o.json()["bound"][0] >= o.json()["outage"][0] and o.json()["confidence"] == 0.99


def test_outage_map_model_metrics_docs_over_http(server: Server, pair: dict[str, Any]) -> None:
    b = server.base
    o = httpx.post(b + "/outage", json={"points": [pair["start"], pair["goal"]]}, timeout=10).json()
    assert len(o["outage"]) == 2 and max(o["outage"]) <= pair["p0"]
    m = httpx.get(b + "/map", params={"step_m": 1000}, timeout=10).json()
    assert len(m["outage"]) == 10 and len(m["outage"][0]) == 10
    png = httpx.get(b + "/map", params={"step_m": 500, "format": "png"}, timeout=30)
    assert png.content.startswith(b"\x89PNG")
    doc = httpx.get(b + "/openapi.json", timeout=10).json()
    info = check_model_info(doc, httpx.get(b + "/model", timeout=10).text)
    assert info["round"] == 1 and info["scenario_name"] and info["planner"]["max_batch"] == 50
    text = httpx.get(b + "/metrics", timeout=10).text
    assert 'route="/plan",status="200"' in text and "uavfl_plans_total" in text
    assert httpx.get(b + "/docs", timeout=10).status_code == 200


def test_request_map_is_the_services_map_and_errors_are_one_line(
    server: Server, pair: dict[str, Any]
) -> None:
    """`uavfl demo` draws the service's GET /map through request_map."""
    from uavfl.common.errors import ConfigError, UavflError
    from uavfl.planner.remote import request_map

    grid = request_map(server.base, 1000.0)
    assert grid == httpx.get(server.base + "/map", params={"step_m": 1000}, timeout=10).json()
    assert np.asarray(grid["outage"]).shape == (10, 10) and grid["model"]["round"] == 1
    with pytest.raises(ConfigError, match="step_m"):
        request_map(server.base, 0.5)  # a grid far above the service's point limit: 422
    with pytest.raises(UavflError, match="cannot reach the planning service"):
        request_map(f"http://127.0.0.1:{free_port()}", 1000.0)


@pytest.mark.parametrize(("body", "field"), BAD_PLAN)
def test_bad_plan_bodies_over_http(
    server: Server, pair: dict[str, Any], body: dict[str, Any], field: str
) -> None:
    r = httpx.post(server.base + "/plan", json=body, timeout=10)
    assert r.status_code == 422, r.text
    assert any(
        e["field"] == field or e["field"].startswith(field + ".") for e in r.json()["detail"]
    )


@pytest.mark.parametrize(("raw", "field"), RAW_PLAN)
def test_raw_bodies_over_http(server: Server, pair: dict[str, Any], raw: str, field: str) -> None:
    r = httpx.post(
        server.base + "/plan", content=raw, headers={"content-type": "application/json"}, timeout=10
    )
    assert r.status_code == 422, r.text
    assert not field or field in [e["field"] for e in r.json()["detail"]]


def test_other_bad_inputs_over_http(server: Server, pair: dict[str, Any]) -> None:
    b = server.base
    big = httpx.post(b + "/outage", json={"points": [[1.0, 1.0]] * 51}, timeout=10)
    assert big.status_code == 422 and big.json()["detail"][0]["field"] == "points"
    out = httpx.post(b + "/outage", json={"points": [[1.0, 1.0e6]]}, timeout=10)
    assert out.status_code == 422 and out.json()["detail"][0]["field"] == "points.0.1"
    far = httpx.post(b + "/plan", json={**pair, "goal": [-5.0, 3.0]}, timeout=10)
    assert far.status_code == 422 and far.json()["detail"][0]["field"] == "goal.0"
    assert httpx.get(b + "/map", params={"step_m": "-1"}, timeout=10).status_code == 422
    text = httpx.get(b + "/metrics", timeout=10).text
    assert 'status="500"' not in text


def test_cli_plan_against_the_service(server: Server, pair: dict[str, Any]) -> None:
    base = [*UAVFL, "plan", "--url", server.base]
    q = [
        "--start",
        *map(str, pair["start"]),
        "--goal",
        *map(str, pair["goal"]),
        "--p0",
        str(pair["p0"]),
    ]
    r = subprocess.run(base + q, capture_output=True, text=True, timeout=120, cwd=REPO, check=False)
    assert r.returncode == 0, r.stderr
    assert "length" in r.stdout and "flight time" in r.stdout and "max predicted outage" in r.stdout
    assert "confidence" in r.stdout and "max bound" in r.stdout and "bound" in r.stdout
    assert "expected outage time" in r.stdout
    off = subprocess.run(
        [*base, *q, "--confidence", "off", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
        check=False,
    )
    assert off.returncode == 0 and json.loads(off.stdout)["confidence"] is None, off.stderr
    c99 = subprocess.run(
        [*base, *q[:-1], "0.999", "--confidence", "0.99", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
        check=False,
    )
    assert c99.returncode in (0, 2), c99.stderr  # a path, or a refusal at that confidence
    if c99.returncode == 0:
        assert json.loads(c99.stdout)["confidence"] == 0.99
    else:
        assert "confidence 0.99" in c99.stderr and "Traceback" not in c99.stderr
    worse = subprocess.run(
        [*base, *q, "--confidence", "1"], capture_output=True, text=True, timeout=60, check=False
    )
    assert worse.returncode == 2 and "--confidence" in worse.stderr
    j = subprocess.run(
        base + q + ["--json"], capture_output=True, text=True, timeout=120, cwd=REPO, check=False
    )

    assert j.returncode == 0 and json.loads(j.stdout)["max_step_m"] <= 25.0
    bad = subprocess.run(
        base + ["--start", "1", "1", "--goal", "2", "2", "--p0", "1.5"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
        check=False,
    )
    assert bad.returncode == 2 and "p0" in bad.stderr and "Traceback" not in bad.stderr
    dead = subprocess.run(
        [
            *UAVFL,
            "plan",
            "--url",
            f"http://127.0.0.1:{free_port()}",
            *q,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
        check=False,
    )
    assert dead.returncode == 2 and "cannot reach" in dead.stderr and "Traceback" not in dead.stderr


def _min_p0(model: Path, start: list[float], goal: list[float]) -> float:
    """The least P0 for the pair as a service serving `model` computes it (the requests'
    default confidence)."""
    store = ModelStore(model, TEST_RASTER_M, 25.0)
    assert store.poll()
    cur = store.current()
    assert cur is not None and cur.planners is not None
    p = cur.planners.get(DEFAULT_CONFIDENCE).min_feasible_p0(tuple(start), tuple(goal))
    assert p is not None
    return p


def test_model_swap_while_requests_run(
    pair: dict[str, Any], trained: TrainedModels, tmp_path: Path
) -> None:
    """Atomically replace the served file during a stream of requests: none may fail, and every
    request sent once the swap is visible is answered by the new round. Own server and folder,
    so the module's server stays on round 1 whatever the test order."""
    folder = tmp_path / "OUT"
    folder.mkdir()
    shutil.copyfile(trained.round1, folder / "global_model.safetensors")
    _, meta1 = load_model(trained.round1)
    _, meta2 = load_model(trained.round2)
    # A P0 at which both models join the pair: every answer must be a 200 naming its model.
    p0 = min(
        0.999,
        max(_min_p0(m, pair["start"], pair["goal"]) for m in (trained.round1, trained.round2))
        + 0.01,
    )
    body = {**pair, "p0": p0, "time_budget_s": 10.0}
    # (sent, done, status, model version)
    results: list[tuple[float, float, int, str | None]] = []
    errors: list[str] = []
    stop = threading.Event()

    with run_server(folder, tmp_path / "serve.log") as srv:

        def hammer() -> None:
            with httpx.Client(timeout=30) as c:
                while not stop.is_set() and len(results) < 2000:
                    t0 = time.monotonic()
                    try:
                        r = c.post(srv.base + "/plan", json=body)
                        version = r.json().get("model", {}).get("version")
                        results.append((t0, time.monotonic(), r.status_code, version))
                    except (httpx.HTTPError, ValueError) as err:
                        errors.append(repr(err))

        def version() -> str:
            return str(httpx.get(srv.base + "/model", timeout=10).json()["version"])

        threads = [threading.Thread(target=hammer) for _ in range(2)]
        for t in threads:
            t.start()
        try:
            _wait(lambda: len(results) >= 2 or bool(errors), "answers before the swap", srv)
            t_swap = time.monotonic()
            shutil.copyfile(trained.round2, folder / ".tmp")
            (folder / ".tmp").replace(folder / "global_model.safetensors")
            _wait(lambda: version() == meta2.version, "swap", srv)
            t_seen = time.monotonic()
            _wait(
                lambda: sum(s > t_seen for s, *_ in results) >= 4 or bool(errors),
                "answers after the swap",
                srv,
            )
        finally:
            stop.set()
            for t in threads:
                t.join(timeout=60)
        assert not errors, errors[:3]
        assert all(code == 200 for _, _, code, _ in results), results[:5]
        before = [v for _, done, _, v in results if done < t_swap]
        after = [v for sent, _, _, v in results if sent > t_seen]
        assert before and set(before) == {meta1.version}, before
        assert len(after) >= 4 and set(after) == {meta2.version}, after
        assert {v for *_, v in results} <= {meta1.version, meta2.version}
        # A corrupt newer file is refused; round 2 keeps serving.
        blob = bytearray((folder / "global_model.safetensors").read_bytes())
        blob[-100] ^= 0xFF
        (folder / ".tmp").write_bytes(bytes(blob))
        (folder / ".tmp").replace(folder / "global_model.safetensors")
        _wait(
            lambda: httpx.get(srv.base + "/healthz", timeout=10).json()["last_error"],
            "refusal",
            srv,
        )
        h = httpx.get(srv.base + "/healthz", timeout=10).json()
        assert h["status"] == "ok" and h["model"]["round"] == 2
        r = httpx.post(srv.base + "/plan", json=body, timeout=30)
        assert r.status_code == 200 and r.json()["model"]["version"] == meta2.version, r.text
        assert srv.proc.poll() is None
