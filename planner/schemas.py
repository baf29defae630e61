"""Request and response models of the planning API (strict: wrong types, NaN/inf, extras -> 422)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

Coord = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Point = Annotated[
    list[Coord], Field(min_length=2, max_length=2, description="[x, y] in metres, area coordinates")
]
# A hard ceiling independent of the settings, so no request body can ask for unbounded work.
HARD_MAX_BATCH = 1_000_000


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PlanRequest(_Strict):
    start: Point
    goal: Point
    p0: Annotated[
        float,
        Field(strict=True, gt=0.0, lt=1.0, allow_inf_nan=False, description="outage threshold P0"),
    ]
    mode: Literal["fast", "paper"] = Field("fast", description="RRT* variant")
    seed: Annotated[
        int,
        Field(
            strict=True,
            ge=0,
            le=2**32 - 1,
            description="same seed and model -> same path, unless the time budget cuts the run "
            "short (compare `iterations`)",
        ),
    ] = 0
    time_budget_s: Annotated[
        float | None,
        Field(strict=True, gt=0.0, allow_inf_nan=False, description="default and cap: GET /model"),
    ] = None


class ModelRef(BaseModel):
    version: str
    round: int


class PlanResponse(BaseModel):
    waypoints: list[list[float]]
    length_m: float
    flight_time_s: float
    outage: list[float]
    max_outage: float
    max_step_m: float
    mode: str
    iterations: int
    planning_ms: float
    model: ModelRef


class FailureDetail(BaseModel):
    reason: Literal[
        "start_in_outage", "goal_in_outage", "out_of_area", "infeasible", "budget_exhausted"
    ]
    message: str
    min_feasible_p0: float | None


class Failure(BaseModel):
    detail: FailureDetail


class OutageRequest(_Strict):
    points: Annotated[list[Point], Field(min_length=1, max_length=HARD_MAX_BATCH)]


class OutageResponse(BaseModel):
    outage: list[float]
    model: ModelRef


class MapResponse(BaseModel):
    step_m: float
    xs: list[float]
    ys: list[float]
    outage: list[list[float]] = Field(description="outage[iy][ix] at (xs[ix], ys[iy])")
    model: ModelRef


class Health(BaseModel):
    status: Literal["ok", "no_model"]
    message: str
    model: ModelRef | None = None
    last_error: str | None = None
