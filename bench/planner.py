"""Bench: planning time and length/reference of `fast`, `paper`, OMPL RRT*; infeasible latency.

Run from the repository root: python -m bench.planner [--model PATH] [--seeds 5] [--budget 2]
The trained map is also planned on its calibrated upper bound at --confidence (0.95, the
service's default): the file's calibration, or for a model without one a calibration made as the
UAVs make it (held-out labels from the channel at uniform points, kernel residual sums).
Maps: a synthetic 10 km union-of-disks raster (10 m cells, ~50% connected) and a trained model
of the paper scenario (--model FILE or training output folder; default: a model fitted centrally
to the truth grid, cached). The reference optimum is Theta* (any-angle) over the same raster.
OMPL (PyPI `ompl`, the `bench` extra) gets the same free cells; its column is skipped if missing.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from bench.oracles import disks_outage_fn, reference_path, train_model
from uavfl.planner.core import PlanFailure, Planner, warm_up
from uavfl.planner.geometry import path_length
from uavfl.planner.outage_map import OutageMap, build_map, model_outage_fn

STEP = 25.0


@dataclass
class Query:
    start: tuple[float, float]
    goal: tuple[float, float]
    p0: float


@dataclass
class Stats:
    times: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)
    ratios: list[float] = field(default_factory=list)
    failures: int = 0
    violations: int = 0


def synthetic(seed: int) -> tuple[OutageMap, list[Query]]:
    """Random disks (outage 0.1 inside, 0.9 outside); queries join the largest connected region's
    points nearest to opposite corners."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    disks = [(rng.uniform(0, 1e4), rng.uniform(0, 1e4), rng.uniform(250, 700)) for _ in range(70)]
    # Two meandering chains of overlapping disks join opposite corners (so the long queries
    # exist) without a straight line between them.
    for a, c in (((300.0, 300.0), (9700.0, 9700.0)), ((300.0, 9700.0), (9700.0, 300.0))):
        ctrl = [np.array(a)]
        for t in (0.25, 0.5, 0.75):
            mid = np.array(a) + t * (np.array(c) - np.array(a))
            ctrl.append(mid + rng.uniform(-1500, 1500, 2))
        ctrl.append(np.array(c))
        for p, q in zip(ctrl[:-1], ctrl[1:], strict=True):
            n = int(np.linalg.norm(q - p) // 350) + 1
            for t in np.linspace(0, 1, n, endpoint=False):
                x, y = np.clip(p + t * (q - p), 0, 1e4)
                disks.append((float(x), float(y), float(rng.uniform(300, 450))))
    disks.append((9700.0, 9700.0, 400.0))
    disks.append((9700.0, 300.0, 400.0))
    omap = build_map(disks_outage_fn(disks), 1e4, 1e4, 10.0)
    free = omap.free_mask(0.5)
    lab, _ = ndimage.label(free)
    big = np.argmax(np.bincount(lab.ravel())[1:]) + 1
    iy, ix = np.nonzero(lab == big)
    cxs, cys = (ix + 0.5) * omap.cell_x, (iy + 0.5) * omap.cell_y
    pts = []
    for x, y in [(0.0, 0.0), (1e4, 1e4), (0.0, 1e4), (1e4, 0.0)]:
        k = int(np.argmin(np.hypot(cxs - x, cys - y)))
        pts.append((float(cxs[k]), float(cys[k])))
    print(
        f"synthetic map: seed {seed}, {free.mean():.0%} connected, "
        f"largest region {len(iy) / free.size:.0%} of the area",
        flush=True,
    )
    qs = [
        Query(pts[0], pts[1], 0.5),
        Query(pts[2], pts[3], 0.5),
        Query(pts[1], pts[0], 0.5),
        Query(pts[3], pts[2], 0.5),
    ]
    return omap, qs


def holdout_calibration(model: object, meta: object, n: int = 40_000, seed: int = 7) -> object:
    """A calibration from n held-out measurements (one fading draw each) at uniform points."""
    from uavfl.common.calibration import (
        DEFAULT_BANDWIDTH_M,
        AnchorGrid,
        calibration_from_sums,
        residual_sums,
    )
    from uavfl.common.channel import sample_labels
    from uavfl.common.model import predict_outage
    from uavfl.common.scenario import load_scenario

    spec = meta.spec  # type: ignore[attr-defined]
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0.0, 0.0], [spec.width_m, spec.length_m], (n, 2))
    outage = 1 - sample_labels(load_scenario(), xy, rng)  # labels are 1 = connected
    grid = AnchorGrid(spec.width_m, spec.length_m)
    sums = residual_sums(xy, outage, predict_outage(model, xy), grid)  # type: ignore[arg-type]
    return calibration_from_sums(sums, grid, DEFAULT_BANDWIDTH_M, n, meta.round)  # type: ignore[attr-defined]


def trained(model_arg: str | None, raster_m: float) -> tuple[OutageMap, str]:
    from uavfl.common.modelfile import load_model
    from uavfl.planner.model_store import resolve_target

    if model_arg:
        path = resolve_target(model_arg)
    else:
        from uavfl.common.truth import cache_dir

        path = cache_dir() / "bench-planner-model-v1.safetensors"
        if not path.is_file():
            print("fitting a model centrally to the truth grid (once, cached) ...", flush=True)
            train_model(path, round_=1, steps=300)
    model, meta = load_model(path)
    omap = build_map(model_outage_fn(model), meta.spec.width_m, meta.spec.length_m, raster_m)
    cal = meta.calibration
    src = "the file's calibration"
    if cal is None:
        cal, src = holdout_calibration(model, meta), "a held-out calibration made here (40,000)"
    trained.calibration = (cal, src)  # type: ignore[attr-defined]
    return omap, f"{meta.version} ({path})"


def trained_queries(pl: Planner) -> list[Query]:
    """Best-connected points near the four corners, diagonal pairs, P0 from tight to loose."""
    om = pl.omap
    ny, nx = om.shape
    b = max(1, int(2000.0 / om.cell_x))
    pts = []
    for ys, xs in [
        (slice(0, b), slice(0, b)),
        (slice(ny - b, ny), slice(nx - b, nx)),
        (slice(ny - b, ny), slice(0, b)),
        (slice(0, b), slice(nx - b, nx)),
    ]:
        block = om.upper[ys, xs]
        iy, ix = np.unravel_index(np.argmin(block), block.shape)
        pts.append(om.cell_center(ys.start + int(iy), xs.start + int(ix)))
    qs = []
    for a, c in [(pts[0], pts[1]), (pts[2], pts[3])]:
        mfp = pl.min_feasible_p0(a, c)
        if mfp is None:
            continue
        for extra in (0.02, 0.1, 0.2):
            if mfp + extra < 1.0:
                qs.append(Query(a, c, round(mfp + extra, 4)))
    return qs


def ompl_plan(pl: Planner, q: Query, time_s: float) -> tuple[np.ndarray | None, float]:
    from ompl import base as ob
    from ompl import geometric as og

    om = pl.omap
    free = om.free_mask(q.p0)
    iy, ix = om.cell_index(np.array([q.start, q.goal]))
    free[iy, ix] = True
    cx, cy = om.cell_x, om.cell_y
    ny, nx = free.shape

    def valid(s) -> bool:  # type: ignore[no-untyped-def]
        return bool(free[min(int(s[1] / cy), ny - 1), min(int(s[0] / cx), nx - 1)])

    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, 0.0)
    bounds.setHigh(0, om.width_m)
    bounds.setLow(1, 0.0)
    bounds.setHigh(1, om.length_m)
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(valid)
    si.setStateValidityCheckingResolution(5.0 / math.hypot(om.width_m, om.length_m))
    si.setup()
    st, gl = space.allocState(), space.allocState()
    st[0], st[1] = q.start
    gl[0], gl[1] = q.goal
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(st, gl, 1.0)
    pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    planner = og.RRTstar(si)
    planner.setRange(STEP)
    planner.setGoalBias(0.05)
    planner.setProblemDefinition(pdef)
    planner.setup()
    t0, c0 = time.perf_counter(), time.thread_time()
    planner.solve(time_s)
    dt = time.perf_counter() - t0
    ompl_plan.cpu = time.thread_time() - c0  # type: ignore[attr-defined]
    if not pdef.hasExactSolution():
        return None, dt
    path = pdef.getSolutionPath()
    pts = np.array(
        [[path.getState(i)[0], path.getState(i)[1]] for i in range(path.getStateCount())]
    )
    return pts, dt


def violations(pl: Planner, q: Query, wp: np.ndarray) -> int:
    """Waypoints whose exact outage (the map's own function: the model, for a trained map) is
    above P0 or that are outside the area, steps longer than the step bound, wrong endpoints."""
    wp = np.asarray(wp, dtype=np.float64)
    bad = int(np.sum(pl.omap.exact(wp) > q.p0)) + int(np.sum(~pl.omap.contains(wp)))
    bad += int(np.sum(np.hypot(*np.diff(wp, axis=0).T) > STEP * (1 + 1e-9)))
    bad += int(not np.array_equal(wp[0], q.start)) + int(not np.array_equal(wp[-1], q.goal))
    return bad


def straight_pairs(pl: Planner, n: int, rng: np.random.Generator) -> list[Query]:
    """600 m pairs whose straight segment is connected at P0 0.5 (every waypoint, exactly)."""
    from uavfl.planner.geometry import resample

    om = pl.omap
    out: list[Query] = []
    for _ in range(200 * n):
        if len(out) >= n:
            break
        a = rng.uniform([0, 0], [om.width_m, om.length_m])
        th = rng.uniform(0, 2 * math.pi)
        b = a + 600.0 * np.array([math.cos(th), math.sin(th)])
        if not bool(om.contains(b)):
            continue
        if np.all(om.exact(resample(np.array([a, b]), STEP)) <= 0.5):
            out.append(Query((float(a[0]), float(a[1])), (float(b[0]), float(b[1])), 0.5))
    return out


def straight_latency(pl: Planner, qs: list[Query], reps: int) -> tuple[list[float], int]:
    """planning_ms of the straight pairs (as the service reports it) and the iterations spent."""
    ms, its = [], 0
    for _ in range(reps):
        for q in qs:
            res = pl.plan(q.start, q.goal, q.p0)
            ms.append(res.planning_ms)
            its += res.iterations
    return ms, its


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else math.nan


def bench_map(  # type: ignore[type-arg]
    name: str,
    pl: Planner,
    queries: list[Query],
    args: argparse.Namespace,
    has_ompl: bool,
    paper: bool = True,
) -> list[tuple]:
    refs = []
    for q in queries:
        free = pl.omap.free_mask(q.p0)
        iy, ix = pl.omap.cell_index(np.array([q.start, q.goal]))
        free[iy, ix] = True
        t0 = time.perf_counter()
        ref_path = reference_path(free, pl.cell, q.start, q.goal)
        refs.append(path_length(ref_path) if ref_path is not None else math.nan)
        print(
            f"  reference {q.start} -> {q.goal} p0={q.p0}: {refs[-1]:.0f} m "
            f"({time.perf_counter() - t0:.2f} s)",
            flush=True,
        )
    stats = {"fast": Stats(), "paper": Stats(), "ompl RRT*": Stats()}
    for q, ref in zip(queries, refs, strict=True):
        for mode, seeds in (("fast", args.seeds), ("paper", args.paper_seeds if paper else 0)):
            for seed in range(seeds):
                t0, c0 = time.perf_counter(), time.thread_time()
                try:
                    res = pl.plan(q.start, q.goal, q.p0, mode=mode, seed=seed, budget_s=args.budget)
                except PlanFailure:
                    stats[mode].failures += 1
                    continue
                stats[mode].times.append(time.perf_counter() - t0)
                stats[mode].cpu.append(time.thread_time() - c0)
                stats[mode].ratios.append(res.length_m / ref)
                stats[mode].violations += violations(pl, q, res.waypoints)
        if has_ompl and paper:
            for _ in range(args.paper_seeds):
                pts, dt = ompl_plan(pl, q, args.ompl_time)
                st = stats["ompl RRT*"]
                if pts is None:
                    st.failures += 1
                    continue
                st.times.append(dt)
                st.cpu.append(ompl_plan.cpu)  # type: ignore[attr-defined]
                st.ratios.append(path_length(pts) / ref)
                st.violations += violations(pl, q, pts)
    rows = []
    base = pct(stats["fast"].times, 50)
    for method, st in stats.items():
        if not paper and method != "fast":
            continue
        if method.startswith("ompl") and not has_ompl:
            skip = "skipped: pip install 'uavfl[bench]' (ompl)"
            rows.append((name, method, skip, "", "", "", "", "", "", "", ""))
            continue
        n = len(st.times) + st.failures
        rows.append(
            (
                name,
                method,
                f"{len(st.times)}/{n}",
                f"{pct(st.times, 50):.3f}",
                f"{pct(st.times, 99):.3f}",
                f"{pct(st.cpu, 50):.3f}",
                f"{pct(st.cpu, 99):.3f}",
                f"{pct(st.times, 50) / base:.1f}x",
                f"{pct(st.ratios, 50):.4f}",
                f"{max(st.ratios) if st.ratios else math.nan:.4f}",
                str(st.violations),
            )
        )
    return rows


def infeasible_latency(
    pl: Planner, n: int, rng: np.random.Generator
) -> tuple[list[float], list[float], dict[str, int]]:
    """Half split regions (both ends connected), half an end in outage: wall and CPU seconds."""
    om = pl.omap
    wall: list[float] = []
    cpu: list[float] = []
    reasons: dict[str, int] = {}
    pts = rng.uniform([0, 0], [om.width_m, om.length_m], (40 * n, 2))
    out = om.exact(pts)
    k = 0
    for i in range(n):
        a, b, p0 = (0.0, 0.0), (0.0, 0.0), 0.5
        for _ in range(200):  # a pair whose ends are connected at some p0 below the bottleneck
            a, b = tuple(pts[k % len(pts)]), tuple(pts[(k + 1) % len(pts)])
            ends = float(max(out[k % len(pts)], out[(k + 1) % len(pts)]))
            k += 2
            if i % 2:
                p0 = max(1e-3, ends - 0.01)  # an end in outage
                break
            mfp = pl.min_feasible_p0(a, b)
            if mfp is not None and mfp - 0.005 > ends:
                p0 = ends + 0.5 * (mfp - ends)
                break
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            pl.plan(a, b, p0)
        except PlanFailure as err:
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            reasons[err.reason] = reasons.get(err.reason, 0) + 1
    return wall, cpu, reasons


def targets(  # type: ignore[type-arg]
    rows: list[tuple], lat: list[tuple], straight: list[tuple]
) -> list[tuple[str, bool]]:
    """Every printed target, checked: (what, met)."""

    def num(x: str) -> float:
        try:
            return float(x.rstrip("x"))
        except ValueError:
            return math.nan

    out = []
    for r in rows:
        name, method = r[0], r[1]
        if method.startswith("ompl") and r[2].startswith("skipped"):
            continue
        if method == "fast":
            solved, n = (int(v) for v in r[2].split("/"))
            out.append((f"{name} fast: every query solved ({r[2]})", solved == n))
            lim = 1.001 if name == "synthetic" else 1.01
            out.append((f"{name} fast: len/ref max <= {lim} ({r[9]})", num(r[9]) <= lim))
            out.append((f"{name} fast: p50 <= 0.2 s ({r[3]} s)", num(r[3]) <= 0.2))
            out.append((f"{name} fast: p99 <= 1 s ({r[4]} s)", num(r[4]) <= 1.0))
            if name.startswith("trained"):
                out.append((f"{name} fast: p50 <= 0.1 s ({r[3]} s)", num(r[3]) <= 0.1))
        if method in ("fast", "paper"):
            out.append((f"{name} {method}: 0 violations ({r[10]})", r[10] == "0"))
    for name, _wall, cpu, _ in lat:
        p99 = pct(cpu, 99) * 1e3
        out.append((f"{name} infeasible: p99 cpu <= 10 ms ({p99:.2f} ms)", p99 <= 10.0))
    for name, _n, sms, sits in straight:
        p50 = pct(sms, 50)
        out.append((f"{name} straight 600 m pairs: planning_ms p50 <= 5 ms ({p50:.2f})", p50 <= 5))
        out.append((f"{name} straight 600 m pairs: answered without RRT* ({sits} its)", sits == 0))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--model", default=None, help="model file or training output folder")
    ap.add_argument("--raster-m", type=float, default=10.0, help="raster cell of the trained map")
    ap.add_argument("--seeds", type=int, default=5, help="fast-mode seeds per query")
    ap.add_argument("--paper-seeds", type=int, default=2, help="paper / OMPL runs per query")
    ap.add_argument(
        "--budget", type=float, default=2.0, help="time budget per request (service default)"
    )
    ap.add_argument("--ompl-time", type=float, default=2.0, help="OMPL time limit per query")
    ap.add_argument("--infeasible", type=int, default=200, help="infeasible queries per map")
    ap.add_argument(
        "--confidence", type=float, default=0.95, help="confidence of the bound mode (0.5, 1)"
    )
    args = ap.parse_args(argv)
    try:
        import ompl  # noqa: F401

        has_ompl = True
        from ompl import util as ou

        ou.setLogLevel(ou.LogLevel.LOG_WARN)
        ou.RNG.setSeed(1)
    except ImportError:
        has_ompl = False
        print("OMPL not installed: its column is skipped (pip install 'uavfl[bench]')", flush=True)
    import torch

    torch.set_num_threads(1)  # as the service runs it (planner.settings.torch_threads)
    warm_up()
    rows: list[tuple] = []  # type: ignore[type-arg]
    lat = []
    straight: list[tuple[str, int, list[float], int]] = []
    new_conf: list[tuple[str, float, float]] = []
    for name, make in (("synthetic", lambda: synthetic(1)), ("trained", None)):
        t0 = time.perf_counter()
        if make is not None:
            omap, queries = make()
            label = "synthetic union of disks, 10 m raster"
        else:
            omap, label = trained(args.model, args.raster_m)
        t_map = time.perf_counter() - t0
        t0 = time.perf_counter()
        pl = Planner(omap, STEP)
        t_conn = time.perf_counter() - t0
        if make is None:
            queries = trained_queries(pl)
        dist = np.mean([math.dist(q.start, q.goal) for q in queries])
        print(
            f"{name}: {label}; raster {t_map:.1f} s, connectivity {t_conn:.2f} s; "
            f"{len(queries)} queries, mean straight distance {dist / 1000:.1f} km",
            flush=True,
        )
        rows += bench_map(name, pl, queries, args, has_ompl)
        wall, cpu, reasons = infeasible_latency(pl, args.infeasible, np.random.default_rng(0))
        lat.append((name, wall, cpu, reasons))
        if make is None:  # the same model on its calibrated bound, as the service plans
            from uavfl.planner.bound import bound_map

            cal, src = trained.calibration  # type: ignore[attr-defined]
            bname = f"trained @{args.confidence:g}"
            t0 = time.perf_counter()
            bmap = bound_map(omap, cal, args.confidence)
            t_bmap = time.perf_counter() - t0
            t0 = time.perf_counter()
            bpl = Planner(bmap, STEP)
            t_bconn = time.perf_counter() - t0
            new_conf.append((bname, t_bmap, t_bconn))
            bq = trained_queries(bpl)
            print(
                f"{bname}: bound from {src}; a new confidence costs {t_bmap:.2f} s (bound "
                f"rasters) + {t_bconn:.2f} s (connectivity); {len(bq)} queries",
                flush=True,
            )
            rows += bench_map(bname, bpl, bq, args, has_ompl, paper=False)
            wall, cpu, reasons = infeasible_latency(bpl, args.infeasible, np.random.default_rng(0))
            lat.append((bname, wall, cpu, reasons))
        sq = straight_pairs(pl, 20, np.random.default_rng(1))
        sms, sits = straight_latency(pl, sq, 10) if sq else ([], 0)
        straight.append((name, len(sq), sms, sits))
    head = (
        "map",
        "method",
        "solved",
        "p50 s",
        "p99 s",
        "p50 cpu s",
        "p99 cpu s",
        "p50/fast",
        "len/ref p50",
        "len/ref max",
        "viol.",
    )
    w = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    print()
    print("| " + " | ".join(h.ljust(w[i]) for i, h in enumerate(head)) + " |")
    print("|" + "|".join("-" * (x + 2) for x in w) + "|")
    for r in rows:
        print("| " + " | ".join(str(c).ljust(w[i]) for i, c in enumerate(r)) + " |")
    print()
    print("| map | infeasible: p50 ms | p99 ms | p50 cpu ms | p99 cpu ms | reasons |")
    print("|---|---|---|---|---|---|")
    for name, wall, cpu, reasons in lat:
        print(
            f"| {name} | {pct(wall, 50) * 1e3:.2f} | {pct(wall, 99) * 1e3:.2f} | "
            f"{pct(cpu, 50) * 1e3:.2f} | {pct(cpu, 99) * 1e3:.2f} | {reasons} |"
        )
    print()
    print("| map | 600 m straight pairs | planning_ms p50 | p99 | RRT* iterations |")
    print("|---|---|---|---|---|")
    for name, n, sms, sits in straight:
        print(f"| {name} | {n} | {pct(sms, 50):.2f} | {pct(sms, 99):.2f} | {sits} |")
    print()
    print("| map | a new confidence: bound rasters s | connectivity s |")
    print("|---|---|---|")
    for name, tb, tc in new_conf:
        print(f"| {name} | {tb:.2f} | {tc:.2f} |")
    print(
        f"\nload average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (wall times include "
        f"waiting for a core; cpu = this thread's CPU time); budget {args.budget} s per request; "
        f"OMPL time limit {args.ompl_time} s"
    )
    checks = targets(rows, lat, straight)
    for what, ok in checks:
        print(f"{'PASS' if ok else 'FAIL'}  {what}")
    sys.stdout.flush()
    if has_ompl:
        os._exit(0)  # skip OMPL's nanobind leak report at interpreter exit
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
