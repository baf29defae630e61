"""Prometheus metrics of one app instance (own CollectorRegistry, so apps and tests never clash)."""

from __future__ import annotations

import time
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

__all__ = ["CONTENT_TYPE_LATEST", "CountRequests", "Metrics"]


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter(
            "uavfl_http_requests",
            "HTTP requests by route and status",
            ["method", "route", "status"],
            registry=r,
        )
        self.latency = Histogram(
            "uavfl_http_request_duration_seconds",
            "HTTP request latency",
            ["route"],
            registry=r,
            buckets=(0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0),
        )
        self.plans = Counter(
            "uavfl_plans", "plan requests by mode and outcome", ["mode", "outcome"], registry=r
        )
        self.plan_seconds = Histogram(
            "uavfl_plan_seconds",
            "planning time of successful plans",
            ["mode"],
            registry=r,
            buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0),
        )
        self.model_round = Gauge(
            "uavfl_model_round", "round of the served model (-1: none)", registry=r
        )
        self.model_round.set(-1)
        self.model_swaps = Counter("uavfl_model_swaps", "models loaded and switched to", registry=r)
        self.model_load_failures = Counter(
            "uavfl_model_load_failures", "model files refused (corrupt, foreign)", registry=r
        )

    def render(self) -> bytes:
        return generate_latest(self.registry)


class CountRequests:
    """Outermost ASGI middleware: every HTTP response counted by method, route and status, with
    its latency, including the 401, 405 and 413 the Guard answers before any route runs.

    `route` is the matched route's path, else the request path when it is one of `routes` (the
    API's own paths: a refusal before routing still names its route), else "other"; so the
    label set stays bounded whatever paths clients send. A response is counted as its last body
    message goes out, before the client can see it complete."""

    def __init__(self, app: Any, metrics: Metrics, routes: frozenset[str]) -> None:
        self.app = app
        self.metrics = metrics
        self.routes = routes

    def _label(self, scope: Any) -> str:
        route = getattr(scope.get("route"), "path", None)
        if route:
            return str(route)
        path = scope.get("path", "")
        return path if path in self.routes else "other"

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status: int | None = None
        counted = False

        def count(code: int) -> None:
            nonlocal counted
            counted = True
            label = self._label(scope)
            self.metrics.requests.labels(scope["method"], label, str(code)).inc()
            self.metrics.latency.labels(label).observe(time.perf_counter() - t0)

        async def counting_send(msg: Any) -> None:
            nonlocal status
            if msg["type"] == "http.response.start":
                status = int(msg["status"])
            elif (
                msg["type"] == "http.response.body"
                and not msg.get("more_body", False)
                and status is not None
                and not counted
            ):
                count(status)
            await send(msg)

        try:
            await self.app(scope, receive, counting_send)
        except BaseException:
            if not counted:  # no complete response went out: the server's 500
                count(status or 500)
            raise
        if status is not None and not counted:  # a response cut short (client went away)
            count(status)
