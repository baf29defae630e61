"""`uavfl reproduce`: the paper's figures, FL vs baselines, and path safety against the truth."""

from __future__ import annotations

import math
import platform
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.runconfig import OPTIMIZERS, RunSettings
from uavfl.common.scenario import Scenario

ENGINES = ("simulation", "inprocess")
FIG5_P0S = (0.4, 0.05, 0.30)


@dataclass(frozen=True)
class StudyConfig:
    """Every size of the study; `quick()` is the reduced version the CI test runs."""

    out: Path
    work: Path
    seed: int = 0
    scenario: str = ""
    num_uavs: int = 10
    rounds: int = 40
    local_steps: int = 10
    measurements: int = 500
    # The project's training defaults (Adam + cosine decay); `--optimizer sgd --lr 0.05` is the
    # paper's plain SGD, which needs far more than 40 rounds for a usable map.
    optimizer: str = RunSettings().optimizer
    learning_rate: float = RunSettings().learning_rate
    fl_check: bool = True
    fl_engine: str = "simulation"
    sweep_engine: str = "simulation"
    sweep_rounds: int = 20
    h_values: tuple[int, ...] = (1, 5, 10, 20)
    u_values: tuple[int, ...] = (2, 5, 10, 20)
    truth_n: int = 100
    truth_draws: int = 2000
    eval_grid: int = 40
    eval_draws: int = 1000
    raster_m: float = 10.0
    pairs: int = 50
    p0s: tuple[float, ...] = (0.2, 0.3, 0.4)
    margins: tuple[float, ...] = (0.02, 0.05, 0.1)
    waypoint_draws: int = 2000
    min_pair_m: float = 500.0
    plan_budget_s: float = 2.0
    quick: bool = False
    command: str = ""

    def __post_init__(self) -> None:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(msg)

        need(self.fl_engine in ENGINES, f"--fl-engine must be one of {ENGINES}")
        need(self.sweep_engine in ENGINES, f"--sweep-engine must be one of {ENGINES}")
        need(self.num_uavs >= 1, "--uavs must be >= 1")
        need(self.rounds >= 1 and self.sweep_rounds >= 1, "--rounds/--sweep-rounds must be >= 1")
        need(self.local_steps >= 1 and self.measurements >= 1, "--local-steps/--measurements >= 1")
        need(self.optimizer in OPTIMIZERS, f"--optimizer must be one of {OPTIMIZERS}")
        need(math.isfinite(self.learning_rate) and self.learning_rate > 0, "--lr must be > 0")
        need(bool(self.h_values) and min(self.h_values) >= 1, "--h-values: integers >= 1")
        need(bool(self.u_values) and min(self.u_values) >= 1, "--u-values: integers >= 1")
        need(self.truth_n >= 10, "--truth-grid must be >= 10")
        need(self.truth_draws >= 100 and self.waypoint_draws >= 100, "draws must be >= 100")
        need(self.pairs >= 1, "--pairs must be >= 1")
        need(all(0 < p < 1 for p in self.p0s), "--p0s must lie in (0, 1)")
        need(all(0 < m < min(self.p0s) for m in self.margins), "--margins in (0, min P0)")
        need(math.isfinite(self.raster_m) and 5 <= self.raster_m <= 200, "--raster in [5, 200] m")
        need(self.plan_budget_s > 0 and self.min_pair_m >= 0, "budget > 0, min pair distance >= 0")

    @classmethod
    def quick_defaults(cls, out: Path, work: Path) -> StudyConfig:
        """A few minutes here: one small Flower run, sweeps in one process, few pairs."""
        return cls(
            out=out,
            work=work,
            num_uavs=4,
            rounds=5,
            local_steps=10,
            measurements=200,
            # Adam: 200 steps give a map with real contrast; SGD at 0.05 stays nearly flat.
            optimizer="adam",
            learning_rate=0.003,
            fl_engine="simulation",
            sweep_engine="inprocess",
            sweep_rounds=3,
            truth_n=40,
            truth_draws=400,
            eval_grid=10,
            eval_draws=100,
            raster_m=50.0,
            pairs=3,
            margins=(0.05,),
            waypoint_draws=300,
            plan_budget_s=1.0,
            quick=True,
        )


# ----------------------------------------------------------------------------- progress


class Reporter:
    """Stage lines and rich progress bars on stderr."""

    def __init__(self) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        self.console = Console(stderr=True)
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=self.console,
            transient=True,
            disable=not sys.stderr.isatty(),
        )
        self.t0 = time.monotonic()

    def say(self, msg: str) -> None:
        self.console.print(f"[dim]{time.monotonic() - self.t0:7.1f}s[/] {msg}")

    @contextmanager
    def task(self, name: str, total: int) -> Iterator[Callable[[int], None]]:
        t = time.monotonic()
        self.say(f"{name} ...")
        with self.progress:
            tid = self.progress.add_task(name, total=total)

            def advance(n: int = 1) -> None:
                self.progress.advance(tid, n)

            yield advance
            self.progress.remove_task(tid)
        self.say(f"{name}: done in {time.monotonic() - t:.1f} s")


# ----------------------------------------------------------------------------- training


def run_settings(cfg: StudyConfig, uavs: int, steps: int, rounds: int, out: Path) -> RunSettings:
    return RunSettings(
        num_uavs=uavs,
        num_server_rounds=rounds,
        local_steps=steps,
        measurements_per_round=cfg.measurements,
        optimizer=cfg.optimizer,
        learning_rate=cfg.learning_rate,
        seed=cfg.seed,
        scenario=cfg.scenario,
        out_dir=str(out),
        eval_grid=cfg.eval_grid,
        eval_draws=cfg.eval_draws,
    )


@dataclass
class Curve:
    label: str
    losses: list[float]
    engine: str
    rows: list[dict[str, Any]] = field(default_factory=list)


def train_curve(
    scn: Scenario, rs: RunSettings, engine: str, label: str, rep: Reporter
) -> tuple[Curve, Any]:
    """One training (Flower simulation runtime or in-process); returns its curve and weights."""
    from uavfl.common.modelfile import load_model
    from uavfl.server.launcher import train_local

    desc = f"{label}: U={rs.num_uavs} H={rs.local_steps} R={rs.num_server_rounds} ({engine})"
    with rep.task(desc, rs.num_server_rounds) as adv:
        if engine == "simulation":
            res = train_local(
                rs,
                "simulation",
                on_round=lambda _row: adv(1),
                on_event=lambda m: rep.say(f"  [dim]{m}[/]"),
            )
            model, _meta = load_model(Path(rs.out_dir) / "global_model.safetensors")
            from uavfl.common.model import get_weights

            curve = Curve(label, [float(r["train_loss"]) for r in res.rows], engine, res.rows)
            return curve, get_weights(model)
        from uavfl.study import emulate

        tr = emulate.federated(scn, rs, Path(rs.out_dir), on_round=lambda _r: adv(1))
        return Curve(label, tr.losses, engine), tr.weights


# ----------------------------------------------------------------------------- evaluation


def predict(spec: Any, weights: dict[str, np.ndarray], xy: np.ndarray) -> np.ndarray:
    from uavfl.common.model import build_model, predict_outage, set_weights

    model = build_model(spec)
    set_weights(model, weights)
    return predict_outage(model, xy)


ERR_KEYS = ("mae", "max_err", "brier")


def errors_outside(
    pred: np.ndarray, truth: np.ndarray, masks: Sequence[np.ndarray]
) -> dict[str, float]:
    """Mean over UAVs u of the errors over the points outside u's own mission area."""
    from uavfl.common.truth import map_errors

    per = [map_errors(pred[m], truth[m]) for m in masks if m.any()]
    return {k: float(np.mean([e[k] for e in per])) for k in ERR_KEYS}


@dataclass
class ErrRow:
    name: str
    whole: dict[str, float]
    outside: dict[str, float]


def compare_training(
    scn: Scenario,
    cfg: StudyConfig,
    rs: RunSettings,
    truth: Any,
    fl_weights: dict[str, np.ndarray],
    fl_engine: str,
    rep: Reporter,
) -> tuple[list[ErrRow], dict[str, Any]]:
    """FL vs centralised vs local-only (same data streams, seeds and SGD step counts)."""
    from uavfl.common.flight import mission_areas
    from uavfl.common.truth import map_errors
    from uavfl.study import emulate

    pts = truth.points
    t = truth.outage.ravel()
    areas = mission_areas(scn, rs.num_uavs)
    outside = [~a.contains(pts) for a in areas]
    base = Path(cfg.work) / "baselines"
    R = rs.num_server_rounds
    rows: list[ErrRow] = []
    first = emulate._init(scn, rs)[0].spec

    def single(name: str, w: dict[str, np.ndarray]) -> ErrRow:
        p = predict(first, w, pts)
        return ErrRow(name, map_errors(p, t), errors_outside(p, t, outside))

    engine_name = "Flower simulation runtime" if fl_engine == "simulation" else "in-process"
    rows.append(single(f"Federated, FedAvg ({engine_name})", fl_weights))
    extra: dict[str, Any] = {}
    if fl_engine == "simulation" and cfg.fl_check:
        with rep.task("federated, in-process (check of the harness)", R) as adv:
            tr = emulate.federated(scn, rs, base / "fl", lambda _r: adv(1))
        rows.append(single("Federated, FedAvg (in-process, same algorithm)", tr.weights))
        extra["fl_inprocess_losses"] = tr.losses
    with rep.task("centralised (all data pooled, same steps)", R) as adv:
        ce = emulate.centralised(scn, rs, base / "central", lambda _r: adv(1))
    rows.append(single("Centralised (all data pooled, R x H steps)", ce.weights))
    with rep.task(f"local-only ({rs.num_uavs} UAVs alone)", R) as adv:
        locs = emulate.local_only(scn, rs, base / "local", lambda _r: adv(1))
    per = []
    for i, lt in enumerate(locs):
        p = predict(first, lt.weights, pts)
        per.append((map_errors(p, t), map_errors(p[outside[i]], t[outside[i]])))
    best = int(np.argmin([w["mae"] for w, _ in per]))
    rows.append(ErrRow(f"Local-only, best UAV (UAV {best})", per[best][0], per[best][1]))
    mean_w = {k: float(np.mean([w[k] for w, _ in per])) for k in ERR_KEYS}
    mean_o = {k: float(np.mean([o[k] for _, o in per])) for k in ERR_KEYS}
    rows.append(ErrRow(f"Local-only, mean over {rs.num_uavs} UAVs", mean_w, mean_o))
    extra["central_losses"] = ce.losses
    return rows, extra


# ----------------------------------------------------------------------------- planning


def truth_components(truth: Any, p0: float) -> tuple[np.ndarray, int]:
    """Connected regions of the TRUE map at p0 (4-neighbour cells of the truth grid)."""
    from scipy import ndimage

    lab, k = ndimage.label(truth.outage <= p0)
    return lab, int(k)


def truth_pairs(
    truth: Any, p0: float, n: int, rng: np.random.Generator, min_dist: float
) -> list[tuple[tuple[float, float], tuple[float, float]]]:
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
    out: list[tuple[tuple[float, float], tuple[float, float]]] = []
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


def build_planner(spec: Any, weights: dict[str, np.ndarray], scn: Scenario, raster_m: float) -> Any:
    from uavfl.common.model import build_model, set_weights
    from uavfl.planner.core import Planner
    from uavfl.planner.outage_map import build_map, model_outage_fn

    model = build_model(spec)
    set_weights(model, weights)
    omap = build_map(model_outage_fn(model), scn.width_m, scn.length_m, raster_m)
    return Planner(omap, scn.step_m)


@dataclass
class PathOutcome:
    p0: float
    plan_p0: float
    start: tuple[float, float]
    goal: tuple[float, float]
    waypoints: np.ndarray | None
    true_outage: np.ndarray | None
    length_m: float
    failure: str = ""


def plan_and_check(
    planner: Any,
    scn: Scenario,
    start: tuple[float, float],
    goal: tuple[float, float],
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


@dataclass
class SafetyRow:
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


def summarise(
    p0: float,
    margin: float,
    outs: list[PathOutcome],
    v_max: float,
    base: list[PathOutcome] | None,
) -> SafetyRow:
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


def fractions(outs: Sequence[PathOutcome], p0: float) -> tuple[float, float, float]:
    """Fractions of all waypoints whose TRUE outage exceeds P0, P0 + 0.02, P0 + 0.05."""
    allw = np.concatenate([o.true_outage for o in outs])  # type: ignore[misc]
    f0, f2, f5 = (float(np.mean(allw > p0 + d)) for d in (0.0, 0.02, 0.05))
    return (f0, f2, f5)


# ----------------------------------------------------------------------------- report


def fmt(x: float, nd: int = 4) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{nd}f}"


def md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def final_loss(losses: Sequence[float], k: int = 3) -> float:
    """Mean of the last k rounds' training loss (one round is noisy)."""
    return float(np.mean(losses[-k:]))


# ----------------------------------------------------------------------------- the study


def run_study(cfg: StudyConfig) -> Path:
    """Train, compare, plan, draw; returns the report path. Every number is computed here."""
    from uavfl.common.flight import mission_areas
    from uavfl.common.scenario import load_scenario
    from uavfl.common.truth import truth_grid
    from uavfl.study import figures

    rep = Reporter()
    t_start = time.monotonic()
    cfg.out.mkdir(parents=True, exist_ok=True)
    cfg.work.mkdir(parents=True, exist_ok=True)
    scn = load_scenario(cfg.scenario or None)
    with rep.task(f"ground truth {cfg.truth_n}x{cfg.truth_n}, {cfg.truth_draws} draws", 1) as adv:
        truth = truth_grid(scn, n=cfg.truth_n, draws=cfg.truth_draws)
        adv(1)
    figs: dict[str, str] = {}
    figs["fig2a"] = figures.save_layout(cfg.out / "fig2a_layout.png", scn).name

    # --- the main federation (Fig. 2b, the comparison table, the planner's model)
    rs_main = run_settings(cfg, cfg.num_uavs, cfg.local_steps, cfg.rounds, cfg.work / "fl-main")
    main_curve, fl_w = train_curve(scn, rs_main, cfg.fl_engine, "main federation", rep)
    from uavfl.study.emulate import _init

    spec = _init(scn, rs_main)[0].spec
    learned = predict(spec, fl_w, truth.points).reshape(truth.outage.shape)
    figs["fig2b"] = figures.save_learned_vs_truth(
        cfg.out / "fig2b_learned_vs_truth.png", scn, learned, truth.outage
    ).name

    # --- sweeps (Fig. 3: H, Fig. 4: U)
    sweeps: dict[str, dict[int, Curve]] = {"H": {}, "U": {}}
    for key, values in (("H", cfg.h_values), ("U", cfg.u_values)):
        for v in values:
            u, h = (cfg.num_uavs, v) if key == "H" else (v, cfg.local_steps)
            same_as_main = (
                u == cfg.num_uavs
                and h == cfg.local_steps
                and cfg.sweep_rounds == cfg.rounds
                and cfg.sweep_engine == cfg.fl_engine
            )
            other = sweeps["U" if key == "H" else "H"]
            reuse = next(
                (c for c in other.values() if c.label == f"U={u} H={h}"), None
            )  # the (U, H) shared by both sweeps runs once
            if same_as_main:
                sweeps[key][v] = Curve(f"U={u} H={h}", main_curve.losses, main_curve.engine)
            elif reuse is not None:
                sweeps[key][v] = reuse
            else:
                rs = run_settings(cfg, u, h, cfg.sweep_rounds, cfg.work / f"sweep-U{u}-H{h}")
                c, _w = train_curve(scn, rs, cfg.sweep_engine, f"sweep {key}={v}", rep)
                c.label = f"U={u} H={h}"
                sweeps[key][v] = c
    figs["fig3"] = figures.save_curves(
        cfg.out / "fig3_loss_vs_H.png",
        {f"H = {h}": c.losses for h, c in sweeps["H"].items()},
        f"Fig. 3: training loss vs round, U = {cfg.num_uavs}",
        "training loss (cross-entropy)",
    ).name
    figs["fig4"] = figures.save_curves(
        cfg.out / "fig4_loss_vs_U.png",
        {f"U = {u}": c.losses for u, c in sweeps["U"].items()},
        f"Fig. 4: training loss vs round, H = {cfg.local_steps}",
        "training loss (cross-entropy)",
    ).name

    # --- FL vs centralised vs local-only
    err_rows, extra = compare_training(scn, cfg, rs_main, truth, fl_w, cfg.fl_engine, rep)

    # --- planner on the learned model
    with rep.task(f"planner raster {cfg.raster_m:g} m on the learned model", 1) as adv:
        planner = build_planner(spec, fl_w, scn, cfg.raster_m)
        adv(1)
    rng = np.random.default_rng([cfg.seed, 0x9A1F])

    # Fig. 5: the farthest truth-feasible pairs first, until the learned map also joins one.
    fig5: list[dict[str, Any]] = []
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
        figs[f"fig5_{p0:.2f}"] = name
        fig5.append({"p0": p0, "tried": tried, "chosen": chosen, "fail": first_fail, "fig": name})

    # Path safety at each P0, then the same pairs with a safety margin below P0.
    safety: list[SafetyRow] = []
    margin_rows: list[SafetyRow] = []
    pair_counts: dict[float, int] = {}
    total = len(cfg.p0s) * cfg.pairs * (1 + len(cfg.margins))
    with rep.task("path safety (plan on learned, check in truth)", total) as adv:
        for p0 in cfg.p0s:
            pairs = truth_pairs(truth, p0, cfg.pairs, rng, cfg.min_pair_m)
            pair_counts[p0] = len(pairs)
            base: list[PathOutcome] = []
            for i, (a, b) in enumerate(pairs):
                base.append(
                    plan_and_check(
                        planner,
                        scn,
                        a,
                        b,
                        p0,
                        p0,
                        cfg.waypoint_draws,
                        cfg.seed + i,
                        cfg.plan_budget_s,
                    )
                )
                adv(1)
            safety.append(summarise(p0, 0.0, base, scn.v_max_mps, None))
            for m in cfg.margins:
                outs = []
                for i, (a, b) in enumerate(pairs):
                    outs.append(
                        plan_and_check(
                            planner,
                            scn,
                            a,
                            b,
                            p0,
                            p0 - m,
                            cfg.waypoint_draws,
                            cfg.seed + i,
                            cfg.plan_budget_s,
                        )
                    )
                    adv(1)
                margin_rows.append(summarise(p0, m, outs, scn.v_max_mps, base))

    report = write_report(
        cfg,
        scn,
        truth,
        main_curve,
        sweeps,
        err_rows,
        extra,
        fig5,
        safety,
        margin_rows,
        pair_counts,
        figs,
        time.monotonic() - t_start,
        len(mission_areas(scn, cfg.num_uavs)),
    )
    rep.say(f"report written: {report}")
    return report


def write_report(
    cfg: StudyConfig,
    scn: Scenario,
    truth: Any,
    main_curve: Curve,
    sweeps: dict[str, dict[int, Curve]],
    err_rows: list[ErrRow],
    extra: dict[str, Any],
    fig5: list[dict[str, Any]],
    safety: list[SafetyRow],
    margin_rows: list[SafetyRow],
    pair_counts: dict[float, int],
    figs: dict[str, str],
    elapsed_s: float,
    n_areas: int,
) -> Path:
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    L: list[str] = []
    L.append(f"# uavfl reproduce{' (--quick)' if cfg.quick else ''}")
    L.append("")
    L.append(f"Command: `{cfg.command or 'uavfl reproduce'}`  ")
    L.append(f"Date: {now}; wall time {elapsed_s / 60:.1f} min on {platform.node()}.")
    L.append("")
    L.append(
        f"Scenario {scn.name} ({len(scn.gbs)} GBSs, sha256 {scn.sha256[:12]}). Main federation: "
        f"U = {cfg.num_uavs}, R = {cfg.rounds}, H = {cfg.local_steps}, "
        f"{cfg.measurements} new measurements per UAV per round, optimizer {cfg.optimizer} "
        f"(lr {cfg.learning_rate:g}), seed {cfg.seed}, engine "
        f"{cfg.fl_engine}. Sweeps: R = {cfg.sweep_rounds}, engine {cfg.sweep_engine}. Ground "
        f"truth: {cfg.truth_n} x {cfg.truth_n} grid, {cfg.truth_draws} Monte Carlo draws per "
        f"point. Planner raster {cfg.raster_m:g} m; waypoints checked with "
        f"{cfg.waypoint_draws} draws each."
    )
    if cfg.quick:
        L.append("")
        L.append(
            "**--quick**: reduced sizes for CI; the numbers below show the pipeline works, "
            "not the paper's results."
        )
    L.append("")
    L.append("## Fig. 2")
    L.append("")
    L.append(f"![Fig. 2a]({figs['fig2a']})")
    L.append("")
    L.append(f"![Fig. 2b]({figs['fig2b']})")
    L.append("")
    last = main_curve.rows[-1] if main_curve.rows else None
    if last:
        L.append(
            f"The federation's own evaluation after round {last['round']} "
            f"({cfg.eval_grid} x {cfg.eval_grid} grid): "
            + ", ".join(f"{k} {fmt(float(last[k]))}" for k in ("mae", "max_err", "brier"))
            + "."
        )
        L.append("")
    L.append("## Fig. 3 and Fig. 4: training loss")
    L.append("")
    L.append(f"![Fig. 3]({figs['fig3']})")
    L.append("")
    L.append(f"![Fig. 4]({figs['fig4']})")
    L.append("")
    k = min(3, cfg.sweep_rounds)
    L.append(f"Final training loss (mean of the last {k} rounds):")
    L.append("")
    rows = []
    for key in ("H", "U"):
        for v, c in sweeps[key].items():
            rows.append([key, str(v), c.label, c.engine, fmt(final_loss(c.losses, k))])
    L.append(md_table(["sweep", "value", "run", "engine", "final loss"], rows))
    L.append("")
    for key, trend in (("H", "falls as H grows"), ("U", "falls as U grows")):
        vals = [final_loss(c.losses, k) for _, c in sorted(sweeps[key].items())]
        if len(vals) >= 2:
            mono = all(b <= a for a, b in zip(vals, vals[1:], strict=False))
            L.append(
                f"- Loss {trend}: {'yes' if mono else 'not monotonically'} "
                f"(from {fmt(vals[0])} at {key} = {min(sweeps[key])} to {fmt(vals[-1])} at "
                f"{key} = {max(sweeps[key])})."
            )
    if "fl_inprocess_losses" in extra and main_curve.losses:
        a = np.asarray(main_curve.losses)
        b = np.asarray(extra["fl_inprocess_losses"])
        L.append(
            f"- The in-process FedAvg (used for the baselines) against the Flower run, same "
            f"seeds: largest per-round loss difference {fmt(float(np.max(np.abs(a - b))))}."
        )
    L.append("")
    L.append("## Federated vs centralised vs local-only (against the ground truth)")
    L.append("")
    L.append(
        f"Same data streams and seeds; every model gets R x H = {cfg.rounds * cfg.local_steps} "
        f"{cfg.optimizer} steps of batch 500 (the federation: per UAV, then averaged). "
        f"'Outside own area' is the mean over the {n_areas} UAVs of the "
        "error over the part of the map that UAV never visited (its mission area removed); for "
        "a local-only model that is exactly where it has no data."
    )
    L.append("")
    hdr = [
        "model",
        "MAE",
        "max error",
        "Brier",
        "MAE outside own area",
        "max error outside",
        "Brier outside",
    ]
    L.append(
        md_table(
            hdr,
            [
                [r.name]
                + [fmt(r.whole[k]) for k in ERR_KEYS]
                + [fmt(r.outside[k]) for k in ERR_KEYS]
                for r in err_rows
            ],
        )
    )
    L.append("")
    L.append(
        "Brier is the expected Brier score of a one-draw connectivity label, "
        "E[(P - l)^2] with l ~ Bernoulli(true outage); it is bounded below by the label "
        "noise, not by 0."
    )
    L.append("")
    L.append("## Fig. 5: paths on the learned map")
    L.append("")
    for f in fig5:
        po: PathOutcome | None = f["chosen"]
        L.append(f"![Fig. 5, P0 = {f['p0']:g}]({f['fig']})")
        L.append("")
        if po is not None and po.true_outage is not None and po.waypoints is not None:
            L.append(
                f"- P0 = {f['p0']:g}: start ({po.start[0]:.0f}, {po.start[1]:.0f}) m, goal "
                f"({po.goal[0]:.0f}, {po.goal[1]:.0f}) m, feasible in truth; path "
                f"{po.length_m:.0f} m ({po.length_m / scn.v_max_mps:.0f} s, straight line "
                f"{math.dist(po.start, po.goal):.0f} m), {len(po.waypoints)} waypoints, max TRUE "
                f"outage {fmt(float(po.true_outage.max()))}, "
                f"{int(np.sum(po.true_outage > f['p0']))} waypoint(s) above P0 in truth."
            )
            if f["tried"] > 1:
                L.append(
                    f"  The learned map disagrees with the truth on the {f['tried'] - 1} "
                    f"farther pair(s) tried first."
                )
        elif f["fail"] is not None:
            o = f["fail"]
            L.append(
                f"- P0 = {f['p0']:g}: the learned map disagrees with the truth: none of the "
                f"{f['tried']} truth-feasible pairs tried is feasible on it (first: "
                f"{o.failure}, start ({o.start[0]:.0f}, {o.start[1]:.0f}), goal "
                f"({o.goal[0]:.0f}, {o.goal[1]:.0f}))."
            )
        else:
            L.append(f"- P0 = {f['p0']:g}: no connected cell in the truth grid.")
        L.append("")
    L.append("## Path safety (planned on the learned map, checked against the truth)")
    L.append("")
    L.append(
        f"Up to {cfg.pairs} random start/goal pairs per P0, each feasible in truth (both in "
        f"one connected region of the truth grid, >= {cfg.min_pair_m:.0f} m apart), planned "
        "with the RRT* (fast mode) on the learned model; the TRUE outage of every waypoint "
        f"by Monte Carlo ({cfg.waypoint_draws} draws, std error <= "
        f"{0.5 / math.sqrt(cfg.waypoint_draws):.3f}). Fractions are over all waypoints of "
        "the planned paths; time ratio = path length / straight line."
    )
    L.append("")
    shdr = [
        "P0",
        "pairs",
        "planned",
        "not planned (reason: n)",
        "waypoints",
        "frac > P0",
        "frac > P0+0.02",
        "frac > P0+0.05",
        "paths with a waypoint > P0+0.05",
        "mean flight time s",
        "time / straight line",
    ]

    def srow(s: SafetyRow, with_margin: bool) -> list[str]:
        fails = ", ".join(f"{k}: {v}" for k, v in sorted(s.failures.items())) or "-"
        head = [f"{s.p0:g}"] + ([f"{s.margin:g}"] if with_margin else [])
        return (
            head
            + [
                str(s.pairs),
                str(s.planned),
                fails,
                str(s.waypoints),
                fmt(s.frac_over[0]),
                fmt(s.frac_over[1]),
                fmt(s.frac_over[2]),
                fmt(s.paths_over_005),
                fmt(s.flight_s, 1),
                fmt(s.ratio, 3),
            ]
            + (
                [str(s.common)]
                + [
                    fmt(x)
                    for pair in zip(s.common_base, s.common_margin, strict=True)
                    for x in pair
                ]
                + [fmt(s.rel_time, 3)]
                if with_margin
                else []
            )
        )

    L.append(md_table(shdr, [srow(s, False) for s in safety]))
    L.append("")
    short = [p for p, n in pair_counts.items() if n < cfg.pairs]
    if short:
        L.append(
            f"Fewer truth-feasible pairs than asked at P0 = {', '.join(f'{p:g}' for p in short)} "
            f"(regions smaller than {cfg.min_pair_m:.0f} m on this grid)."
        )
        L.append("")
    L.append("### Safety margin: plan at P0 - margin, judge against P0")
    L.append("")
    worst = max((s.frac_over[1] for s in safety if math.isfinite(s.frac_over[1])), default=0.0)
    L.append(
        f"Without a margin, up to {fmt(worst)} of the waypoints exceed P0 + 0.02 in truth"
        + "; the same pairs were planned again below P0. A margin also needs the endpoints "
        "below P0 - margin on the learned map, so it loses pairs: the '(common)' columns and "
        "'time vs no margin' compare the pairs planned both ways."
    )
    L.append("")
    mhdr = (
        shdr[:1]
        + ["margin"]
        + shdr[1:]
        + ["common pairs"]
        + [
            f"{w}: frac > {t} (common)"
            for t in ("P0", "P0+0.02", "P0+0.05")
            for w in ("no margin", "margin")
        ]
        + ["time vs no margin"]
    )
    L.append(md_table(mhdr, [srow(s, True) for s in margin_rows]))
    L.append("")
    for m in margin_rows:
        if m.common and math.isfinite(m.common_base[1]):
            L.append(
                f"- P0 = {m.p0:g}, margin {m.margin:g}: on the {m.common} pairs planned both "
                f"ways, waypoints above P0 in truth {fmt(m.common_base[0])} -> "
                f"{fmt(m.common_margin[0])}, above P0 + 0.02 {fmt(m.common_base[1])} -> "
                f"{fmt(m.common_margin[1])}, above P0 + 0.05 {fmt(m.common_base[2])} -> "
                f"{fmt(m.common_margin[2])}; flight time x {fmt(m.rel_time, 3)}; "
                f"{m.planned}/{m.pairs} pairs planned (without margin: "
                f"{next(s.planned for s in safety if s.p0 == m.p0)})."
            )
    L.append("")
    L.append(
        f"Generated by `uavfl reproduce` (Python {platform.python_version()}); every number "
        "above is computed by the run."
    )
    path = cfg.out / "report.md"
    path.write_text("\n".join(L) + "\n")
    return path
