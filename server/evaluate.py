"""Accuracy of a global model against the ground-truth outage on a fixed grid."""

from __future__ import annotations

import numpy as np

from uavfl.common.model import ModelSpec, build_model, predict_outage, set_weights
from uavfl.common.scenario import Scenario
from uavfl.common.truth import map_errors, near_gbs_mask, truth_grid


class Evaluator:
    """Holds the truth grid (computed once, cached on disk) and scores weights on it."""

    def __init__(self, scn: Scenario, grid_n: int, draws: int) -> None:
        self.truth = truth_grid(scn, n=grid_n, draws=draws)
        self.points = self.truth.points
        self.near = near_gbs_mask(scn.gbs_xy, self.points)

    def errors(self, spec: ModelSpec, weights: dict[str, np.ndarray]) -> dict[str, float]:
        model = build_model(spec)
        set_weights(model, weights)
        pred = predict_outage(model, self.points)
        return map_errors(pred, self.truth.outage.ravel(), self.near)
