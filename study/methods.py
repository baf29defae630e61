"""How a path is planned: no margin, a fixed margin or the calibrated bound; their planners."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uavfl.common.calibration import Calibration
from uavfl.common.conformal import ConformalCalibration
from uavfl.common.model import ModelSpec
from uavfl.common.scenario import Scenario
from uavfl.planner.core import Planner

Weights = dict[str, np.ndarray]
CONFIDENCES = (0.9, 0.95, 0.99)
DEFAULT_CONFIDENCE = 0.95
MARGIN_GRID = (0.01, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1, 0.15)


def build_planner(spec: ModelSpec, weights: Weights, scn: Scenario, raster_m: float) -> Planner:
    """A planner over the learned model's outage map, rastered at raster_m."""
    from uavfl.common.model import build_model, set_weights
    from uavfl.planner.outage_map import build_map, model_outage_fn

    model = build_model(spec)
    set_weights(model, weights)
    omap = build_map(model_outage_fn(model), scn.width_m, scn.length_m, raster_m)
    return Planner(omap, scn.step_m)


@dataclass(frozen=True)
class Method:
    """How a path is planned: on the mean at P0 - margin, or on the bound at a confidence."""

    label: str
    margin: float = 0.0
    confidence: float | None = None  # None: the mean map (the paper's planner)


def no_margin() -> Method:
    return Method("no margin (paper)")


def fixed_margin(m: float, how: str = "") -> Method:
    return Method(f"fixed margin {m:g}{how}", margin=m)


def bound_method(c: float) -> Method:
    return Method(f"bound c = {c:g}", confidence=c)


@dataclass
class PlannerSet:
    """The mean-map planner and, built on first use, one planner per confidence on its bound."""

    mean: Planner
    calibration: Calibration | ConformalCalibration | None
    step_m: float
    _bounds: dict[float, Planner] = field(default_factory=dict)

    def for_method(self, m: Method) -> Planner:
        if m.confidence is None:
            return self.mean
        if self.calibration is None:
            raise ValueError("a bound method needs a calibration")
        from uavfl.planner.bound import bound_map

        hit = self._bounds.get(m.confidence)
        if hit is None:
            hit = Planner(bound_map(self.mean.omap, self.calibration, m.confidence), self.step_m)
            self._bounds[m.confidence] = hit
        return hit


def build_planner_set(
    spec: ModelSpec,
    weights: Weights,
    scn: Scenario,
    raster_m: float,
    cal: Calibration | ConformalCalibration | None,
) -> PlannerSet:
    """The planners of one model: mean map rastered at raster_m, bounds from `cal`."""
    return PlannerSet(build_planner(spec, weights, scn, raster_m), cal, scn.step_m)
