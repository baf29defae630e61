"""/metrics counts every response: those the routes give and the 401/405/413/422 given before a
route runs, in-process (TestClient) and over real HTTP (`uavfl serve`)."""

from __future__ import annotations

import shutil
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from tests.planner.plannertest_support import TrainedModels, run_server
from uavfl.planner.model_store import ModelStore
from uavfl.planner.service import create_app
from uavfl.planner.settings import Settings

KEY = "metrics-key-0123456789"
AUTH = {"Authorization": f"Bearer {KEY}"}
MAX_BODY = 4096
JSON = {"content-type": "application/json"}

Key = tuple[str, str, str]  # method, route, status


def _streamed() -> Iterator[bytes]:
    """A body over MAX_BODY without Content-Length: refused while it streams in."""
    yield b'{"points": ['
    for _ in range(400):
        yield b"[1.0, 1.0],"
    yield b"[1.0, 1.0]]}"


# (method, path, request kwargs, expected status, expected route label)
CASES: list[tuple[str, str, dict[str, Any], int, str]] = [
    ("POST", "/plan", {"json": {"p0": 0.5}}, 401, "/plan"),  # no key
    ("POST", "/plan", {"json": {}, "headers": {"Authorization": "Bearer wrong"}}, 401, "/plan"),
    ("GET", "/metrics", {}, 401, "/metrics"),
    ("DELETE", "/plan", {"headers": AUTH}, 405, "/plan"),
    ("PUT", "/healthz", {}, 405, "/healthz"),
    (
        "POST",
        "/outage",
        {"content": b"[" + b"1," * 3000 + b"1]", "headers": AUTH | JSON},
        413,
        "/outage",
    ),
    ("POST", "/outage", {"content": _streamed, "headers": AUTH | JSON}, 413, "/outage"),
    ("POST", "/plan", {"json": {"p0": 2.0}, "headers": AUTH}, 422, "/plan"),
    ("POST", "/plan", {"content": b"{", "headers": AUTH | JSON}, 422, "/plan"),
    ("GET", "/map?step_m=1", {"headers": AUTH}, 422, "/map"),
    ("GET", "/no-such-page", {}, 404, "other"),
    ("GET", "/healthz", {}, 200, "/healthz"),
    # a connected straight pair at a P0 near 1: answered by the route
    (
        "POST",
        "/plan",
        {
            "json": {"start": [5000.0, 5000.0], "goal": [5300.0, 5000.0], "p0": 0.99},
            "headers": AUTH,
        },
        200,
        "/plan",
    ),
]


def _counts(text: str) -> tuple[Counter[Key], Counter[str]]:
    """(requests by method/route/status, latency observations by route) from /metrics."""
    requests: Counter[Key] = Counter()
    latency: Counter[str] = Counter()
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            if s.name == "uavfl_http_requests_total":
                requests[(s.labels["method"], s.labels["route"], s.labels["status"])] += int(
                    s.value
                )
            elif s.name == "uavfl_http_request_duration_seconds_count":
                latency[s.labels["route"]] += int(s.value)
    return requests, latency


def _check_every_response_counted(
    send: Callable[[str, str, dict[str, Any]], int], metrics: Callable[[], str]
) -> None:
    before, lat_before = _counts(metrics())
    expected: Counter[Key] = Counter({("GET", "/metrics", "200"): 1})  # the read just above
    for method, path, kw, status, route in CASES:
        kw = {k: (v() if callable(v) else v) for k, v in kw.items()}
        got = send(method, path, kw)
        assert got == status, (method, path, got)
        expected[(method, route, str(status))] += 1
    after, lat_after = _counts(metrics())
    assert after - before == expected
    by_route: Counter[str] = Counter()
    for (_, route, _), n in expected.items():
        by_route[route] += n
    assert lat_after - lat_before == by_route  # one latency observation per response


@pytest.fixture(scope="module")
def model_folder(trained: TrainedModels, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("metrics")
    shutil.copyfile(trained.round1, folder / "global_model.safetensors")
    return folder


def test_every_response_is_counted_in_process(model_folder: Path) -> None:
    settings = Settings(
        model=str(model_folder),
        raster_m=25.0,
        poll_s=3600,
        warm_up=False,
        api_key=KEY,
        max_body_bytes=MAX_BODY,
    )
    store = ModelStore(model_folder, 25.0, 25.0)
    assert store.poll()
    with TestClient(create_app(settings, store=store)) as client:

        def send(method: str, path: str, kw: dict[str, Any]) -> int:
            return client.request(method, path, **kw).status_code

        _check_every_response_counted(send, lambda: client.get("/metrics", headers=AUTH).text)


def test_every_response_is_counted_over_http(model_folder: Path, tmp_path: Path) -> None:
    extra = ("--max-body-bytes", str(MAX_BODY))
    with (
        run_server(
            model_folder, tmp_path / "serve.log", *extra, env_extra={"UAVFL_API_KEY": KEY}
        ) as srv,
        httpx.Client(base_url=srv.base, timeout=30) as client,
    ):

        def send(method: str, path: str, kw: dict[str, Any]) -> int:
            return client.request(method, path, **kw).status_code

        _check_every_response_counted(send, lambda: client.get("/metrics", headers=AUTH).text)
