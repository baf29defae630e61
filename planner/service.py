"""The FastAPI app: thin routes over the model store and the planner; failures are clear 4xx/503.

Planning honours a `confidence` (default 0.95): every waypoint's calibrated upper bound on the
outage (learned from held-out UAV measurements) must be <= P0; `confidence: null` plans on the
predicted outage alone (the paper's planner). Answers carry per waypoint the predicted outage and
its bound, and the expected outage time (sum of predicted outage x delta).

Statuses: 200 an answer; 409 a refusal that is an answer (no path at this P0 and confidence on
the served model, or not within the time budget: `reason` says why - on the predicted outage
itself, or `..._at_confidence` only on the bound - and `min_feasible_p0` from which P0 on, exactly;
`uncalibrated`: the model has no bound, send confidence null); 422 a request that does not match
the schema (every limit is in the OpenAPI document); 401 no or wrong API key (when one is set);
413 body too large; 503 no model yet.

One module (~400 lines) because it is one thing, the app: `create_app` builds the routes as
closures over one settings object, model store and metrics, and each route is a few lines over
code that lives elsewhere (planner/core.py, model_store.py, render.py, schemas.py, the error
handlers in http_errors.py); splitting the routes into modules would pass that state around.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any, Literal

import numpy as np
from fastapi import Depends, FastAPI, Query
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi.routing import APIRoute
from fastapi.security import HTTPBearer
from fastapi.staticfiles import StaticFiles

from uavfl.common.errors import ModelUnavailable
from uavfl.common.scenario import load_scenario
from uavfl.planner.confidence import uncalibrated
from uavfl.planner.core import PlanFailure
from uavfl.planner.guard import Guard
from uavfl.planner.http_errors import add_error_handlers
from uavfl.planner.metrics import CONTENT_TYPE_LATEST, CountRequests, Metrics
from uavfl.planner.model_store import ModelStore, Served
from uavfl.planner.rastercache import default_cache_dir
from uavfl.planner.render import outage_png
from uavfl.planner.scenario_view import add_scenario_route
from uavfl.planner.schemas import (
    DEFAULT_CONFIDENCE,
    Failure,
    Health,
    MapResponse,
    OutageResponse,
    PlanResponse,
    Problem,
    ValidationErrors,
    grid_size,
    min_map_step,
    request_models,
)
from uavfl.planner.settings import Settings

log = logging.getLogger("uavfl.planner")
STATIC_DIR = Path(__file__).parent / "static"
# Routes anyone may call with a key set: the health probe (no data in it). The console pages
# and the API's own documentation are public too; everything else needs the key.
PUBLIC_API = frozenset({"/healthz"})
DOCS = ("/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc")


def create_app(settings: Settings | None = None, store: ModelStore | None = None) -> FastAPI:
    settings = settings or Settings()
    import torch

    # Requests evaluate a few hundred points each, from several threads at once: one torch thread
    # per call avoids every call waiting on a shared pool (measured: 2-point p99 48 ms -> 2 ms).
    torch.set_num_threads(settings.torch_threads)
    scn = load_scenario(settings.scenario or None)
    metrics = Metrics()
    if store is None:
        cache = Path(settings.cache) if settings.cache else default_cache_dir()
        store = ModelStore(
            settings.model,
            settings.raster_m,
            scn.step_m,
            scn.sha256,
            metrics,
            cache_dir=cache,
            raster_threads=settings.raster_threads,
        )
    elif store.metrics is None:
        store.metrics = metrics
    if store.current() is not None:
        metrics.model_round.set(store.current().meta.round)  # type: ignore[union-attr]
    api_key = settings.resolved_api_key()
    PlanRequest, OutageRequest = request_models(  # noqa: N806 (classes)
        scn.width_m, scn.length_m, settings.max_budget_s, settings.max_batch
    )
    step_min = min_map_step(scn.width_m, scn.length_m, settings.max_map_points)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        store.start(settings.poll_s, warm=settings.warm_up)
        try:
            yield
        finally:
            store.stop()

    app = FastAPI(
        title="uavfl planner",
        description=(__doc__ or "").split("\n\n", 1)[1].strip()
        + (" Every API route but /healthz needs `Authorization: Bearer KEY`." if api_key else ""),
        version="0.2.0",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.store = store
    app.state.metrics = metrics

    # Documents the bearer scheme in OpenAPI; the check itself is in the Guard middleware, so it
    # comes before body parsing (a request without the key gets 401 whatever its body).
    bearer = HTTPBearer(auto_error=False, description="the service's API key")
    secured = [Depends(bearer)] if api_key else []
    auth_resp: dict[int | str, dict[str, Any]] = (
        {401: {"model": Problem, "description": "no or wrong API key"}} if api_key else {}
    )
    common: dict[int | str, dict[str, Any]] = {
        **auth_resp,
        503: {"model": Problem, "description": "no model loaded yet"},
    }
    invalid: dict[int | str, dict[str, Any]] = {
        422: {"model": ValidationErrors, "description": "the request does not match the schema"}
    }
    too_large: dict[int | str, dict[str, Any]] = {
        413: {"model": Problem, "description": f"body over {settings.max_body_bytes} bytes"}
    }

    def served() -> Served:
        cur = store.current()
        if cur is None:
            raise ModelUnavailable(store.status_message())
        return cur

    add_error_handlers(app)

    refusal: dict[int | str, dict[str, Any]] = {
        409: {"model": Failure, "description": "a refusal that is an answer"}
    }

    def plan(req: Any) -> PlanResponse:
        """A shortest connected path: every waypoint's outage bound <= p0 at `confidence`
        (the predicted outage itself when confidence is null), every step <= v_max * delta.

        409 when there is none at this p0 on the served model (or not within the time budget):
        `detail.reason` says why (on the predicted outage, or only on the bound:
        `..._at_confidence`) and `detail.min_feasible_p0` from which p0 on there is one (the
        exact least: that p0 gets a path, anything below a refusal); `min_feasible_p0_mean` is
        the same on the predicted outage alone. A model without calibration answers a request
        with a confidence with 409 `uncalibrated` (send confidence null)."""
        cur = served()
        budget = settings.default_budget_s if req.time_budget_s is None else req.time_budget_s
        planners = cur.planners
        try:
            res = planners.plan(  # type: ignore[union-attr]
                (req.start[0], req.start[1]),
                (req.goal[0], req.goal[1]),
                req.p0,
                req.confidence,
                mode=req.mode,
                seed=req.seed,
                budget_s=budget,
            )
        except PlanFailure as err:
            metrics.plans.labels(req.mode, err.reason).inc()
            raise
        metrics.plans.labels(req.mode, "ok").inc()
        metrics.plan_seconds.labels(req.mode).observe(res.planning_ms / 1e3)
        if req.confidence is None:
            mean, bound = res.outage, None
        else:  # the planner's exact outage is the bound; the predicted outage is the model's
            mean, bound = cur.planner.omap.exact(res.waypoints), res.outage
        return PlanResponse(
            waypoints=res.waypoints.tolist(),
            length_m=res.length_m,
            flight_time_s=res.length_m / scn.v_max_mps,
            outage=mean.tolist(),
            bound=None if bound is None else bound.tolist(),
            max_outage=float(mean.max()),
            max_bound=None if bound is None else float(bound.max()),
            expected_outage_time_s=float(mean.sum()) * scn.delta_s,
            confidence=req.confidence,
            max_step_m=res.max_step_m,
            mode=res.mode,
            iterations=res.iterations,
            planning_ms=res.planning_ms,
            model=cur.ref,  # type: ignore[arg-type]
        )

    # The request classes are built here (limits from the settings): annotate explicitly, as
    # `from __future__ import annotations` would leave FastAPI an unresolvable name.
    plan.__annotations__ = {"req": PlanRequest, "return": PlanResponse}
    app.post(
        "/plan",
        response_model=PlanResponse,
        responses={**refusal, **invalid, **too_large, **common},
        dependencies=secured,
    )(plan)

    def outage(req: Any) -> OutageResponse:
        """The model's predicted outage at each point, and its upper confidence bound at
        `confidence` (null: no bound). At most max_batch points, see GET /model. 409
        `uncalibrated` for a confidence on a model without calibration."""
        cur = served()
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

    outage.__annotations__ = {"req": OutageRequest, "return": OutageResponse}
    app.post(
        "/outage",
        response_model=OutageResponse,
        responses={
            409: {"model": Failure, "description": "uncalibrated: the model has no bound"},
            **invalid,
            **too_large,
            **common,
        },
        dependencies=secured,
    )(outage)

    @app.get(
        "/map",
        response_model=MapResponse,
        responses={
            200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}}},
            **invalid,
            **common,
        },
        dependencies=secured,
    )
    def outage_map(
        step_m: float = Query(
            100.0,
            ge=step_min,
            allow_inf_nan=False,
            description=f"grid spacing in metres; at least {step_min:g} "
            f"(at most {settings.max_map_points} grid points)",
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
        cur = served()
        om = cur.planner.omap
        n = grid_size(om.width_m, om.length_m, step_m)
        if n > settings.max_map_points:  # the model's area differs from the scenario's
            raise RequestValidationError(
                [
                    {
                        "type": "value_error",
                        "loc": ("query", "step_m"),
                        "msg": f"step_m = {step_m:g} gives {n} points; the limit is "
                        f"{settings.max_map_points}: use a larger step_m",
                    }
                ]
            )
        nx = max(1, int(np.ceil(om.width_m / step_m)))
        ny = max(1, int(np.ceil(om.length_m / step_m)))
        xs = np.minimum((np.arange(nx) + 0.5) * step_m, om.width_m)
        ys = np.minimum((np.arange(ny) + 0.5) * step_m, om.length_m)
        gx, gy = np.meshgrid(xs, ys)
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        flat = om.exact(pts)
        grid = flat.reshape(ny, nx)
        cal = cur.meta.calibration
        bound = None
        if confidence is not None and cal is not None and format == "json":
            bound = cal.bound(pts, flat, confidence).reshape(ny, nx).tolist()
        if format == "png":
            return Response(outage_png(grid, om.width_m, om.length_m, cur), media_type="image/png")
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

    @app.get("/model", responses=common, dependencies=secured)
    def model_info() -> dict[str, Any]:
        """Metadata of the served model (version, round, scenario, training metrics), limits."""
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
                "max_body_bytes": settings.max_body_bytes,
                "min_map_step_m": step_min,
                "delta_s": scn.delta_s,
                "default_confidence": DEFAULT_CONFIDENCE,
                "calibrated": cur.meta.calibration is not None,
                "bound_planners": cur.planners.cached(),  # type: ignore[union-attr]
            },
        )
        return out

    add_scenario_route(app, scn, served, common, secured)

    @app.get("/healthz", response_model=Health, responses={503: {"model": Health}})
    def healthz() -> JSONResponse:
        """200 when a model is served (plans can be made), else 503 and why."""
        cur = store.current()
        body = Health(
            status="ok" if cur else "no_model",
            message=store.status_message(),
            model=cur.ref if cur else None,  # type: ignore[arg-type]
            last_error=store.last_error,
            worker_pid=os.getpid(),
        )
        return JSONResponse(status_code=200 if cur else 503, content=body.model_dump())

    @app.get(
        "/metrics",
        response_class=Response,
        responses={
            200: {
                "description": "Prometheus text exposition format",
                "content": {CONTENT_TYPE_LATEST: {"schema": {"type": "string"}}},
            },
            **auth_resp,
        },
        dependencies=secured,
    )
    def prometheus() -> Response:
        """Request, plan and model-swap counters (Prometheus text format)."""
        return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)

    methods: dict[str, set[str]] = {}
    for r in app.routes:
        if isinstance(r, APIRoute):
            methods.setdefault(r.path, set()).update(r.methods or ())
    for extra in DOCS:
        methods.setdefault(extra, set()).add("GET")
    allow = {p: ", ".join(sorted(m)) for p, m in methods.items()}
    protected = frozenset(p for p in methods if p not in PUBLIC_API and p not in DOCS)

    # The console helper's pages; mounted last so every API route above wins.
    if STATIC_DIR.is_dir():
        app.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="static")
    app.add_middleware(
        Guard,
        allow=allow,
        protected=protected if api_key else frozenset(),
        api_key=api_key,
        max_body=settings.max_body_bytes,
    )
    # Outside the Guard, so its 401/405/413 are counted too.
    app.add_middleware(CountRequests, metrics=metrics, routes=frozenset(methods))
    return app


def app_from_env() -> FastAPI:
    """The app of one `uavfl serve --workers N` process, from the UAVFL_* environment."""
    from pydantic import ValidationError

    from uavfl.common.errors import ConfigError

    try:
        settings = Settings()
    except ValidationError as err:
        raise ConfigError(f"bad setting: {err}") from None
    logging.basicConfig(
        level=os.environ.get("UAVFL_LOG_LEVEL", "info").upper(),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    return create_app(settings)
