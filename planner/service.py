"""The FastAPI app factory: settings -> state -> routers -> error handlers and middleware.

The routes are one module per resource in planner/routes/, thin over code that lives elsewhere
(planner/core.py, model_store.py, render.py, schemas.py); what a route needs per request comes
through the dependencies in planner/deps.py, which read the `app.state` built here. The outer
ASGI layers are the Guard (405 with `Allow`, the API key, the body bound: planner/guard.py) and,
outside it, the request metrics; the error answers are in planner/http_errors.py.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles

from uavfl.common.scenario import Scenario
from uavfl.planner.guard import Guard
from uavfl.planner.http_errors import add_error_handlers
from uavfl.planner.metrics import CountRequests, Metrics
from uavfl.planner.model_scenario import service_scenario
from uavfl.planner.model_store import ModelStore
from uavfl.planner.rastercache import default_cache_dir
from uavfl.planner.routes import Api, health, maps, model, outage, plan, prometheus, scenario
from uavfl.planner.scenario_view import ScenarioView
from uavfl.planner.settings import Settings

log = logging.getLogger("uavfl.planner")
STATIC_DIR = Path(__file__).parent / "static"
# Routes anyone may call with a key set: the health probe (no data in it). The console pages
# and the API's own documentation are public too; everything else needs the key.
PUBLIC_API = frozenset({"/healthz"})
DOCS = ("/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc")

# The OpenAPI document's description (the API key's line is added when one is set).
DESCRIPTION = """\
Planning honours a `confidence` (default 0.95): every waypoint's calibrated upper bound on the
outage (learned from held-out UAV measurements) must be <= P0; `confidence: null` plans on the
predicted outage alone (the paper's planner). Answers carry per waypoint the predicted outage and
its bound, and the expected outage time (sum of predicted outage x delta).

Statuses: 200 an answer; 409 a refusal that is an answer (no path at this P0 and confidence on
the served model, or not within the time budget: `reason` says why - on the predicted outage
itself, or `..._at_confidence` only on the bound - and `min_feasible_p0` from which P0 on, exactly;
`uncalibrated`: the model has no bound, send confidence null); 422 a request that does not match
the schema (every limit is in the OpenAPI document); 401 no or wrong API key (when one is set);
413 body too large; 503 no model yet."""


def create_app(settings: Settings | None = None, store: ModelStore | None = None) -> FastAPI:
    """The service's app; `store` (tests) replaces the one the settings describe."""
    settings = settings or Settings()
    import torch

    # Requests evaluate a few hundred points each, from several threads at once: one torch thread
    # per call avoids every call waiting on a shared pool (measured: 2-point p99 48 ms -> 2 ms).
    torch.set_num_threads(settings.torch_threads)
    scn = service_scenario(settings.scenario, settings.model)
    metrics = Metrics()
    store = _store(settings, scn, metrics) if store is None else store
    if store.metrics is None:
        store.metrics = metrics
    if store.current() is not None:
        metrics.model_round.set(store.current().meta.round)  # type: ignore[union-attr]
    api = Api.build(settings, scn)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        store.start(settings.poll_s, warm=settings.warm_up)
        try:
            yield
        finally:
            store.stop()

    keyed = " Every API route but /healthz needs `Authorization: Bearer KEY`."
    app = FastAPI(
        title="uavfl planner",
        description=DESCRIPTION + (keyed if api.keyed else ""),
        version="0.2.0",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.store = store
    app.state.metrics = metrics
    app.state.scenario = scn
    add_error_handlers(app)

    routers = [
        plan.router(api),
        outage.router(api),
        maps.router(api),
        model.router(api),
        scenario.router(api, ScenarioView(scn)),
        health.router,
        prometheus.router(api),
    ]
    for r in routers:
        app.include_router(r)
    allow = _allowed_methods(routers)
    # The console helper's pages; mounted last so every API route above wins.
    if STATIC_DIR.is_dir():
        app.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="static")
    protected = frozenset(p for p in allow if p not in PUBLIC_API and p not in DOCS)
    app.add_middleware(
        Guard,
        allow=allow,
        protected=protected if api.keyed else frozenset(),
        api_key=settings.resolved_api_key(),
        max_body=settings.max_body_bytes,
    )
    # Outside the Guard, so its 401/405/413 are counted too.
    app.add_middleware(CountRequests, metrics=metrics, routes=frozenset(allow))
    return app


def _store(settings: Settings, scn: Scenario, metrics: Metrics) -> ModelStore:
    """The model store the settings describe: it admits models of the service's scenario."""
    return ModelStore(
        settings.model,
        settings.raster_m,
        scn.step_m,
        scn.sha256,
        metrics,
        cache_dir=Path(settings.cache) if settings.cache else default_cache_dir(),
        bound_planners=settings.bound_planners,
        raster_threads=settings.raster_threads,
    )


def _allowed_methods(routers: list[APIRouter]) -> dict[str, str]:
    """The `Allow` header of every API path and of the documentation's (the Guard's 405). From
    the routers themselves: the app's own route list holds them as included routers."""
    methods: dict[str, set[str]] = {}
    for router in routers:
        for r in router.routes:
            if isinstance(r, APIRoute):
                methods.setdefault(r.path, set()).update(r.methods or ())
    for extra in DOCS:
        methods.setdefault(extra, set()).add("GET")
    return {p: ", ".join(sorted(m)) for p, m in methods.items()}


def app_from_env() -> FastAPI:
    """The app of one `uavfl serve --workers N` process, from the UAVFL_* environment."""
    from pydantic import ValidationError

    from uavfl.common.errors import ConfigError

    try:
        settings = Settings()
    except ValidationError as err:
        raise ConfigError(f"bad setting: {err}") from None
    logging.basicConfig(
        level=settings.log_level.upper(),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    return create_app(settings)
