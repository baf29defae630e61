"""GET /model: the served model's metadata and the service's limits."""

from __future__ import annotations

from fastapi import APIRouter

from uavfl.planner.deps import ScenarioDep, ServedDep, SettingsDep
from uavfl.planner.routes import Api
from uavfl.planner.schemas import DEFAULT_CONFIDENCE, ModelInfo, PlannerLimits


def router(api: Api) -> APIRouter:
    r = APIRouter(dependencies=api.secured)

    @r.get("/model", response_model=ModelInfo, responses=api.common)
    def model_info(cur: ServedDep, scn: ScenarioDep, settings: SettingsDep) -> ModelInfo:
        """Metadata of the served model (version, round, scenario, training metrics), limits."""
        planner = PlannerLimits(
            step_m=scn.step_m,
            v_max_mps=scn.v_max_mps,
            raster_m=settings.raster_m,
            default_budget_s=settings.default_budget_s,
            max_budget_s=settings.max_budget_s,
            max_batch=settings.max_batch,
            max_body_bytes=settings.max_body_bytes,
            min_map_step_m=api.min_map_step_m,
            delta_s=scn.delta_s,
            default_confidence=DEFAULT_CONFIDENCE,
            calibrated=cur.meta.calibration is not None,
            bound_planners=cur.planners.cached(),  # type: ignore[union-attr]
        )
        return ModelInfo(
            **cur.meta.to_dict(),
            path=str(cur.path),
            loaded_at=cur.loaded_at,
            scenario_matches=cur.meta.scenario_sha256 == scn.sha256,
            planner=planner,
        )

    return r
