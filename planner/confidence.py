"""Planning at a confidence level: the mean map's planner and the calibrated bound's, per level.

A request with `confidence` c plans on the bound U = min(1, p + margin_c) (planner/bound.py):
start/goal checks, infeasibility and the least P0 are all the bound's. A refusal then says
whether the pair fails on the mean map too (`infeasible`, `start_in_outage`, `goal_in_outage`)
or only on the bound (the same reasons with `_at_confidence`), with the least P0 of both.
`confidence` None plans on the mean map exactly as before (the paper's behaviour).

The bound's planners are built lazily per confidence (raster shift + connectivity forest, no
model call) and kept in a bounded LRU; a new model brings a new ConfidencePlanners, so they go
with it.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from uavfl.common.calibration import DEFAULT_CONFIDENCE as DEFAULT_CONFIDENCE
from uavfl.common.calibration import Calibration
from uavfl.common.conformal import ConformalCalibration
from uavfl.common.errors import PlanFailure
from uavfl.planner.bound import bound_map
from uavfl.planner.core import Planner, PlanResult
from uavfl.planner.outage_map import OutageMap

BOUND_PLANNERS = 4  # bound planners kept per model (each ~40 MB on the 1000 x 1000 raster)
# Reasons a refusal of the bound planner can carry, and whether the mean fails too.
ON_BOUND = {"start_in_outage", "goal_in_outage", "infeasible"}
UNCALIBRATED = "uncalibrated"

# (confidence) -> OutageMap of the bound: how ConfidencePlanners get a bound map (the store caches)
BoundMaps = Callable[[float], tuple[OutageMap, object | None]]


class Refusal(PlanFailure):
    """A PlanFailure that also names the confidence and the mean map's least P0."""

    def __init__(
        self,
        reason: str,
        message: str,
        min_feasible_p0: float | None,
        min_feasible_p0_mean: float | None,
        confidence: float | None,
    ) -> None:
        super().__init__(reason, message, min_feasible_p0)
        self.min_feasible_p0_mean = min_feasible_p0_mean
        self.confidence = confidence

    def to_dict(self) -> dict[str, object]:
        return {
            **super().to_dict(),
            "min_feasible_p0_mean": self.min_feasible_p0_mean,
            "confidence": self.confidence,
        }


def uncalibrated(version: str) -> Refusal:
    return Refusal(
        UNCALIBRATED,
        f"model {version} carries no calibration (it was trained without held-out "
        "measurements), so it has no bound at any confidence: retrain with held-out "
        "measurements (run-config holdout-every), or send confidence null to plan on the "
        "predicted outage alone",
        None,
        None,
        None,
    )


def check_confidence(confidence: float | None) -> float | None:
    if confidence is None:
        return None
    c = float(confidence)
    if not 0.5 < c < 1.0:
        raise ValueError(f"confidence must be in (0.5, 1) or None, got {confidence}")
    return c


class ConfidencePlanners:
    """The planners of one model: `mean` and, per confidence, the bound's (lazy, LRU-bounded)."""

    def __init__(
        self,
        mean: Planner,
        calibration: Calibration | ConformalCalibration | None,
        version: str = "",
        size: int = BOUND_PLANNERS,
        bound_maps: BoundMaps | None = None,
    ) -> None:
        self.mean = mean
        self.calibration = calibration
        self.version = version
        self.size = max(1, int(size))
        self._bound_maps = bound_maps
        self._cache: OrderedDict[float, Planner] = OrderedDict()
        self._lock = threading.Lock()
        self._build_lock = threading.Lock()
        self.builds: list[tuple[float, float]] = []  # (confidence, seconds) of every build

    @property
    def calibrated(self) -> bool:
        return self.calibration is not None

    def cached(self) -> list[float]:
        with self._lock:
            return list(self._cache)

    def get(self, confidence: float | None) -> Planner:
        """The planner at this confidence (None: the mean map's); Refusal when uncalibrated."""
        c = check_confidence(confidence)
        if c is None:
            return self.mean
        if self.calibration is None:
            raise uncalibrated(self.version)
        with self._lock:
            hit = self._cache.get(c)
            if hit is not None:
                self._cache.move_to_end(c)
                return hit
        with self._build_lock:  # one build at a time; a second asker of the same c waits for it
            with self._lock:
                hit = self._cache.get(c)
                if hit is not None:
                    return hit
            t0 = time.perf_counter()
            if self._bound_maps is not None:
                omap, conn = self._bound_maps(c)
            else:
                omap, conn = bound_map(self.mean.omap, self.calibration, c), None
            planner = Planner(
                omap,
                self.mean.step_m,
                conn=conn,  # type: ignore[arg-type]
                cfg=self.mean.cfg,
                verify_retries=self.mean.verify_retries,
                free_cache_size=self.mean.free_cache_size,
            )
            self.builds.append((c, time.perf_counter() - t0))
            with self._lock:
                self._cache[c] = planner
                while len(self._cache) > self.size:
                    self._cache.popitem(last=False)
        return planner

    def bound_at(self, xy: np.ndarray, confidence: float) -> np.ndarray:
        """The exact bound at points (Refusal when uncalibrated); no planner is built."""
        if self.calibration is None:
            raise uncalibrated(self.version)
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return self.calibration.bound(pts, self.mean.omap.exact(pts), confidence)

    def plan(
        self,
        start: tuple[float, float],
        goal: tuple[float, float],
        p0: float,
        confidence: float | None,
        mode: str = "fast",
        seed: int = 0,
        budget_s: float = 2.0,
    ) -> PlanResult:
        """plan() of the planner at this confidence; refusals as Refusal (mean vs bound)."""
        planner = self.get(confidence)
        try:
            return planner.plan(start, goal, p0, mode=mode, seed=seed, budget_s=budget_s)
        except PlanFailure as err:
            raise self._refusal(err, start, goal, p0, confidence) from None

    def _refusal(
        self,
        err: PlanFailure,
        start: tuple[float, float],
        goal: tuple[float, float],
        p0: float,
        confidence: float | None,
    ) -> Refusal:
        if confidence is None:
            return Refusal(err.reason, err.message, err.min_feasible_p0, err.min_feasible_p0, None)
        if err.reason not in ON_BOUND:
            mean_p0 = None
            if err.reason != "out_of_area":
                mean_p0 = self.mean.min_feasible_p0(start, goal)
            return Refusal(err.reason, err.message, err.min_feasible_p0, mean_p0, confidence)
        ex = self.mean.omap.exact(np.array([start, goal], dtype=np.float64))
        mean_p0 = self.mean.min_feasible_p0(start, goal, ex)
        bound = f"{err.min_feasible_p0!r}" if err.min_feasible_p0 is not None else "none below 1"
        mean = f"{mean_p0!r}" if mean_p0 is not None else "none below 1"
        tail = (
            f" (least p0: {bound} on the bound at confidence {confidence:g}, {mean} on the "
            "predicted outage)"
        )
        if mean_p0 is None or mean_p0 > p0:  # the mean map refuses too: say why on it
            if ex[0] > p0:
                reason, why = "start_in_outage", f"start predicted outage {ex[0]:.4f} > p0"
            elif ex[1] > p0:
                reason, why = "goal_in_outage", f"goal predicted outage {ex[1]:.4f} > p0"
            else:
                reason, why = "infeasible", "start and goal are not connected"
            msg = f"{why} = {p0:g} even on the predicted outage{tail}"
        else:
            reason = f"{err.reason}_at_confidence"
            what = {
                "start_in_outage": "the start's bound is above p0",
                "goal_in_outage": "the goal's bound is above p0",
                "infeasible": "start and goal are not connected on the bound",
            }[err.reason]
            msg = (
                f"{what} = {p0:g} at confidence {confidence:g}; the predicted outage alone "
                f"would connect them{tail}: raise p0, lower the confidence, or send "
                "confidence null"
            )
        return Refusal(reason, msg, err.min_feasible_p0, mean_p0, confidence)
