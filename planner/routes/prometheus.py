"""GET /metrics: the service's Prometheus counters (planner/metrics.py)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import Response

from uavfl.planner.deps import MetricsDep
from uavfl.planner.metrics import CONTENT_TYPE_LATEST
from uavfl.planner.routes import Api


def router(api: Api) -> APIRouter:
    r = APIRouter(dependencies=api.secured)

    @r.get(
        "/metrics",
        response_class=Response,
        responses={
            200: {
                "description": "Prometheus text exposition format",
                "content": {CONTENT_TYPE_LATEST: {"schema": {"type": "string"}}},
            },
            **api.auth,
        },
    )
    def prometheus(metrics: MetricsDep) -> Response:
        """Request, plan and model-swap counters (Prometheus text format)."""
        return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)

    return r
