"""The API's routers, one module per resource, and what their OpenAPI entries share.

A router is built per app by its module's `router(api)`: the request classes, the /map step
limit and the documented responses depend on the settings (limits, API key) and the scenario
(area), so they are made at app build time and handed over in one `Api`. Everything a route
needs per request comes from planner/deps.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fastapi import Depends
from fastapi.security import HTTPBearer

from uavfl.common.scenario import Scenario
from uavfl.planner.schemas import (
    OutageRequest,
    PlanRequest,
    Problem,
    ValidationErrors,
    min_map_step,
    request_models,
)
from uavfl.planner.settings import Settings

Responses = dict[int | str, dict[str, Any]]
BEARER = "the service's API key"


@dataclass(frozen=True)
class Api:
    """One app's request classes, limits and documented responses (see the module docstring)."""

    plan_request: type[PlanRequest]
    outage_request: type[OutageRequest]
    min_map_step_m: float
    max_map_points: int
    max_body_bytes: int
    keyed: bool  # an API key is set: routes document (and the Guard checks) the bearer token
    # Documents the bearer scheme in OpenAPI when a key is set. The check itself is in the Guard
    # middleware, so it comes before body parsing (no key: 401 whatever the body).
    secured: list[Any]

    @classmethod
    def build(cls, settings: Settings, scn: Scenario) -> Api:
        plan, outage = request_models(
            scn.width_m, scn.length_m, settings.max_budget_s, settings.max_batch
        )
        keyed = bool(settings.resolved_api_key())
        return cls(
            plan_request=plan,
            outage_request=outage,
            min_map_step_m=min_map_step(scn.width_m, scn.length_m, settings.max_map_points),
            max_map_points=settings.max_map_points,
            max_body_bytes=settings.max_body_bytes,
            keyed=keyed,
            secured=[Depends(HTTPBearer(auto_error=False, description=BEARER))] if keyed else [],
        )

    @property
    def auth(self) -> Responses:
        return {401: {"model": Problem, "description": "no or wrong API key"}} if self.keyed else {}

    @property
    def common(self) -> Responses:
        """What every API route but /healthz and /metrics can answer besides its own."""
        return {**self.auth, 503: {"model": Problem, "description": "no model loaded yet"}}

    @property
    def invalid(self) -> Responses:
        return {
            422: {"model": ValidationErrors, "description": "the request does not match the schema"}
        }

    @property
    def too_large(self) -> Responses:
        return {413: {"model": Problem, "description": f"body over {self.max_body_bytes} bytes"}}


def with_body(route: Any, model: type[Any]) -> Any:
    """`route` with its `req` parameter annotated as `model`, the per-app request class: FastAPI
    reads the body's class from the annotation, and no annotation in the source can name a class
    that is built at app build time. `route` must be a function made per app (a closure in its
    router factory), so that one app's class never leaks into another's."""
    route.__annotations__["req"] = model
    return route
