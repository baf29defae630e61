"""POST /outage: the model's predicted outage at given points, and its bound at a confidence."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter

from uavfl.planner.confidence import uncalibrated
from uavfl.planner.deps import StoreDep, served
from uavfl.planner.routes import Api, with_body
from uavfl.planner.schemas import Failure, OutageResponse


def router(api: Api) -> APIRouter:
    r = APIRouter(dependencies=api.secured)

    def outage(req: Any, store: StoreDep) -> OutageResponse:
        """The model's predicted outage at each point, and its upper confidence bound at
        `confidence` (null: no bound). At most max_batch points, see GET /model. 409
        `uncalibrated` for a confidence on a model without calibration."""
        cur = served(store)
        pts = np.asarray(req.points, dtype=np.float64)
        mean = cur.planner.omap.exact(pts)
        bound = None
        if req.confidence is not None:
            cal = cur.meta.calibration
            if cal is None:
                raise uncalibrated(cur.meta.version)
            bound = cal.bound(pts, mean, req.confidence).tolist()
        return OutageResponse(
            outage=mean.tolist(),
            bound=bound,
            confidence=req.confidence,
            model=cur.ref,  # type: ignore[arg-type]
        )

    r.post(
        "/outage",
        response_model=OutageResponse,
        responses={
            409: {"model": Failure, "description": "uncalibrated: the model has no bound"},
            **api.invalid,
            **api.too_large,
            **api.common,
        },
    )(with_body(outage, api.outage_request))
    return r
