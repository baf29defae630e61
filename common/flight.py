"""UAV flights: each UAV's own mission area and a random-waypoint flight at <= v_max."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from uavfl.common.jit import njit
from uavfl.common.scenario import Scenario


@dataclass(frozen=True)
class MissionArea:
    """Axis-aligned rectangle [x0, x1] x [y0, y1] in metres."""

    x0: float
    y0: float
    x1: float
    y1: float

    def contains(self, xy: np.ndarray, tol: float = 1e-6) -> np.ndarray:
        xy = np.asarray(xy)
        return (
            (xy[..., 0] >= self.x0 - tol)
            & (xy[..., 0] <= self.x1 + tol)
            & (xy[..., 1] >= self.y0 - tol)
            & (xy[..., 1] <= self.y1 + tol)
        )


def mission_areas(scn: Scenario, num_uavs: int) -> list[MissionArea]:
    """Split the area among U UAVs: round(sqrt(U)) rows, cells spread evenly over the rows.

    The cells tile the whole area without overlap, so every UAV sees only its own part of the
    map (the non-IID setting of the paper).
    """
    if num_uavs < 1:
        raise ValueError("num_uavs must be >= 1")
    rows = max(1, round(math.sqrt(num_uavs)))
    per_row = [num_uavs // rows + (1 if r < num_uavs % rows else 0) for r in range(rows)]
    h = scn.length_m / rows
    cells = []
    for r, n in enumerate(per_row):
        w = scn.width_m / n
        cells += [MissionArea(c * w, r * h, (c + 1) * w, (r + 1) * h) for c in range(n)]
    return cells


class Flight:
    """A random-waypoint flight inside one mission area, measured every delta seconds.

    Consecutive measurement points are at most v_max * delta apart. The whole flight is a pure
    function of (seed, uav_id) and can be paused and resumed through state()/from_state().
    """

    def __init__(self, scn: Scenario, area: MissionArea, rng: np.random.Generator) -> None:
        self.scn = scn
        self.area = area
        self.rng = rng
        self.pos = self._random_point()
        self.target = self._random_point()
        self.count = 0  # measurements taken so far

    @classmethod
    def start(cls, scn: Scenario, uav_id: int, num_uavs: int, seed: int) -> Flight:
        if not 0 <= uav_id < num_uavs:
            raise ValueError(f"uav_id {uav_id} not in [0, {num_uavs})")
        area = mission_areas(scn, num_uavs)[uav_id]
        return cls(scn, area, np.random.default_rng([seed, uav_id, 0xF11]))

    def _random_point(self) -> np.ndarray:
        a = self.area
        return np.array([self.rng.uniform(a.x0, a.x1), self.rng.uniform(a.y0, a.y1)])

    def fly(self, n: int) -> np.ndarray:
        """The next n measurement positions, shape (n, 2)."""
        step = float(self.scn.step_m)
        out = np.empty((n, 2))
        i = 0
        while i < n:  # one leg (towards one target) per call of the kernel
            i, x, y, reached = _walk(out, i, self.pos, self.target, step)
            if reached:
                self.pos = self.target
                self.target = self._random_point()
            else:
                self.pos = np.array([x, y])
        self.count += n
        return out

    def state(self) -> dict[str, Any]:
        """JSON-serialisable state (positions, count and the generator's exact state)."""
        return {
            "area": [self.area.x0, self.area.y0, self.area.x1, self.area.y1],
            "pos": self.pos.tolist(),
            "target": self.target.tolist(),
            "count": self.count,
            "rng": self.rng.bit_generator.state,
        }

    @classmethod
    def from_state(cls, scn: Scenario, state: dict[str, Any]) -> Flight:
        obj = cls.__new__(cls)
        obj.scn = scn
        obj.area = MissionArea(*[float(v) for v in state["area"]])
        rng = np.random.default_rng()
        rng.bit_generator.state = state["rng"]
        obj.rng = rng
        obj.pos = np.array(state["pos"], dtype=np.float64)
        obj.target = np.array(state["target"], dtype=np.float64)
        obj.count = int(state["count"])
        return obj


@njit
def _walk(
    out: np.ndarray, i: int, pos: np.ndarray, target: np.ndarray, step: float
) -> tuple[int, float, float, bool]:
    """Record positions into out[i:] from `pos` towards `target`, one `step` at a time, until
    the step that reaches the target (True) or out is full (False); returns the next index and
    the position after the last step. The same float operations, in the same order, as the
    Python loop it replaced (pos + d * (step / |d|)), so flights are bit for bit unchanged;
    compiled, 8,000 positions cost well under a millisecond instead of 27-57 ms per UAV a round."""
    px, py = pos[0], pos[1]
    tx, ty = target[0], target[1]
    n = out.shape[0]
    while i < n:
        out[i, 0] = px
        out[i, 1] = py
        i += 1
        dx, dy = tx - px, ty - py
        dist = np.hypot(dx, dy)
        if dist <= step:
            return i, tx, ty, True
        f = step / dist
        px, py = px + dx * f, py + dy * f
    return i, px, py, False
