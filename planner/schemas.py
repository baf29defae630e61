"""Request and response models of the planning API (strict: wrong types, NaN/inf, extras -> 422)."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, create_model

from uavfl.common.calibration import DEFAULT_CONFIDENCE

Coord = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Point = Annotated[
    list[Coord], Field(min_length=2, max_length=2, description="[x, y] in metres, area coordinates")
]
CONFIDENCE_DOC = (
    "confidence level c of the calibrated upper bound: every waypoint's bound (an upper "
    "confidence bound on the true outage, learned from held-out UAV measurements) must be "
    "<= p0, and the start/goal checks and min_feasible_p0 are the bound's; 0.5 < c < 1. null: "
    "plan on the predicted outage alone (the paper's planner). A model without calibration "
    "refuses a confidence (409 reason 'uncalibrated')"
)
Confidence = Annotated[
    float | None,
    Field(strict=True, gt=0.5, lt=1.0, allow_inf_nan=False, description=CONFIDENCE_DOC),
]
# A hard ceiling independent of the settings, so no request body can ask for unbounded work.
HARD_MAX_BATCH = 1_000_000


def _whole_number(v: Any) -> Any:
    """JSON Schema's `integer` includes 3.0: take a float without a fraction as that integer
    (strings, booleans and fractions are still refused by the strict check after this)."""
    if isinstance(v, float) and not isinstance(v, bool) and v.is_integer():
        return int(v)
    return v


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
        Annotated[int, Field(strict=True, ge=0, le=2**32 - 1)],
        BeforeValidator(_whole_number),
        Field(
            description="same seed and model -> same path, unless the time budget cuts the run "
            "short (compare `iterations`)",
        ),
    ] = 0
    time_budget_s: Annotated[
        float | None,
        Field(strict=True, gt=0.0, allow_inf_nan=False, description="default and cap: GET /model"),
    ] = None
    confidence: Confidence = DEFAULT_CONFIDENCE


class ModelRef(BaseModel):
    version: str
    round: int


class PlanResponse(BaseModel):
    waypoints: list[list[float]]
    length_m: float
    flight_time_s: float
    outage: list[float] = Field(description="predicted outage at each waypoint (the mean map)")
    bound: list[float] | None = Field(
        description="upper confidence bound at each waypoint (each <= p0); null: confidence null"
    )
    max_outage: float = Field(description="largest predicted outage over the waypoints")
    max_bound: float | None = Field(description="largest bound over the waypoints")
    expected_outage_time_s: float = Field(
        description="expected time in outage along the path: sum over waypoints of the "
        "predicted outage x delta (the scenario's time step), in seconds"
    )
    confidence: float | None = Field(description="the confidence planned at (null: the mean)")
    max_step_m: float
    mode: str
    iterations: int
    planning_ms: float
    model: ModelRef


class FailureDetail(BaseModel):
    reason: Literal[
        "start_in_outage",
        "goal_in_outage",
        "infeasible",
        "start_in_outage_at_confidence",
        "goal_in_outage_at_confidence",
        "infeasible_at_confidence",
        "out_of_area",
        "budget_exhausted",
        "uncalibrated",
    ] = Field(
        description="start_in_outage / goal_in_outage / infeasible: the pair fails on the "
        "predicted outage itself; the same with _at_confidence: it fails only on the bound at "
        "this confidence (the predicted outage alone would connect it); uncalibrated: the "
        "model has no calibration, so no bound (retrain with held-out measurements, or send "
        "confidence null); budget_exhausted: feasible, but no path within the time budget"
    )
    message: str
    min_feasible_p0: float | None = Field(
        description="the exact least p0 at which this request (same confidence) gets a path"
    )
    min_feasible_p0_mean: float | None = Field(
        None, description="the least p0 on the predicted outage alone (confidence null)"
    )
    confidence: float | None = Field(None, description="the confidence of the request")


class Failure(BaseModel):
    detail: FailureDetail


class OutageRequest(_Strict):
    points: Annotated[list[Point], Field(min_length=1, max_length=HARD_MAX_BATCH)]
    confidence: Confidence = DEFAULT_CONFIDENCE


class OutageResponse(BaseModel):
    outage: list[float] = Field(description="predicted outage at each point")
    bound: list[float] | None = Field(
        description="upper confidence bound at each point; null when confidence is null"
    )
    confidence: float | None
    model: ModelRef


class MapResponse(BaseModel):
    step_m: float
    xs: list[float]
    ys: list[float]
    outage: list[list[float]] = Field(description="outage[iy][ix] at (xs[ix], ys[iy])")
    bound: list[list[float]] | None = Field(
        description="the bound at the confidence asked, same layout; null: no confidence asked "
        "or the model has no calibration"
    )
    confidence: float | None
    model: ModelRef


class Health(BaseModel):
    status: Literal["ok", "no_model"]
    message: str
    model: ModelRef | None = None
    last_error: str | None = None
    worker_pid: int = Field(description="the server process that answered (one per --workers)")


class PlannerLimits(BaseModel):
    """The planner's step bound and the service's request limits (GET /model `planner`)."""

    step_m: float = Field(description="longest step between waypoints, v_max * delta (m)")
    v_max_mps: float
    raster_m: float = Field(description="raster cell of the search (m)")
    default_budget_s: float
    max_budget_s: float
    max_batch: int = Field(description="most points per POST /outage")
    max_body_bytes: int
    min_map_step_m: float = Field(description="the least step_m GET /map accepts")
    delta_s: float = Field(description="seconds between waypoints")
    default_confidence: float
    calibrated: bool = Field(
        description="false: the model has no calibration, any confidence is refused"
    )
    bound_planners: list[float] = Field(
        description="the confidences whose bound planner is cached (least recently used first)"
    )


class ModelInfo(BaseModel):
    """GET /model: the served model file's metadata, where it was loaded from, and the limits.
    `spec` and `calibration` are the model file's own records (their keys belong to the model
    format, `common/modelfile.py`), so they are open objects here."""

    version: str = Field(description="derived from the weights (r<round>-<digest>)")
    round: int
    created_at: str = Field(description="when the model file was written (ISO 8601)")
    scenario_name: str
    scenario_sha256: str
    spec: dict[str, Any] = Field(description="the model's input normalisation and encoding")
    metrics: dict[str, float] = Field(description="the round's training metrics")
    calibration: dict[str, Any] | None = Field(
        description="the calibration's header; null: the model has none"
    )
    path: str = Field(description="the model file served")
    loaded_at: str = Field(description="when this process loaded it (ISO 8601)")
    scenario_matches: bool = Field(
        description="the model's scenario sha256 is the one the service plans over"
    )
    planner: PlannerLimits


class ValidationIssue(BaseModel):
    loc: list[str | int]
    field: str = Field(description="the offending field, dotted ('' for the whole body)")
    msg: str
    type: str


class ValidationErrors(BaseModel):
    """422: the request does not match the schema; every problem, each naming its field."""

    detail: list[ValidationIssue]


class ProblemDetail(BaseModel):
    reason: str = Field(description="no_model | unauthorized | body_too_large")
    message: str


class Problem(BaseModel):
    """401 (no or wrong API key), 413 (body too large), 503 (no model yet)."""

    detail: ProblemDetail


def _coord(hi: float) -> Any:
    return Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0.0, le=hi)]


def area_point(width_m: float, length_m: float) -> Any:
    """[x, y] inside [0, width] x [0, length], the bounds stated in the schema."""
    desc = f"[x, y] in metres, 0 <= x <= {width_m:g}, 0 <= y <= {length_m:g}"
    if width_m == length_m:
        x = _coord(width_m)
        return Annotated[list[x], Field(min_length=2, max_length=2, description=desc)]  # type: ignore[valid-type]
    x, y = _coord(width_m), _coord(length_m)
    return Annotated[tuple[x, y], Field(description=desc)]  # type: ignore[valid-type]


def request_models(
    width_m: float, length_m: float, max_budget_s: float, max_batch: int
) -> tuple[type[PlanRequest], type[OutageRequest]]:
    """PlanRequest and OutageRequest with this service's limits in their schema (area, budget cap,
    batch size), so a schema-valid request is never refused as invalid."""
    pt = area_point(width_m, length_m)
    budget: Any = Annotated[
        float | None,
        Field(
            strict=True,
            gt=0.0,
            le=max_budget_s,
            allow_inf_nan=False,
            description="seconds; default: GET /model planner.default_budget_s",
        ),
    ]
    plan = create_model(
        "PlanRequest",
        __base__=PlanRequest,
        start=(pt, ...),
        goal=(pt, ...),
        time_budget_s=(budget, None),
    )
    outage = create_model(
        "OutageRequest",
        __base__=OutageRequest,
        points=(Annotated[list[pt], Field(min_length=1, max_length=max_batch)], ...),  # type: ignore[valid-type]
    )
    return plan, outage


def grid_size(width_m: float, length_m: float, step_m: float) -> int:
    """Cells of GET /map at step_m (math.inf when absurdly many)."""
    n_est = max(1.0, width_m / step_m) * max(1.0, length_m / step_m)
    if not math.isfinite(n_est) or n_est > 1e15:
        return 2**62
    return max(1, math.ceil(width_m / step_m)) * max(1, math.ceil(length_m / step_m))


def min_map_step(width_m: float, length_m: float, max_points: int) -> float:
    """The least step_m whose grid has at most max_points cells (the count only falls as step_m
    grows, and only at width/k or length/k, so the accepted steps are [this, inf))."""
    lo = math.sqrt(width_m * length_m / max_points) * 0.5
    kx = min(max_points, int(width_m / lo) + 1)
    ky = min(max_points, int(length_m / lo) + 1)
    cands = sorted(
        {width_m / k for k in range(1, kx + 1)} | {length_m / k for k in range(1, ky + 1)}
    )
    for c in cands:
        if grid_size(width_m, length_m, c) <= max_points:
            return c
    return max(width_m, length_m)


# GET /scenario: a city has ~30,000 buildings; beyond this many the tallest are sent.
MAX_BUILDINGS = 100_000
_Column = Annotated[list[float], Field(max_length=MAX_BUILDINGS)]


class Buildings(BaseModel):
    """Footprints as columns (one entry per building, metres rounded to 0.1 m): the rectangle
    [x0, x1] x [y0, y1] of roof height height_m. Empty for a world without buildings."""

    count: int = Field(ge=0, description="buildings in the scenario")
    sent: int = Field(ge=0, le=MAX_BUILDINGS, description="buildings in this answer (the tallest)")
    max_height_m: float = Field(ge=0)
    x0: _Column
    y0: _Column
    x1: _Column
    y1: _Column
    height_m: _Column


class ScenarioResponse(BaseModel):
    """The served model's scenario as the console draws it."""

    name: str
    sha256: str
    known: bool = Field(
        description="false when the service does not hold this model's scenario (then no "
        "buildings are known)"
    )
    width_m: float
    length_m: float
    altitude_m: float | None
    buildings: Buildings
