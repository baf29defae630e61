"""Path safety: plan truth-feasible pairs on the learned map, check every waypoint in truth;
the safety study (margins, Fig. 5's paths) and the planning and truth checks the trade-off
(study/tradeoff.py) shares; the pair sampling (pairs.py), the methods (methods.py) and the
verdicts (verdicts.py) are their own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from uavfl.common.scenario import Scenario
from uavfl.common.truth import TruthGrid
from uavfl.planner.core import Planner
from uavfl.study.config import StudyConfig
from uavfl.study.methods import (
    Method,
    PlannerSet,
)
from uavfl.study.pairs import Point, truth_pairs
from uavfl.study.progress import StageProgress
from uavfl.study.verdicts import Check

FIG5_P0S = (0.4, 0.05, 0.30)


@dataclass
class PathOutcome:
    """One planned (or failed) path and the TRUE outage at each of its waypoints."""

    p0: float
    plan_p0: float
    start: Point
    goal: Point
    waypoints: np.ndarray | None
    true_outage: np.ndarray | None
    length_m: float
    failure: str = ""


@dataclass
class SafetyRow:
    """One row of the safety tables: a P0 (and margin) summarised over its pairs."""

    p0: float
    margin: float
    pairs: int
    planned: int
    failures: dict[str, int]
    waypoints: int
    frac_over: tuple[float, float, float]  # > P0, > P0 + 0.02, > P0 + 0.05
    paths_over_005: float
    flight_s: float
    ratio: float
    rel_time: float  # mean flight time vs margin 0 on the pairs planned by both
    common: int = 0  # pairs planned both with and without the margin
    common_base: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    common_margin: tuple[float, float, float] = (math.nan, math.nan, math.nan)


@dataclass
class Fig5Path:
    """Fig. 5 at one P0: the pair shown (planned, or the first refused) and how many were tried."""

    p0: float
    tried: int
    chosen: PathOutcome | None
    fail: PathOutcome | None
    fig: str


@dataclass
class SafetyStudy:
    """The path-safety tables: margin 0 per P0, the same pairs with each margin, pair counts."""

    safety: list[SafetyRow]
    margin_rows: list[SafetyRow]
    pair_counts: dict[float, int]


def plan_and_check(
    planner: Planner,
    scn: Scenario,
    start: Point,
    goal: Point,
    p0: float,
    plan_p0: float,
    draws: int,
    seed: int,
    budget_s: float,
) -> PathOutcome:
    """Plan on the learned map at plan_p0; check every waypoint's TRUE outage (Monte Carlo)."""
    from uavfl.common.channel import outage_monte_carlo
    from uavfl.planner.core import PlanFailure

    try:
        res = planner.plan(start, goal, plan_p0, mode="fast", seed=seed, budget_s=budget_s)
    except PlanFailure as err:
        return PathOutcome(p0, plan_p0, start, goal, None, None, math.nan, err.reason)
    true, _se = outage_monte_carlo(
        scn, res.waypoints, draws=draws, rng=np.random.default_rng([seed, 0x7E57])
    )
    return PathOutcome(p0, plan_p0, start, goal, res.waypoints, true, res.length_m)


def fractions(outs: Sequence[PathOutcome], p0: float) -> tuple[float, float, float]:
    """Fractions of all waypoints whose TRUE outage exceeds P0, P0 + 0.02, P0 + 0.05."""
    allw = np.concatenate([o.true_outage for o in outs])  # type: ignore[misc]
    f0, f2, f5 = (float(np.mean(allw > p0 + d)) for d in (0.0, 0.02, 0.05))
    return (f0, f2, f5)


def summarise(
    p0: float,
    margin: float,
    outs: list[PathOutcome],
    v_max: float,
    base: list[PathOutcome] | None,
) -> SafetyRow:
    """One table row; with `base` (the same pairs at margin 0), also the like-for-like columns."""
    ok = [o for o in outs if o.waypoints is not None]
    fails: dict[str, int] = {}
    for o in outs:
        if o.failure:
            fails[o.failure] = fails.get(o.failure, 0) + 1
    if ok:
        allw = np.concatenate([o.true_outage for o in ok])  # type: ignore[misc]
        frac = fractions(ok, p0)
        paths = float(np.mean([np.any(o.true_outage > p0 + 0.05) for o in ok]))  # type: ignore[operator]
        flight = float(np.mean([o.length_m / v_max for o in ok]))
        ratio = float(np.mean([o.length_m / max(math.dist(o.start, o.goal), 1e-9) for o in ok]))
    else:
        allw = np.empty(0)
        frac = (math.nan, math.nan, math.nan)
        paths = flight = ratio = math.nan
    row = SafetyRow(
        p0, margin, len(outs), len(ok), fails, int(allw.size), frac, paths, flight, ratio, math.nan
    )
    if base is not None:
        # The margin loses pairs (endpoints too must meet P0 - margin): compare like with like.
        both = [
            (o, b)
            for o, b in zip(outs, base, strict=True)
            if o.waypoints is not None and b.waypoints is not None
        ]
        row.common = len(both)
        if both:
            row.rel_time = float(
                np.mean([o.length_m for o, _ in both]) / np.mean([b.length_m for _, b in both])
            )
            row.common_margin = fractions([o for o, _ in both], p0)
            row.common_base = fractions([b for _, b in both], p0)
    return row


def fig5_paths(
    planner: Planner,
    scn: Scenario,
    truth: TruthGrid,
    learned: np.ndarray,
    cfg: StudyConfig,
    rng: np.random.Generator,
) -> list[Fig5Path]:
    """Fig. 5: the farthest truth-feasible pairs first, until the learned map also joins one."""
    from uavfl.study import figures

    fig5: list[Fig5Path] = []
    for p0 in FIG5_P0S:
        cands = truth_pairs(truth, p0, 60, rng, 0.0)
        cands.sort(key=lambda ab: -math.dist(*ab))
        tried = 0
        chosen: PathOutcome | None = None
        first_fail: PathOutcome | None = None
        for a, b in cands[:8]:
            tried += 1
            o = plan_and_check(
                planner, scn, a, b, p0, p0, cfg.waypoint_draws, cfg.seed, cfg.plan_budget_s
            )
            if o.waypoints is not None:
                chosen = o
                break
            first_fail = first_fail or o
        shown = chosen or first_fail
        name = f"fig5_path_p0_{p0:.2f}.png"
        if shown is None:
            title = f"Fig. 5: P0 = {p0:g} - no truth-feasible pair on this grid"
        elif chosen is None:
            title = f"Fig. 5: P0 = {p0:g} - learned map joins none of {tried} true pairs"
        else:
            title = (
                f"Fig. 5: P0 = {p0:g}, {chosen.length_m / 1000:.2f} km, "
                f"{chosen.length_m / scn.v_max_mps:.0f} s"
            )
        figures.save_path_vs_truth(
            cfg.out / name,
            scn,
            1 - learned,
            truth.outage,
            None if chosen is None else chosen.waypoints,
            p0,
            title,
            None if shown is None else (shown.start, shown.goal),
        )
        fig5.append(Fig5Path(p0, tried, chosen, first_fail, name))
    return fig5


def safety_study(
    planner: Planner,
    scn: Scenario,
    truth: TruthGrid,
    cfg: StudyConfig,
    rng: np.random.Generator,
    rep: StageProgress,
) -> SafetyStudy:
    """Path safety at each P0, then the same pairs planned again with each safety margin."""

    def check(a: Point, b: Point, p0: float, plan_p0: float, i: int) -> PathOutcome:
        return plan_and_check(
            planner, scn, a, b, p0, plan_p0, cfg.waypoint_draws, cfg.seed + i, cfg.plan_budget_s
        )

    out = SafetyStudy([], [], {})
    total = len(cfg.p0s) * cfg.pairs * (1 + len(cfg.margins))
    with rep.task("path safety (plan on learned, check in truth)", total) as adv:
        for p0 in cfg.p0s:
            pairs = truth_pairs(truth, p0, cfg.pairs, rng, cfg.min_pair_m)
            out.pair_counts[p0] = len(pairs)
            base: list[PathOutcome] = []
            for i, (a, b) in enumerate(pairs):
                base.append(check(a, b, p0, p0, i))
                adv(1)
            out.safety.append(summarise(p0, 0.0, base, scn.v_max_mps, None))
            for m in cfg.margins:
                outs: list[PathOutcome] = []
                for i, (a, b) in enumerate(pairs):
                    outs.append(check(a, b, p0, p0 - m, i))
                    adv(1)
                out.margin_rows.append(summarise(p0, m, outs, scn.v_max_mps, base))
    return out


# --- the safety trade-off (issue 12): pairs feasible in truth with slack, several methods ----

REFINE_FACTOR = 8  # a waypoint near a threshold is re-drawn with this many times the draws


def true_outage(
    scn: Scenario, xy: np.ndarray, p0: float, draws: int, rng: np.random.Generator
) -> np.ndarray:
    """Monte Carlo true outage at waypoints; a waypoint within 3 std errors of P0, P0 + 0.02 or
    P0 + 0.05 is drawn again with REFINE_FACTOR x draws (and the two estimates pooled), so that
    the side of the threshold it falls on is not left to Monte Carlo noise."""
    from uavfl.common.channel import outage_monte_carlo

    est, se = outage_monte_carlo(scn, xy, draws=draws, rng=rng)
    se = np.maximum(se, 1.0 / draws)
    near = np.zeros(len(est), dtype=bool)
    for t in (p0, p0 + 0.02, p0 + 0.05):
        near |= np.abs(est - t) < 3.0 * se
    if near.any():
        more = REFINE_FACTOR * draws
        est2, _ = outage_monte_carlo(scn, xy[near], draws=more, rng=rng)
        est = est.copy()
        est[near] = (est[near] * draws + est2 * more) / (draws + more)
    return est


def check_pair(
    ps: PlannerSet,
    method: Method,
    scn: Scenario,
    a: Point,
    b: Point,
    p0: float,
    draws: int,
    seed: int,
    budget_s: float,
) -> Check:
    """Plan one pair with one method (seeded), then judge every waypoint in truth."""
    from uavfl.planner.core import PlanFailure

    planner = ps.for_method(method)
    try:
        res = planner.plan(a, b, p0 - method.margin, mode="fast", seed=seed, budget_s=budget_s)
    except PlanFailure as err:
        return Check(a, b, err.reason)
    # The same truth draws for a pair whatever the method: differences are the paths'.
    true = true_outage(scn, res.waypoints, p0, draws, np.random.default_rng([seed, 0x7E57]))
    pred = np.asarray(ps.mean.omap.exact(res.waypoints))
    return Check(a, b, "", res.length_m, true, pred, res.planning_ms)
