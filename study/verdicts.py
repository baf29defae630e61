"""The safety trade-off's checks and rows, the issue's targets and PASS/FAIL verdicts, and the
table cells the report and the bench print."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from uavfl.study.methods import Method
from uavfl.study.pairs import Point

# The targets, judged at DEFAULT_CONFIDENCE.
TARGET_WITHIN_002 = 0.99  # waypoints with true outage <= P0 + 0.02
TARGET_WITHIN_P0 = 0.95  # waypoints with true outage <= P0
TARGET_PLANNED = 0.95  # pairs planned
TARGET_LENGTH = 1.03  # median length / margin-free path on the same model


@dataclass
class Check:
    """One pair planned by one method, judged in truth: TRUE and predicted outage per waypoint."""

    start: Point
    goal: Point
    failure: str
    length_m: float = math.nan
    true: np.ndarray | None = None
    pred: np.ndarray | None = None
    planning_ms: float = math.nan

    @property
    def planned(self) -> bool:
        return self.true is not None


@dataclass
class TradeoffRow:
    """One method at one P0, over the same pairs as every other method of that P0."""

    p0: float
    method: Method
    pairs: int
    planned: int
    failures: dict[str, int]
    waypoints: int
    frac_over: tuple[float, float, float]  # waypoints with TRUE outage > P0, P0 + .02, P0 + .05
    paths_over_002: float  # planned paths with a waypoint > P0 + 0.02
    length_ratio: float  # median over pairs planned by both: length / no-margin length
    common: int  # pairs planned by both this method and no margin
    expected_outage_s: float  # median per path: sum of predicted outage x delta
    true_outage_s: float  # the same with the TRUE outage
    planning_ms: float  # median

    @property
    def planned_frac(self) -> float:
        return self.planned / self.pairs if self.pairs else math.nan


def tradeoff_row(
    p0: float, method: Method, checks: list[Check], base: list[Check], delta_s: float
) -> TradeoffRow:
    """Summarise one method's checks; `base` is the no-margin checks of the same pairs."""
    ok = [c for c in checks if c.planned]
    fails: dict[str, int] = {}
    for c in checks:
        if c.failure:
            fails[c.failure] = fails.get(c.failure, 0) + 1
    nan3 = (math.nan, math.nan, math.nan)
    if ok:
        allw = np.concatenate([c.true for c in ok])  # type: ignore[misc]
        frac = tuple(float(np.mean(allw > p0 + d)) for d in (0.0, 0.02, 0.05))
        over = float(np.mean([np.any(c.true > p0 + 0.02) for c in ok]))  # type: ignore[operator]
        exp_s = float(np.median([np.sum(c.pred) * delta_s for c in ok]))  # type: ignore[arg-type]
        true_s = float(np.median([np.sum(c.true) * delta_s for c in ok]))  # type: ignore[arg-type]
        ms = float(np.median([c.planning_ms for c in ok]))
    else:
        allw, frac, over, exp_s, true_s, ms = (
            np.empty(0),
            nan3,
            math.nan,
            math.nan,
            math.nan,
            math.nan,
        )
    both = [(c, b) for c, b in zip(checks, base, strict=True) if c.planned and b.planned]
    ratio = float(np.median([c.length_m / b.length_m for c, b in both])) if both else math.nan
    return TradeoffRow(
        p0,
        method,
        len(checks),
        len(ok),
        fails,
        int(allw.size),
        frac,  # type: ignore[arg-type]
        over,
        ratio,
        len(both),
        exp_s,
        true_s,
        ms,
    )


def meets_safety(row: TradeoffRow) -> bool:
    """The issue's two waypoint targets (on what was planned)."""
    f0, f2, _ = row.frac_over
    return row.planned > 0 and (1 - f2) >= TARGET_WITHIN_002 and (1 - f0) >= TARGET_WITHIN_P0


def verdicts(row: TradeoffRow) -> dict[str, tuple[bool, str]]:
    """PASS/FAIL per target of the issue for one row, with the measured value."""
    f0, f2, _ = row.frac_over
    w2, w0 = 1 - f2, 1 - f0
    return {
        f"waypoints <= P0+0.02 >= {TARGET_WITHIN_002:.0%}": (
            math.isfinite(w2) and w2 >= TARGET_WITHIN_002,
            f"{w2:.2%}" if math.isfinite(w2) else "n/a",
        ),
        f"waypoints <= P0 >= {TARGET_WITHIN_P0:.0%}": (
            math.isfinite(w0) and w0 >= TARGET_WITHIN_P0,
            f"{w0:.2%}" if math.isfinite(w0) else "n/a",
        ),
        f"pairs planned >= {TARGET_PLANNED:.0%}": (
            row.planned_frac >= TARGET_PLANNED,
            f"{row.planned}/{row.pairs} = {row.planned_frac:.0%}",
        ),
        f"median length <= {TARGET_LENGTH:g} x margin-free": (
            math.isfinite(row.length_ratio) and row.length_ratio <= TARGET_LENGTH,
            f"{row.length_ratio:.3f}" if math.isfinite(row.length_ratio) else "n/a",
        ),
    }


def tradeoff_cells(
    r: TradeoffRow,
    share: Callable[[float], str],
    num: Callable[[float, int], str],
    planned_share: bool,
    planning_ms: bool,
) -> list[str]:
    """One trade-off row as table cells, method first: shares (fractions of waypoints, paths
    and, with `planned_share`, pairs) through `share`, other numbers through `num`."""
    fails = ", ".join(f"{k}: {v}" for k, v in sorted(r.failures.items())) or "-"
    cells = [
        r.method.label,
        str(r.pairs),
        share(r.planned_frac) if planned_share else str(r.planned),
        str(r.waypoints),
        *(share(f) for f in r.frac_over),
        share(r.paths_over_002),
        num(r.length_ratio, 3),
        num(r.expected_outage_s, 1),
        num(r.true_outage_s, 1),
    ]
    return cells + ([num(r.planning_ms, 0)] if planning_ms else []) + [fails]
