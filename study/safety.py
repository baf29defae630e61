"""Path safety: truth-feasible pairs, plan on the learned map, check every waypoint in truth."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from uavfl.common.calibration import Calibration
from uavfl.common.model import ModelSpec
from uavfl.common.scenario import Scenario
from uavfl.common.truth import TruthGrid
from uavfl.planner.core import Planner
from uavfl.study.config import StudyConfig
from uavfl.study.progress import StageProgress

Point = tuple[float, float]
Weights = dict[str, np.ndarray]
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


def truth_components(truth: TruthGrid, p0: float) -> tuple[np.ndarray, int]:
    """Connected regions of the TRUE map at p0 (4-neighbour cells of the truth grid)."""
    from scipy import ndimage

    lab, k = ndimage.label(truth.outage <= p0)
    return lab, int(k)


def truth_pairs(
    truth: TruthGrid, p0: float, n: int, rng: np.random.Generator, min_dist: float
) -> list[tuple[Point, Point]]:
    """n random start/goal pairs feasible in truth: two cells of one connected region.

    A region is chosen with probability proportional to its size squared (the law of a
    uniformly random pair of connected cells); pairs closer than min_dist are redrawn.
    """
    lab, k = truth_components(truth, p0)
    if k == 0:
        return []
    flat = lab.ravel()
    sizes = np.bincount(flat, minlength=k + 1)[1:].astype(np.float64)
    cells = [np.flatnonzero(flat == c + 1) for c in range(k)]
    prob = sizes**2 / np.sum(sizes**2)
    nx = truth.xs.size
    out: list[tuple[Point, Point]] = []
    for _ in range(200 * n):  # bounded: small regions may never give a far enough pair
        if len(out) >= n:
            break
        c = int(rng.choice(k, p=prob))
        a, b = rng.choice(cells[c], size=2)
        pa = (float(truth.xs[a % nx]), float(truth.ys[a // nx]))
        pb = (float(truth.xs[b % nx]), float(truth.ys[b // nx]))
        if math.dist(pa, pb) >= min_dist:
            out.append((pa, pb))
    return out


def build_planner(spec: ModelSpec, weights: Weights, scn: Scenario, raster_m: float) -> Planner:
    """A planner over the learned model's outage map, rastered at raster_m."""
    from uavfl.common.model import build_model, set_weights
    from uavfl.planner.outage_map import build_map, model_outage_fn

    model = build_model(spec)
    set_weights(model, weights)
    omap = build_map(model_outage_fn(model), scn.width_m, scn.length_m, raster_m)
    return Planner(omap, scn.step_m)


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

SLACK = 0.05  # pairs: both ends and a connecting region at true outage <= P0 - SLACK
SLACK_PAIR_M = 2000.0  # least start-goal distance, where the region allows it
CONFIDENCES = (0.9, 0.95, 0.99)
DEFAULT_CONFIDENCE = 0.95
MARGIN_GRID = (0.01, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1, 0.15)
# The targets, judged at DEFAULT_CONFIDENCE.
TARGET_WITHIN_002 = 0.99  # waypoints with true outage <= P0 + 0.02
TARGET_WITHIN_P0 = 0.95  # waypoints with true outage <= P0
TARGET_PLANNED = 0.95  # pairs planned
TARGET_LENGTH = 1.03  # median length / margin-free path on the same model
REFINE_FACTOR = 8  # a waypoint near a threshold is re-drawn with this many times the draws


def slack_pairs(
    truth: TruthGrid,
    p0: float,
    n: int,
    rng: np.random.Generator,
    slack: float = SLACK,
    min_dist: float = SLACK_PAIR_M,
) -> list[tuple[Point, Point]]:
    """n pairs feasible in truth with slack: two cells of one connected region of the TRUE map
    at p0 - slack (so both ends too are at true outage <= p0 - slack), >= min_dist apart, or,
    in a region whose diameter (largest distance between two of its cells) is below min_dist,
    at least half its diameter apart.

    A region is drawn with probability proportional to its size squared (the law of a uniformly
    random connected pair of cells); then a start uniformly among its cells that have a cell far
    enough, and a goal uniformly among the cells far enough from that start. O(cells x hull).
    """
    from scipy.spatial import ConvexHull, QhullError

    lab, k = truth_components(truth, p0 - slack)
    if k == 0 or n <= 0:
        return []
    flat = lab.ravel()
    nx = truth.xs.size
    sizes = np.bincount(flat, minlength=k + 1)[1:].astype(np.float64)
    prob = sizes**2 / np.sum(sizes**2)
    cells = [np.flatnonzero(flat == c + 1) for c in range(k)]
    xy = np.column_stack(
        [truth.xs[np.arange(flat.size) % nx], truth.ys[np.arange(flat.size) // nx]]
    )
    # per region: its cells' positions, each cell's farthest distance within it, the need
    prep: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
    out: list[tuple[Point, Point]] = []
    for c in rng.choice(k, size=n, p=prob):
        c = int(c)
        if c not in prep:
            pts = xy[cells[c]]
            try:  # the farthest cell from any point is a vertex of the convex hull
                ext = pts[ConvexHull(pts).vertices] if len(pts) >= 3 else pts
            except QhullError:  # collinear cells
                ext = pts
            far = np.max(np.hypot(*(pts[:, None, :] - ext[None, :, :]).transpose(2, 0, 1)), axis=1)
            diameter = float(far.max())
            prep[c] = (pts, far, min_dist if diameter >= min_dist else 0.5 * diameter)
        pts, far, need = prep[c]
        a = pts[rng.choice(np.flatnonzero(far >= need))]
        d = np.hypot(*(pts - a).T)
        b = pts[rng.choice(np.flatnonzero(d >= need))]
        out.append(((float(a[0]), float(a[1])), (float(b[0]), float(b[1]))))
    return out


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
    calibration: Calibration | None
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
    spec: ModelSpec, weights: Weights, scn: Scenario, raster_m: float, cal: Calibration | None
) -> PlannerSet:
    """The planners of one model: mean map rastered at raster_m, bounds from `cal`."""
    return PlannerSet(build_planner(spec, weights, scn, raster_m), cal, scn.step_m)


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
