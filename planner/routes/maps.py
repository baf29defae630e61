"""GET /map: the predicted outage on a regular grid of cell centres, as JSON or a PNG picture."""

from __future__ import annotations

import json
from typing import Any, Literal

import numpy as np
from fastapi import APIRouter, Query
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response

from uavfl.planner.deps import StoreDep, served
from uavfl.planner.outage_map import OutageMap
from uavfl.planner.render import outage_png
from uavfl.planner.routes import Api
from uavfl.planner.schemas import MapResponse, grid_size


def router(api: Api) -> APIRouter:
    r = APIRouter(dependencies=api.secured)
    step_min, max_points = api.min_map_step_m, api.max_map_points

    @r.get(
        "/map",
        response_model=MapResponse,
        responses={
            200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}}},
            **api.invalid,
            **api.common,
        },
    )
    def outage_map(
        store: StoreDep,
        step_m: float = Query(
            100.0,
            ge=step_min,
            allow_inf_nan=False,
            description=f"grid spacing in metres; at least {step_min:g} "
            f"(at most {max_points} grid points)",
        ),
        format: Literal["json", "png"] = Query("json"),
        confidence: float | None = Query(
            None,
            gt=0.5,
            lt=1.0,
            allow_inf_nan=False,
            description="also return the bound at this confidence (JSON only; null when the "
            "model has no calibration); omitted: no bound",
        ),
    ) -> Any:
        """The predicted outage on a regular grid of cell centres (JSON, or a PNG picture)."""
        cur = served(store)
        om = cur.planner.omap
        xs, ys, pts = grid_points(om, step_m, max_points)
        flat = om.exact(pts)
        grid = flat.reshape(len(ys), len(xs))
        if format == "png":
            return Response(outage_png(grid, om.width_m, om.length_m, cur), media_type="image/png")
        cal = cur.meta.calibration
        bound = None
        if confidence is not None and cal is not None:
            bound = cal.bound(pts, flat, confidence).reshape(grid.shape).tolist()
        # Straight to JSON (the MapResponse schema documents it): validating 40,000 floats
        # through the model class again would cost more than evaluating them.
        body = {
            "step_m": step_m,
            "xs": xs.tolist(),
            "ys": ys.tolist(),
            "outage": grid.tolist(),
            "bound": bound,
            "confidence": confidence if bound is not None else None,
            "model": cur.ref,
        }
        return Response(json.dumps(body, allow_nan=False), media_type="application/json")

    return r


def grid_points(
    om: OutageMap, step_m: float, max_points: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The grid's cell-centre columns xs, rows ys and its points (row by row) over the model's
    area; 422 on step_m when that area has more than max_points cells at this step (the query's
    own limit is the service scenario's area, which a model may exceed)."""
    n = grid_size(om.width_m, om.length_m, step_m)
    if n > max_points:
        raise RequestValidationError(
            [
                {
                    "type": "value_error",
                    "loc": ("query", "step_m"),
                    "msg": f"step_m = {step_m:g} gives {n} points; the limit is "
                    f"{max_points}: use a larger step_m",
                }
            ]
        )
    nx = max(1, int(np.ceil(om.width_m / step_m)))
    ny = max(1, int(np.ceil(om.length_m / step_m)))
    xs = np.minimum((np.arange(nx) + 0.5) * step_m, om.width_m)
    ys = np.minimum((np.arange(ny) + 0.5) * step_m, om.length_m)
    gx, gy = np.meshgrid(xs, ys)
    return xs, ys, np.column_stack([gx.ravel(), gy.ravel()])
