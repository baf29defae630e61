"""The safety trade-off: no margin, the best fixed margin (an oracle) and the calibrated bound,
on the same pairs feasible in truth, every waypoint judged in truth (study/safety.py plans and
checks one pair; this module runs the comparison per P0)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from uavfl.common.scenario import Scenario
from uavfl.common.truth import TruthGrid
from uavfl.study.methods import (
    CONFIDENCES,
    MARGIN_GRID,
    PlannerSet,
    bound_method,
    fixed_margin,
    no_margin,
)
from uavfl.study.pairs import Point, slack_pairs
from uavfl.study.safety import check_pair
from uavfl.study.verdicts import Check, TradeoffRow, meets_safety, tradeoff_row


@dataclass
class Tradeoff:
    """The trade-off at every P0: rows per method, the chosen fixed margins and how."""

    rows: list[TradeoffRow]
    chosen_margin: dict[float, float]
    margin_rule: str
    pair_counts: dict[float, int]
    tuning_seed: int
    elapsed_s: float = 0.0
    truncated: bool = False  # the deadline stopped it: rows of later methods / P0s missing


def pick_margin(
    ps: PlannerSet,
    scn: Scenario,
    pairs: list[tuple[Point, Point]],
    p0: float,
    grid: Sequence[float],
    draws: int,
    seed: int,
    budget_s: float,
    tick: Callable[[int], None] | None = None,
) -> float:
    """The smallest margin of `grid` (ascending) whose paths on `pairs` meet the safety targets
    in truth (the largest if none does): an oracle's choice, it needs the truth."""
    base = [
        check_pair(ps, no_margin(), scn, a, b, p0, draws, seed + i, budget_s)
        for i, (a, b) in enumerate(pairs)
    ]
    if tick:
        tick(len(pairs))
    if meets_safety(tradeoff_row(p0, no_margin(), base, base, scn.delta_s)):
        return 0.0
    for m in sorted(grid):
        meth = fixed_margin(m)
        checks = [
            check_pair(ps, meth, scn, a, b, p0, draws, seed + i, budget_s)
            for i, (a, b) in enumerate(pairs)
        ]
        if tick:
            tick(len(pairs))
        if meets_safety(tradeoff_row(p0, meth, checks, base, scn.delta_s)):
            return float(m)
    return float(max(grid))


def safety_tradeoff(
    ps: PlannerSet,
    scn: Scenario,
    truth: TruthGrid,
    p0s: Sequence[float],
    n_pairs: int,
    seed: int,
    tuning_seed: int,
    confidences: Sequence[float] = CONFIDENCES,
    margin_grid: Sequence[float] = MARGIN_GRID,
    draws: int = 2000,
    budget_s: float = 2.0,
    tick: Callable[[int], None] | None = None,
    deadline: float | None = None,
) -> Tradeoff:
    """Per P0: pairs feasible in truth with slack (from `seed`), planned by no margin, by the
    best fixed margin (picked on other pairs, from `tuning_seed`) and on the calibrated bound at
    each confidence (none without a calibration); every waypoint judged against the truth.
    Past `deadline` (time.monotonic()) no new method is started: the result says truncated."""
    import time

    t0 = time.monotonic()
    rows: list[TradeoffRow] = []
    chosen: dict[float, float] = {}
    counts: dict[float, int] = {}
    truncated = False

    def late() -> bool:
        return deadline is not None and time.monotonic() > deadline

    for p0 in p0s:
        if late():
            truncated = True
            break
        # One stream per P0 and purpose: the evaluation pairs never depend on the tuning.
        pairs = slack_pairs(
            truth, p0, n_pairs, np.random.default_rng([seed, 0x5AFE, round(p0 * 1e4)])
        )
        tune = slack_pairs(
            truth, p0, n_pairs, np.random.default_rng([tuning_seed, 0x5AFE, round(p0 * 1e4)])
        )
        counts[p0] = len(pairs)
        m = pick_margin(ps, scn, tune, p0, margin_grid, draws, tuning_seed, budget_s, tick)
        chosen[p0] = m
        methods = [no_margin(), fixed_margin(m, " (oracle)")]
        if ps.calibration is not None:
            methods += [bound_method(c) for c in confidences]
        base: list[Check] = []
        for meth in methods:
            if late():
                truncated = True
                break
            checks = [
                check_pair(ps, meth, scn, a, b, p0, draws, seed + i, budget_s)
                for i, (a, b) in enumerate(pairs)
            ]
            if tick:
                tick(len(pairs))
            if not base:
                base = checks
            rows.append(tradeoff_row(p0, meth, checks, base, scn.delta_s))
    rule = (
        "the smallest margin of "
        + ", ".join(f"{g:g}" for g in sorted(margin_grid))
        + f" meeting both waypoint targets in truth on {n_pairs} other pairs per P0 (pair seed "
        f"{tuning_seed}, not the evaluation pairs): an oracle choice, it is picked with the truth"
    )
    return Tradeoff(rows, chosen, rule, counts, tuning_seed, time.monotonic() - t0, truncated)
