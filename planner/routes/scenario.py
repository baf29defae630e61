"""GET /scenario: the served model's scenario for the console (planner/scenario_view.py)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import Response

from uavfl.planner.deps import ServedDep
from uavfl.planner.routes import Api
from uavfl.planner.scenario_view import ScenarioView, accepts_gzip
from uavfl.planner.schemas import ScenarioResponse


def router(api: Api, view: ScenarioView) -> APIRouter:
    """The route over `view`, which builds each scenario's body once for this app."""
    r = APIRouter(dependencies=api.secured)

    @r.get("/scenario", response_model=ScenarioResponse, responses=api.common)
    def scenario(request: Request, cur: ServedDep) -> Response:
        """The served model's scenario: name, sha256, area and its buildings' footprints and
        heights as columns (none for a world without buildings); gzip when accepted."""
        raw, packed = view.body(cur)
        headers = {"Vary": "Accept-Encoding"}
        if accepts_gzip(request.headers.get("accept-encoding", "")):
            headers["Content-Encoding"] = "gzip"
            return Response(packed, media_type="application/json", headers=headers)
        return Response(raw, media_type="application/json", headers=headers)

    return r
