"""Both measurement modes on the three shipped worlds: accuracy, coverage of the bound, paths.

One federation per (world, mode), trained in one process exactly as the ServerApp aggregates
(study/emulate.py), calibrated as the federation calibrates (every UAV's evaluate step), then
judged against the exact truth: every shipped world has Rayleigh fading, so the true outage is
the closed form of common/outage_exact.py at the frozen mean powers, with no Monte Carlo error
to account for. Used by `python -m bench.coverage` and `uavfl reproduce` (its skies table).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.runconfig import RunSettings
from uavfl.common.scenario import Scenario
from uavfl.common.truth import TruthGrid

WORLDS = ("paper-18", "uma-av-18", "city-18")
MODES = ("link", "rsrp")
CONFIDENCES = (0.9, 0.95, 0.99)
BAND = (0.1, 0.6)
P0S = (0.2, 0.3, 0.4)
# bands of distance to the world's edge (m) the coverage is also reported in: the map
# extrapolates there, where the UAVs seldom fly (common/conformal_support.py)
EDGE_REPORT_M = ((0.0, 50.0), (50.0, 250.0), (250.0, math.inf))
PATH_CONFIDENCE = 0.95
Predict = Callable[[np.ndarray], np.ndarray]


def exact_truth(scn: Scenario, xy: np.ndarray) -> np.ndarray:
    """The exact outage at points (Rayleigh closed form on the world's mean powers)."""
    from uavfl.common.outage_exact import world_outage

    return world_outage(scn, xy)


_GRIDS: dict[tuple[str, int], TruthGrid] = {}


def exact_grid(scn: Scenario, n: int) -> TruthGrid:
    """The exact outage on the n x n cell centres (no Monte Carlo error: stderr 0), computed
    once per world and n in a process (both modes' pairs come from it)."""
    from uavfl.common.truth import grid_axes

    key = (scn.sha256, n)
    if key not in _GRIDS:
        xs, ys = grid_axes(scn, n)
        gx, gy = np.meshgrid(xs, ys)
        exact = exact_truth(scn, np.column_stack([gx.ravel(), gy.ravel()])).reshape(n, n)
        _GRIDS[key] = TruthGrid(xs, ys, exact, np.zeros_like(exact))
    return _GRIDS[key]


@dataclass
class SkyRun:
    """One trained federation: its model, calibration and what was measured of it."""

    world: str
    mode: str
    spec: Any
    weights: dict[str, np.ndarray]
    calibration: Any
    train_s: float
    predict: Predict
    coverage: dict[Any, Any] = field(default_factory=dict)
    paths: list[dict[str, Any]] = field(default_factory=list)


def _reusable(scn: Scenario, rs: RunSettings, folder: Path) -> bool:
    """Whether `folder` holds a finished run of exactly these settings on this world."""
    import json

    try:
        run = json.loads((folder / "run.json").read_text())
    except (OSError, ValueError):
        return False
    return bool(
        run.get("run_config") == rs.to_run_config()
        and run.get("scenario_sha256") == scn.sha256
        and (folder / "global_model.safetensors").is_file()
    )


def train(scn: Scenario, rs: RunSettings, folder: Path, reuse: bool = False) -> SkyRun:
    """Train and calibrate one federation; its model file and run.json go to `folder`.

    `reuse`: when `folder` already holds a run of the same settings and world (its run.json),
    keep its trained weights and UAV logs and only calibrate them again with this code (train
    seconds are then NaN): for work on the calibration, whose training is unchanged."""
    import json

    from uavfl.common.model import build_model, predict_outage, set_weights
    from uavfl.common.modelfile import ModelMeta, load_model, save_model
    from uavfl.study import emulate

    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    if reuse and _reusable(scn, rs, folder):
        from uavfl.common.model import get_weights

        old, old_meta = load_model(folder / "global_model.safetensors")
        spec, weights = old_meta.spec, get_weights(old)
        dirs = emulate.uav_dirs(folder / "uavs", rs.num_uavs)
        cal = emulate.calibrate(scn, rs, spec, weights, dirs, rs.num_server_rounds)
        secs = math.nan
    else:
        tr = emulate.federated(scn, rs, folder / "uavs")
        spec, weights = tr.spec, tr.weights
        # federated() calibrates the last round's model (held-out rows on)
        cal = tr.calibration or emulate.calibrate(
            scn,
            rs,
            spec,
            weights,
            emulate.uav_dirs(folder / "uavs", rs.num_uavs),
            rs.num_server_rounds,
        )
        secs = time.monotonic() - t0
    meta = ModelMeta(rs.num_server_rounds, scn.name, scn.sha256, spec, calibration=cal)
    save_model(folder / "global_model.safetensors", weights, meta)
    run = {"run_config": rs.to_run_config(), "scenario_sha256": scn.sha256}
    (folder / "run.json").write_text(json.dumps(run, indent=1))
    model = build_model(spec)
    set_weights(model, weights)
    return SkyRun(
        scn.name,
        rs.measurement,
        spec,
        weights,
        cal,
        secs,
        lambda p: predict_outage(model, p),
    )


def coverage(scn: Scenario, run: SkyRun, seed: int, n: int) -> dict[Any, Any]:
    """MAE (50 x 50 grid, random points) and, per confidence, the share of n uniformly random
    points whose true outage is <= the bound: over all and over the band, with the mean bound
    and the share of points whose bound is below 1 (what is left to plan on)."""
    from uavfl.common.conformal_support import edge_distance
    from uavfl.common.truth import grid_axes

    rng = np.random.default_rng([seed, 0xC0E])
    pts = rng.uniform([0.0, 0.0], [scn.width_m, scn.length_m], size=(n, 2))
    truth, pred = exact_truth(scn, pts), run.predict(pts)
    xs, ys = grid_axes(scn, 50)
    gx, gy = np.meshgrid(xs, ys)
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    out: dict[Any, Any] = {
        "mae_grid": float(np.mean(np.abs(run.predict(grid) - exact_truth(scn, grid)))),
        "mae_random": float(np.mean(np.abs(pred - truth))),
    }
    for c in CONFIDENCES:
        b = run.calibration.bound(pts, pred, c)
        band = (b >= BAND[0]) & (b <= BAND[1])
        out[c] = {
            "all": float(np.mean(truth <= b)),
            "band": float(np.mean(truth[band] <= b[band])) if band.any() else math.nan,
            "band_n": int(band.sum()),
            "mean_bound": float(np.mean(b)),
            "below_1": float(np.mean(b < 1.0)),
        }
        edge = edge_distance(pts, scn.width_m, scn.length_m)
        out[c]["by_edge"] = [
            (float(np.mean(truth[k] <= b[k])) if k.any() else math.nan, int(k.sum()))
            for k in ((edge >= lo) & (edge < hi) for lo, hi in EDGE_REPORT_M)
        ]
    run.coverage = out
    return out


def paths(
    scn: Scenario, run: SkyRun, seed: int, pairs: int, raster_m: float, budget_s: float
) -> list[dict[str, Any]]:
    """Per P0: pairs feasible in truth (slack 0.05) planned on the bound at PATH_CONFIDENCE;
    every waypoint judged exactly; lengths against the margin-free path of the same pair."""
    from uavfl.common.errors import PlanFailure
    from uavfl.study.methods import bound_method, build_planner_set, no_margin
    from uavfl.study.pairs import slack_pairs

    ps = build_planner_set(run.spec, run.weights, scn, raster_m, run.calibration)
    truth = exact_grid(scn, 100)
    bound, free = ps.for_method(bound_method(PATH_CONFIDENCE)), ps.for_method(no_margin())
    rows = []
    for p0 in P0S:
        chosen = slack_pairs(
            truth, p0, pairs, np.random.default_rng([seed, 0x5AFE, round(p0 * 1e4)])
        )
        planned, wp, ratios = 0, [], []
        for i, (a, b) in enumerate(chosen):
            try:
                res = bound.plan(a, b, p0, mode="fast", seed=seed + i, budget_s=budget_s)
            except PlanFailure:
                continue
            planned += 1
            wp.append(exact_truth(scn, res.waypoints))
            try:
                ref = free.plan(a, b, p0, mode="fast", seed=seed + i, budget_s=budget_s)
                ratios.append(res.length_m / ref.length_m)
            except PlanFailure:
                pass
        w = np.concatenate(wp) if wp else np.empty(0)
        rows.append(
            {
                "p0": p0,
                "pairs": len(chosen),
                "planned": planned,
                "waypoints": int(w.size),
                "le_p0_002": float(np.mean(w <= p0 + 0.02)) if w.size else math.nan,
                "le_p0": float(np.mean(w <= p0)) if w.size else math.nan,
                "length_ratio": float(np.median(ratios)) if ratios else math.nan,
            }
        )
    run.paths = rows
    return rows


def run_skies(
    base: RunSettings,
    work: Path,
    worlds: Sequence[str] = WORLDS,
    modes: Sequence[str] = MODES,
    points: int = 20_000,
    pairs: int = 0,
    raster_m: float = 10.0,
    budget_s: float = 2.0,
    say: Callable[[str], None] = print,
    reuse: bool = False,
) -> list[SkyRun]:
    """Train and judge every (world, mode); `say` gets one line per run as it ends; `reuse`:
    see `train`."""
    from uavfl.common.scenario import load_scenario

    out = []
    for world in worlds:
        scn = load_scenario(world)
        for mode in modes:
            rs = replace(
                base, measurement=mode, scenario=world, holdout_every=base.holdout_every or 5
            )
            run = train(scn, rs, work / f"{world}-{mode}", reuse)
            coverage(scn, run, base.seed, points)
            if pairs > 0:
                paths(scn, run, base.seed, pairs, raster_m, budget_s)
            say(coverage_line(run))
            out.append(run)
    return out


def pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{100 * x:.1f}"


COVERAGE_HEAD = (
    "| world | mode | MAE grid | MAE random | covered % all / band (n) at 0.9 | at 0.95 | at 0.99 "
    "| mean bound at 0.95 | bound < 1 % | train s |\n|" + "---|" * 10
)
PATHS_HEAD = (
    "| world | mode | P0 | planned / pairs | waypoints | true <= P0 + 0.02 % | true <= P0 % "
    "| median length / margin-free |\n|" + "---|" * 8
)


def coverage_line(run: SkyRun) -> str:
    cov = run.coverage
    cells = [run.world, run.mode, f"{cov['mae_grid']:.4f}", f"{cov['mae_random']:.4f}"]
    for c in CONFIDENCES:
        r = cov[c]
        cells.append(f"{pct(r['all'])} / {pct(r['band'])} ({r['band_n']})")
    r = cov[PATH_CONFIDENCE]
    cells += [f"{r['mean_bound']:.3f}", pct(r["below_1"]), f"{run.train_s:.0f}"]
    return "| " + " | ".join(cells) + " |"


def edge_head() -> str:
    bands = [
        f"{lo:g}-{hi:g} m" if math.isfinite(hi) else f">= {lo:g} m" for lo, hi in EDGE_REPORT_M
    ]
    cells = ["world", "mode", *(f"{c:g}: {b}" for c in CONFIDENCES[:2] for b in bands)]
    return "| " + " | ".join(cells) + " |\n|" + "---|" * len(cells)


def edge_line(run: SkyRun) -> str:
    cells = [run.world, run.mode]
    for c in CONFIDENCES[:2]:
        cells += [f"{pct(v)} ({n})" for v, n in run.coverage[c]["by_edge"]]
    return "| " + " | ".join(cells) + " |"


def path_lines(run: SkyRun) -> list[str]:
    return [
        f"| {run.world} | {run.mode} | {p['p0']:g} | {p['planned']} / {p['pairs']} | "
        f"{p['waypoints']} | {pct(p['le_p0_002'])} | {pct(p['le_p0'])} | "
        f"{p['length_ratio']:.3f} |"
        for p in run.paths
    ]


def markdown(runs: Sequence[SkyRun]) -> str:
    """The coverage table, coverage by distance to the world's edge, and the paths table when
    paths were planned."""
    text = [COVERAGE_HEAD, *(coverage_line(r) for r in runs)]
    text += ["", "Covered % (n) by distance to the world's edge:", "", edge_head()]
    text += [edge_line(r) for r in runs]
    lines = [line for r in runs for line in path_lines(r)]
    if lines:
        text += ["", f"Paths at confidence {PATH_CONFIDENCE:g} on pairs feasible in truth:", ""]
        text += [PATHS_HEAD, *lines]
    return "\n".join(text)


def save_city_figure(path: Path, runs: Sequence[SkyRun], p0: float = 0.4) -> Path | None:
    """The city's true outage beside its map learned from link bits and from RSRP, with a
    path planned on the RSRP model's bound at PATH_CONFIDENCE (None without both city runs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uavfl.common.errors import PlanFailure
    from uavfl.common.scenario import load_scenario
    from uavfl.study.methods import bound_method, build_planner_set
    from uavfl.study.pairs import slack_pairs

    by_mode = {r.mode: r for r in runs if r.world == "city-18"}
    if set(by_mode) != set(MODES):
        return None
    scn = load_scenario("city-18")
    truth = exact_grid(scn, 200)
    pts = truth.points
    panels = [("truth (exact)", truth.outage.ravel())]
    panels += [
        (
            f"learned from {m} ({'link bits' if m == 'link' else 'RSRP reports'})",
            by_mode[m].predict(pts),
        )
        for m in MODES
    ]
    rsrp_run = by_mode["rsrp"]
    ps = build_planner_set(rsrp_run.spec, rsrp_run.weights, scn, 20.0, rsrp_run.calibration)
    route = None
    bound = ps.for_method(bound_method(PATH_CONFIDENCE))
    for a, b in slack_pairs(truth, p0, 20, np.random.default_rng([0, 0xF16]), min_dist=1000.0):
        try:
            got = bound.plan(a, b, p0, mode="fast", seed=0, budget_s=3.0)
        except PlanFailure:
            continue
        if route is None or got.length_m > route.length_m:  # the longest shows best
            route = got
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.6), dpi=64)  # < 300 kB: the truth is noisy
    for ax, (title, val) in zip(axes, panels, strict=True):
        im = ax.imshow(
            val.reshape(200, 200),
            origin="lower",
            vmin=0,
            vmax=1,
            cmap="viridis_r",
            extent=(0, scn.width_m / 1000, 0, scn.length_m / 1000),
        )
        ax.scatter(scn.gbs_xy[:, 0] / 1000, scn.gbs_xy[:, 1] / 1000, c="red", marker="^", s=18)
        ax.set_title(title)
        ax.set_xlabel("x (km)")
        ax.set_ylabel("y (km)")
    if route is not None:
        xy = route.waypoints / 1000
        axes[2].plot(xy[:, 0], xy[:, 1], "-", color="red", lw=2.5)
        axes[2].plot(xy[[0, -1], 0], xy[[0, -1], 1], "o", color="red", ms=5)
        axes[2].set_title(axes[2].get_title() + f"\npath at P0 = {p0:g}, confidence 0.95")
    fig.colorbar(im, ax=axes, label="outage probability", shrink=0.85)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
