"""POST /plan: a shortest connected path at a confidence, or a refusal that says why (409)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from uavfl.common.scenario import Scenario
from uavfl.planner.core import PlanFailure, PlanResult
from uavfl.planner.deps import MetricsDep, ScenarioDep, SettingsDep, StoreDep, served
from uavfl.planner.model_store import Served
from uavfl.planner.routes import Api, with_body
from uavfl.planner.schemas import Failure, PlanResponse


def router(api: Api) -> APIRouter:
    r = APIRouter(dependencies=api.secured)

    def plan(
        req: Any, store: StoreDep, settings: SettingsDep, metrics: MetricsDep, scn: ScenarioDep
    ) -> PlanResponse:
        """A shortest connected path: every waypoint's outage bound <= p0 at `confidence`
        (the predicted outage itself when confidence is null), every step <= v_max * delta.

        409 when there is none at this p0 on the served model (or not within the time budget):
        `detail.reason` says why (on the predicted outage, or only on the bound:
        `..._at_confidence`) and `detail.min_feasible_p0` from which p0 on there is one (the
        exact least: that p0 gets a path, anything below a refusal); `min_feasible_p0_mean` is
        the same on the predicted outage alone. A model without calibration answers a request
        with a confidence with 409 `uncalibrated` (send confidence null)."""
        cur = served(store)
        budget = settings.default_budget_s if req.time_budget_s is None else req.time_budget_s
        try:
            res = cur.planners.plan(  # type: ignore[union-attr]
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
        return plan_response(res, cur, scn, req.confidence)

    r.post(
        "/plan",
        response_model=PlanResponse,
        responses={
            409: {"model": Failure, "description": "a refusal that is an answer"},
            **api.invalid,
            **api.too_large,
            **api.common,
        },
    )(with_body(plan, api.plan_request))
    return r


def plan_response(
    res: PlanResult, cur: Served, scn: Scenario, confidence: float | None
) -> PlanResponse:
    """The answer to a plan made at `confidence`: per waypoint the predicted outage and (with a
    confidence) its bound, which is what the planner held to p0."""
    if confidence is None:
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
        confidence=confidence,
        max_step_m=res.max_step_m,
        mode=res.mode,
        iterations=res.iterations,
        planning_ms=res.planning_ms,
        model=cur.ref,  # type: ignore[arg-type]
    )
