"""Prometheus metrics of one app instance (own CollectorRegistry, so apps and tests never clash)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

__all__ = ["CONTENT_TYPE_LATEST", "Metrics"]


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
