"""The SuperLink uavfl starts: Flower's app with its one-API middlewares scoped to their paths."""

from __future__ import annotations

import re
import sys
import warnings
from collections import Counter
from collections.abc import Iterator
from typing import Any

import pytest

from uavfl.server import superlink
from uavfl.server.superlink import PathGate, flower_and_scoped_apps, scoped_middleware

# Responses that carry the time they were made (list-runs, list-nodes) differ only in it.
_TIMESTAMP = re.compile(rb"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d+\+00:00")
_BODIES = (
    (b"", "application/protobuf"),  # a valid, empty protobuf request
    (b"\xff\x00not protobuf", "application/protobuf"),
    (b"{}", "application/json"),
)


@pytest.fixture(scope="module")
def apps() -> Iterator[tuple[Any, Any]]:
    """Flower's SuperLink app as Flower builds it, and as uavfl's SuperLink builds it."""
    yield flower_and_scoped_apps()


def _client(app: Any) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # starlette's note on its httpx-based TestClient
        from fastapi.testclient import TestClient
    return TestClient(app, raise_server_exceptions=False)


def test_the_scoped_stack_is_flowers_with_six_middlewares_gated(apps: tuple[Any, Any]) -> None:
    flower, scoped = apps
    names = [m.cls.__name__ for m in flower.user_middleware]
    assert [m.cls.__name__ for m in scoped.user_middleware] == [
        n if n in ("BaseHTTPMiddleware", "ProtobufTranslationMiddleware") else "PathGate"
        for n in names
    ]
    gated = [
        m.kwargs["middleware"].cls.__name__ for m in scoped.user_middleware if m.cls is PathGate
    ]
    assert gated == [n for n in names if n.startswith(("Control", "NodeAuth", "FleetEvent"))]
    assert len(gated) == 6


def test_every_route_answers_as_flowers_own_superlink(apps: tuple[Any, Any]) -> None:
    """Every route of all three APIs, with a valid empty body, a corrupt one and the wrong
    content type: the same status, headers and body from both apps (both start empty)."""
    flower, scoped = apps
    paths = sorted(flower.openapi()["paths"].items())
    assert len(paths) > 60
    kinds: Counter[tuple[str, int]] = Counter()
    with _client(flower) as a, _client(scoped) as b:
        for path, ops in [
            *paths,
            ("/v1/fleet/no-such-route", {"post": {}}),
            ("/nope", {"get": {}}),
        ]:
            if path.startswith("/v1/control/stream-"):
                continue  # streaming responses: below, not through TestClient
            for method in ops:
                for body, ctype in _BODIES:
                    r = [
                        c.request(method, path, content=body, headers={"content-type": ctype})
                        for c in (a, b)
                    ]
                    seen = [
                        (x.status_code, _TIMESTAMP.sub(b"T", x.content), dict(x.headers)) for x in r
                    ]
                    for s in seen:
                        s[2].pop("date", None)
                    assert seen[0] == seen[1], (method, path, ctype)
                    kinds[
                        (path.split("/")[2] if path.startswith("/v1/") else path, r[0].status_code)
                    ] += 1
    # the requests reached the handlers and middlewares on all three APIs, not just a 404
    assert kinds[("fleet", 401)] > 0  # SuperNode authentication (a Fleet-only middleware)
    assert kinds[("runtime", 401)] > 0
    assert any(k[0] == "control" and k[1] == 200 for k in kinds)
    assert any(k[0] == "control" and k[1] == 415 for k in kinds)


def test_sensitive_control_responses_keep_their_no_store_headers(apps: tuple[Any, Any]) -> None:
    _, scoped = apps
    with _client(scoped) as c:
        r = c.post(
            "/v1/control/get-login-details",
            content=b"",
            headers={"content-type": "application/protobuf"},
        )
    assert r.headers.get("cache-control") == "no-store"
    assert r.headers.get("pragma") == "no-cache"


def _layers(app: Any, method: str, path: str, monkeypatch: pytest.MonkeyPatch) -> int:
    """How many BaseHTTPMiddleware layers one request passes."""
    from starlette.middleware.base import BaseHTTPMiddleware

    calls = []
    real = BaseHTTPMiddleware.__call__

    async def counting(self: Any, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            calls.append(type(self).__name__)
        await real(self, scope, receive, send)

    with monkeypatch.context() as m:
        m.setattr(BaseHTTPMiddleware, "__call__", counting)
        with _client(app) as c:
            c.request(method, path, content=b"", headers={"content-type": "application/protobuf"})
    return len(calls)


def test_fleet_and_runtime_requests_skip_the_control_middlewares(
    apps: tuple[Any, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    flower, scoped = apps
    runtime, fleet, control = (
        ("POST", "/v1/runtime/pull-object"),
        ("POST", "/v1/fleet/pull-object"),
        ("POST", "/v1/control/list-runs"),
    )
    # (the unsigned Fleet request ends at SuperNode authentication, before the innermost one)
    assert [_layers(flower, *r, monkeypatch) for r in (runtime, fleet, control)] == [8, 7, 8]
    # error translator + protobuf; + SuperNode auth; + three Control ones (the fourth, the
    # Control event log, has no plugin here)
    assert [_layers(scoped, *r, monkeypatch) for r in (runtime, fleet, control)] == [2, 3, 5]


def test_an_event_log_middleware_runs_once_its_plugin_is_set() -> None:
    from flwr.superlink.routers.fleet.middlewares import FleetEventLogMiddleware
    from starlette.middleware import Middleware

    class State:
        fleet_event_log_plugin: object | None = None

    class App:
        state = State()

    gate = PathGate(
        lambda *a: None, Middleware(FleetEventLogMiddleware), "/v1/fleet/", "fleet_event_log_plugin"
    )
    scope = {"type": "http", "path": "/v1/fleet/pull-object", "app": App()}
    assert not gate.applies(scope)
    App.state.fleet_event_log_plugin = object()
    assert gate.applies(scope)
    assert not gate.applies({**scope, "path": "/v1/runtime/pull-object"})
    assert not gate.applies({**scope, "type": "lifespan"})


def test_an_unknown_middleware_list_is_left_as_it_is(apps: tuple[Any, Any]) -> None:
    from starlette.middleware import Middleware
    from starlette.middleware.gzip import GZipMiddleware

    flower, _ = apps
    other = [*flower.user_middleware, Middleware(GZipMiddleware)]
    assert scoped_middleware(other) is other
    assert scoped_middleware(flower.user_middleware[:-1]) == flower.user_middleware[:-1]


@pytest.mark.parametrize("version", ["1.42.0", "1.42.0.post1", "1.43.0", "1.42.1rc1"])
def test_main_scopes_the_middleware_only_under_a_tested_flower(
    version: str, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """Under a tested Flower, Flower's entry point runs in this process with the scoped list;
    under any other, Flower's own `flower-superlink` executable replaces this process."""
    import flwr.superlink.cli as superlink_cli
    import flwr.superlink.main as superlink_main

    from uavfl.common import flower_compat as fc

    seen: dict[str, Any] = {}

    def fake_flower_superlink() -> None:  # what Flower's entry point would build
        seen["argv"] = list(sys.argv)
        seen["names"] = [m.cls.__name__ for m in superlink_main._get_middleware()]

    def fake_execv(path: str, argv: list[str]) -> None:
        seen["exec"] = (path, list(argv))

    monkeypatch.setattr(fc, "installed_flower_version", lambda: version)
    monkeypatch.setattr(fc, "_warned", False)
    monkeypatch.setattr(superlink_cli, "flower_superlink", fake_flower_superlink)
    monkeypatch.setattr(superlink_main, "_get_middleware", superlink_main._get_middleware)
    monkeypatch.setattr(superlink.os, "execv", fake_execv)
    monkeypatch.setattr(sys, "argv", list(sys.argv))
    superlink.main(["--insecure", "--port", "1"])
    tested = version.startswith("1.42.0")
    if tested:
        assert seen["argv"] == ["flower-superlink", "--insecure", "--port", "1"]
        assert "PathGate" in seen["names"] and "exec" not in seen
        assert superlink.superlink_command() == superlink.SUPERLINK_CMD
    else:
        path, argv = seen["exec"]
        assert path.endswith("/flower-superlink") and argv == [path, "--insecure", "--port", "1"]
        assert "argv" not in seen  # no Flower internal ran in this process
        assert superlink.superlink_command() == (path,)
    warned = [r for r in caplog.records if r.name == "uavfl.flower"]
    assert len(warned) == (0 if tested else 1), warned  # once, though asked twice
