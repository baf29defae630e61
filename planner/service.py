"""The FastAPI app: thin routes over the model store and the planner; failures are clear 4xx/503."""

from __future__ import annotations

import io
import logging
import math
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any, Literal

import numpy as np
from fastapi import FastAPI, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi.staticfiles import StaticFiles

from uavfl.common.errors import ModelUnavailable
from uavfl.common.scenario import load_scenario
from uavfl.planner.core import PlanFailure
from uavfl.planner.metrics import CONTENT_TYPE_LATEST, Metrics
from uavfl.planner.model_store import ModelStore, Served
from uavfl.planner.schemas import (
    Failure,
    Health,
    MapResponse,
    OutageRequest,
    OutageResponse,
    PlanRequest,
    PlanResponse,
)
from uavfl.planner.settings import Settings

log = logging.getLogger("uavfl.planner")
STATIC_DIR = Path(__file__).parent / "static"


def _field_error(field: str, msg: str, kind: str = "value_error") -> RequestValidationError:
    return RequestValidationError([{"type": kind, "loc": ("body", field), "msg": msg}])


def _clean_errors(errors: Any) -> list[dict[str, Any]]:
    # The default handler echoes the input back, which breaks on NaN/inf (not JSON): name the
    # field and say why, nothing else.
    out = []
    for e in errors:
        loc = [x if isinstance(x, int | str) else str(x) for x in e.get("loc", ())]
        field = (
            ".".join(str(x) for x in loc[1:])
            if loc and loc[0] in ("body", "query")
            else ".".join(map(str, loc))
        )
        out.append(
            {
                "loc": loc,
                "field": field,
                "msg": str(e.get("msg", "")),
                "type": str(e.get("type", "")),
            }
        )
    return out


def create_app(settings: Settings | None = None, store: ModelStore | None = None) -> FastAPI:
    settings = settings or Settings()
    import torch

    # Requests evaluate a few hundred points each, from several threads at once: one torch thread
    # per call avoids every call waiting on a shared pool (measured: 2-point p99 48 ms -> 2 ms).
    torch.set_num_threads(settings.torch_threads)
    scn = load_scenario(settings.scenario or None)
    metrics = Metrics()
    if store is None:
        store = ModelStore(settings.model, settings.raster_m, scn.step_m, scn.sha256, metrics)
    elif store.metrics is None:
        store.metrics = metrics
    if store.current() is not None:
        metrics.model_round.set(store.current().meta.round)  # type: ignore[union-attr]

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        store.start(settings.poll_s, warm=settings.warm_up)
        try:
            yield
        finally:
            store.stop()

    app = FastAPI(
        title="uavfl planner",
        description="Connectivity-aware RRT* paths for cellular UAVs over the learned outage map.",
        version="0.1.0",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.store = store
    app.state.metrics = metrics

    def served() -> Served:
        cur = store.current()
        if cur is None:
            raise ModelUnavailable(store.status_message())
        return cur

    @app.exception_handler(ModelUnavailable)
    async def _no_model(_: Request, exc: ModelUnavailable) -> JSONResponse:
        return JSONResponse(
            status_code=503, content={"detail": {"reason": "no_model", "message": str(exc)}}
        )

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": _clean_errors(exc.errors())})

    @app.exception_handler(PlanFailure)
    async def _failure(_: Request, exc: PlanFailure) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": exc.to_dict()})

    @app.middleware("http")
    async def _count(request: Request, call_next: Any) -> Response:
        t0 = time.perf_counter()
        response = await call_next(request)
        route = request.scope.get("route")
        label = getattr(route, "path", None) or "other"
        metrics.requests.labels(request.method, label, str(response.status_code)).inc()
        metrics.latency.labels(label).observe(time.perf_counter() - t0)
        return response

    @app.post(
        "/plan",
        response_model=PlanResponse,
        responses={422: {"model": Failure, "description": "infeasible request or invalid input"}},
    )
    def plan(req: PlanRequest) -> PlanResponse:
        """A shortest connected path: every waypoint's outage <= p0, every step <= v_max * delta."""
        cur = served()
        budget = settings.default_budget_s if req.time_budget_s is None else req.time_budget_s
        if budget > settings.max_budget_s:
            raise _field_error(
                "time_budget_s",
                f"must be at most {settings.max_budget_s:g} s (the cap), got {budget:g}",
            )
        try:
            res = cur.planner.plan(
                (req.start[0], req.start[1]),
                (req.goal[0], req.goal[1]),
                req.p0,
                mode=req.mode,
                seed=req.seed,
                budget_s=budget,
            )
        except PlanFailure as err:
            metrics.plans.labels(req.mode, err.reason).inc()
            raise
        metrics.plans.labels(req.mode, "ok").inc()
        metrics.plan_seconds.labels(req.mode).observe(res.planning_ms / 1e3)
        return PlanResponse(
            waypoints=res.waypoints.tolist(),
            length_m=res.length_m,
            flight_time_s=res.length_m / scn.v_max_mps,
            outage=res.outage.tolist(),
            max_outage=res.max_outage,
            max_step_m=res.max_step_m,
            mode=res.mode,
            iterations=res.iterations,
            planning_ms=res.planning_ms,
            model=cur.ref,  # type: ignore[arg-type]
        )

    @app.post("/outage", response_model=OutageResponse, responses={422: {"model": Failure}})
    def outage(req: OutageRequest) -> OutageResponse:
        """The model's predicted outage at each point."""
        cur = served()
        if len(req.points) > settings.max_batch:
            raise _field_error(
                "points",
                f"at most {settings.max_batch} points per request, got {len(req.points)}",
                "too_long",
            )
        pts = np.asarray(req.points, dtype=np.float64)
        inside = cur.planner.omap.contains(pts)
        if not inside.all():
            i = int(np.argmin(inside))
            om = cur.planner.omap
            raise PlanFailure(
                "out_of_area",
                f"points[{i}] ({pts[i, 0]:g}, {pts[i, 1]:g}) is outside the area "
                f"[0, {om.width_m:g}] x [0, {om.length_m:g}] m",
            )
        return OutageResponse(outage=cur.planner.omap.exact(pts).tolist(), model=cur.ref)  # type: ignore[arg-type]

    @app.get("/map", response_model=MapResponse, responses={200: {"content": {"image/png": {}}}})
    def outage_map(
        step_m: float = Query(
            100.0, gt=0, allow_inf_nan=False, description="grid spacing in metres"
        ),
        format: Literal["json", "png"] = Query("json"),
    ) -> Any:
        """The predicted outage on a regular grid of cell centres (JSON, or a PNG picture)."""
        cur = served()
        om = cur.planner.omap
        n_est = max(1.0, om.width_m / step_m) * max(1.0, om.length_m / step_m)
        nx = ny = 0
        if math.isfinite(n_est) and n_est <= 4.0 * settings.max_map_points:
            nx = max(1, math.ceil(om.width_m / step_m))
            ny = max(1, math.ceil(om.length_m / step_m))
        if nx * ny == 0 or nx * ny > settings.max_map_points:
            raise RequestValidationError(
                [
                    {
                        "type": "value_error",
                        "loc": ("query", "step_m"),
                        "msg": f"step_m = {step_m:g} gives {n_est:.3g} points; the limit is "
                        f"{settings.max_map_points}: use a larger step_m",
                    }
                ]
            )
        xs = np.minimum((np.arange(nx) + 0.5) * step_m, om.width_m)
        ys = np.minimum((np.arange(ny) + 0.5) * step_m, om.length_m)
        gx, gy = np.meshgrid(xs, ys)
        grid = om.exact(np.column_stack([gx.ravel(), gy.ravel()])).reshape(ny, nx)
        if format == "png":
            return Response(_png(grid, om.width_m, om.length_m, cur), media_type="image/png")
        return MapResponse(
            step_m=step_m,
            xs=xs.tolist(),
            ys=ys.tolist(),
            outage=grid.tolist(),
            model=cur.ref,  # type: ignore[arg-type]
        )

    @app.get("/model")
    def model_info() -> dict[str, Any]:
        """Metadata of the served model (version, round, scenario, training metrics)."""
        cur = served()
        out = cur.meta.to_dict()
        out.update(
            path=str(cur.path),
            loaded_at=cur.loaded_at,
            scenario_matches=cur.meta.scenario_sha256 == scn.sha256,
            planner={
                "step_m": scn.step_m,
                "v_max_mps": scn.v_max_mps,
                "raster_m": settings.raster_m,
                "default_budget_s": settings.default_budget_s,
                "max_budget_s": settings.max_budget_s,
                "max_batch": settings.max_batch,
            },
        )
        return out

    @app.get("/healthz", response_model=Health, responses={503: {"model": Health}})
    def healthz() -> JSONResponse:
        cur = store.current()
        body = Health(
            status="ok" if cur else "no_model",
            message=store.status_message(),
            model=cur.ref if cur else None,  # type: ignore[arg-type]
            last_error=store.last_error,
        )
        return JSONResponse(status_code=200 if cur else 503, content=body.model_dump())

    @app.get("/metrics")
    def prometheus() -> Response:
        return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)

    # The console helper's pages; mounted last so every API route above wins.
    if STATIC_DIR.is_dir():
        app.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="static")
    return app


def _png(grid: np.ndarray, width: float, length: float, cur: Served) -> bytes:
    from matplotlib.figure import Figure  # Agg canvas, no pyplot state: safe across threads

    fig = Figure(figsize=(6, 5), dpi=100)
    ax = fig.add_subplot()
    im = ax.imshow(
        grid, origin="lower", extent=(0, width, 0, length), vmin=0, vmax=1, cmap="viridis_r"
    )
    fig.colorbar(im, ax=ax, label="predicted outage")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"model {cur.meta.version} (round {cur.meta.round})")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
