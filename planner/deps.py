"""What a route needs, as FastAPI dependencies: settings, the model store, the served model, ...

Each is read from `app.state`, which `create_app` fills once per app (tests build several apps
in one process, so nothing here is a module global), and each comes as an `Annotated` alias a
route names as a parameter type (`store: StoreDep`), in the style of FastAPI's full-stack
template. They are `async def` so FastAPI calls them on the event loop: a plain `def` would cost
every request a thread-pool hop per dependency for what is one attribute read.

`ServedDep` (the served model, 503 without one) is for routes without parameters. A route with
a body or a query takes `StoreDep` and calls `served(store)` in its body instead: FastAPI calls
dependencies before it validates the request, so a dependency that raised 503 would answer an
invalid request 503, where the API answers 422 whether or not a model is served.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from uavfl.common.errors import ModelUnavailable
from uavfl.common.scenario import Scenario
from uavfl.planner.metrics import Metrics
from uavfl.planner.model_store import ModelStore, Served
from uavfl.planner.settings import Settings


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings  # type: ignore[no-any-return]


async def get_store(request: Request) -> ModelStore:
    return request.app.state.store  # type: ignore[no-any-return]


async def get_metrics(request: Request) -> Metrics:
    return request.app.state.metrics  # type: ignore[no-any-return]


async def get_scenario(request: Request) -> Scenario:
    """The scenario the service plans over (area, step bound, speed, time step)."""
    return request.app.state.scenario  # type: ignore[no-any-return]


def served(store: ModelStore) -> Served:
    """The model being served; ModelUnavailable (503 `no_model`, and why) when there is none."""
    cur = store.current()
    if cur is None:
        raise ModelUnavailable(store.status_message())
    return cur


async def get_served(store: Annotated[ModelStore, Depends(get_store)]) -> Served:
    return served(store)


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[ModelStore, Depends(get_store)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
ScenarioDep = Annotated[Scenario, Depends(get_scenario)]
ServedDep = Annotated[Served, Depends(get_served)]
