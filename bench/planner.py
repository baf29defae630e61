"""Bench: planning time and path length of `fast`, `paper`, OMPL RRT*; refusal latency.

Run from the repository root: python -m bench.planner [--model PATH] [--seeds 5] [--budget 2]
[--out FILE]. Maps (bench/planner_maps.py): a synthetic 10 km union-of-disks raster (10 m
cells, ~50% connected) and a trained model of the paper scenario (--model FILE or training
output folder; default: a model fitted centrally to the truth grid, cached), the latter also on
its calibrated upper bound at --confidence (0.95, the service's default): the file's
calibration, or for a model without one a calibration made as the UAVs make it. OMPL (PyPI
`ompl`, the `bench` extra) gets the same free cells; its column is skipped if missing.

Columns:
- viol.: waypoints whose outage computed WITHOUT the planner is above P0 (bench/planner_maps.py
  `Checker`: the model file loaded afresh through common/modelfile.py and common/model.py, plus
  common/calibration.py's margin on a bound map; the disks' formula on the synthetic map), or
  that lie outside the area; steps longer than the step bound; wrong endpoints.
- len/line: path length over the straight-line distance between the ends, a true lower bound on
  any path's length (the ratio is >= 1).
- len/Theta*: over Theta* (any-angle A*) through the same free raster cells. NOT a lower bound:
  its vertices are cell centres, so a continuous path can be shorter (ratio < 1); it is the
  nearest thing to the optimum the raster gives.
- refusals (infeasible queries): each planned on a fresh Planner, so on a certificate cache that
  has never seen the pair (the map's connectivity structure is shared, as the service builds it
  once per model); the pairs are chosen by another Planner.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from bench import report
from bench.oracles import reference_path
from bench.planner_maps import (
    STEP,
    Checker,
    Query,
    ompl_plan,
    straight_pairs,
    synthetic,
    synthetic_checker,
    trained,
    trained_queries,
)
from uavfl.planner.core import PlanFailure, Planner, warm_up
from uavfl.planner.geometry import path_length

HEAD = ("map", "method", "solved", "p50 s", "p99 s", "p50 cpu s", "p99 cpu s", "p50/fast",
        "len/line p50", "len/line max", "len/Theta* p50", "len/Theta* max", "viol.")  # fmt: skip


@dataclass
class Stats:
    times: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)
    line: list[float] = field(default_factory=list)  # length / straight-line distance
    theta: list[float] = field(default_factory=list)  # length / Theta* on the raster
    failures: int = 0
    violations: int = 0

    def add(self, wall: float, cpu: float, wp: np.ndarray, q: Query, ref: float, check: Checker
            ) -> None:  # fmt: skip
        length = path_length(wp)
        self.times.append(wall)
        self.cpu.append(cpu)
        self.line.append(length / math.dist(q.start, q.goal))
        self.theta.append(length / ref)
        self.violations += violations(check, q, wp)


def violations(check: Checker, q: Query, wp: np.ndarray) -> int:
    """Waypoints above P0 by the independent check or outside the area, steps longer than the
    step bound, wrong endpoints."""
    wp = np.asarray(wp, dtype=np.float64).reshape(-1, 2)
    inside = check.inside(wp)
    bad = int(np.sum(check.outage(wp[inside]) > q.p0)) + int(np.sum(~inside))
    bad += int(np.sum(np.hypot(*np.diff(wp, axis=0).T) > STEP * (1 + 1e-9)))
    bad += int(not np.array_equal(wp[0], q.start)) + int(not np.array_equal(wp[-1], q.goal))
    return bad


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else math.nan


def theta_refs(pl: Planner, queries: list[Query]) -> list[float]:
    """Theta* lengths on the free raster at each query's P0 (its end cells opened)."""
    refs = []
    for q in queries:
        free = pl.omap.free_mask(q.p0)
        iy, ix = pl.omap.cell_index(np.array([q.start, q.goal]))
        free[iy, ix] = True
        t0 = time.perf_counter()
        ref_path = reference_path(free, pl.cell, q.start, q.goal)
        refs.append(path_length(ref_path) if ref_path is not None else math.nan)
        print(f"  Theta* {q.start} -> {q.goal} p0={q.p0}: {refs[-1]:.0f} m "
              f"({time.perf_counter() - t0:.2f} s)", flush=True)  # fmt: skip
    return refs


def bench_map(
    name: str,
    pl: Planner,
    queries: list[Query],
    check: Checker,
    args: argparse.Namespace,
    has_ompl: bool,
    paper: bool = True,
) -> list[dict[str, str]]:
    """Every query by fast (args.seeds seeds), paper and OMPL (args.paper_seeds): one row each."""
    refs = theta_refs(pl, queries)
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
                wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
                stats[mode].add(wall, cpu, res.waypoints, q, ref, check)
        for _ in range(args.paper_seeds if has_ompl and paper else 0):
            pts, wall, cpu = ompl_plan(pl, q, args.ompl_time)
            if pts is None:
                stats["ompl RRT*"].failures += 1
            else:
                stats["ompl RRT*"].add(wall, cpu, pts, q, ref, check)
    rows = []
    base = pct(stats["fast"].times, 50)
    for method, st in stats.items():
        if not paper and method != "fast":
            continue
        row = {"map": name, "method": method}
        if method.startswith("ompl") and not has_ompl:
            rows.append({**row, "solved": "skipped: pip install 'uavfl[bench]' (ompl)"})
            continue
        row["solved"] = f"{len(st.times)}/{len(st.times) + st.failures}"
        for key, xs in (("p50 s", st.times), ("p50 cpu s", st.cpu)):
            row[key] = f"{pct(xs, 50):.3f}"
            row[key.replace("p50", "p99")] = f"{pct(xs, 99):.3f}"
        row["p50/fast"] = f"{pct(st.times, 50) / base:.1f}x"
        for key, xs in (("len/line", st.line), ("len/Theta*", st.theta)):
            row[f"{key} p50"] = f"{pct(xs, 50):.4f}"
            row[f"{key} max"] = f"{max(xs) if xs else math.nan:.4f}"
        row["viol."] = str(st.violations)
        rows.append(row)
    return rows


def infeasible_latency(
    pl: Planner, n: int, rng: np.random.Generator
) -> tuple[list[float], list[float], dict[str, int]]:
    """Half split regions (both ends connected), half an end in outage: wall and CPU seconds,
    each query on a fresh Planner (an empty certificate cache); another Planner picks the pairs.
    """
    om = pl.omap
    picker = Planner(om, pl.step_m, conn=pl.conn, cfg=pl.cfg)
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
            mfp = picker.min_feasible_p0(a, b)
            if mfp is not None and mfp - 0.005 > ends:
                p0 = ends + 0.5 * (mfp - ends)
                break
        fresh = Planner(om, pl.step_m, conn=pl.conn, cfg=pl.cfg)
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            fresh.plan(a, b, p0)
        except PlanFailure as err:
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            reasons[err.reason] = reasons.get(err.reason, 0) + 1
    return wall, cpu, reasons


def straight_latency(pl: Planner, qs: list[Query], reps: int) -> tuple[list[float], int]:
    """planning_ms of the straight pairs (as the service reports it) and the iterations spent."""
    ms, its = [], 0
    for _ in range(reps):
        for q in qs:
            res = pl.plan(q.start, q.goal, q.p0)
            ms.append(res.planning_ms)
            its += res.iterations
    return ms, its


@dataclass
class Results:
    rows: list[dict[str, str]] = field(default_factory=list)
    refusals: list[tuple[str, list[float], list[float], dict[str, int]]] = field(
        default_factory=list
    )
    straight: list[tuple[str, int, list[float], int]] = field(default_factory=list)
    new_conf: list[tuple[str, float, float]] = field(default_factory=list)


def one_map(res: Results, name: str, pl: Planner, queries: list[Query], check: Checker,
            args: argparse.Namespace, has_ompl: bool, paper: bool = True) -> None:  # fmt: skip
    """Plan the queries, then the refusals, on one map; rows into `res`."""
    dist = np.mean([math.dist(q.start, q.goal) for q in queries]) if queries else math.nan
    print(f"{name}: {len(queries)} queries, mean straight distance {dist / 1000:.1f} km; "
          f"violations by {check.source}", flush=True)  # fmt: skip
    res.rows += bench_map(name, pl, queries, check, args, has_ompl, paper)
    wall, cpu, reasons = infeasible_latency(pl, args.infeasible, np.random.default_rng(0))
    res.refusals.append((name, wall, cpu, reasons))


def run(args: argparse.Namespace, has_ompl: bool) -> Results:
    """The synthetic map, the trained map and its bound at args.confidence."""
    from uavfl.planner.bound import bound_map

    res = Results()
    t0 = time.perf_counter()
    omap, queries = synthetic(1)
    check = synthetic_checker(1)
    t_map = time.perf_counter() - t0
    maps = [("synthetic", "synthetic union of disks, 10 m raster", omap, queries, check, t_map)]
    t0 = time.perf_counter()
    tm = trained(args.model, args.raster_m)
    maps.append(("trained", tm.label, tm.omap, [], tm.checker(), time.perf_counter() - t0))
    for name, label, omap, queries, check, t_map in maps:
        t0 = time.perf_counter()
        pl = Planner(omap, STEP)
        print(f"{name}: {label}; raster {t_map:.1f} s, connectivity "
              f"{time.perf_counter() - t0:.2f} s", flush=True)  # fmt: skip
        one_map(res, name, pl, queries or trained_queries(pl), check, args, has_ompl)
        if name == "trained":  # the same model on its calibrated bound, as the service plans
            bname = f"trained @{args.confidence:g}"
            t0 = time.perf_counter()
            bmap = bound_map(omap, tm.calibration, args.confidence)  # type: ignore[arg-type]
            t_bmap, t0 = time.perf_counter() - t0, time.perf_counter()
            bpl = Planner(bmap, STEP)
            t_bconn = time.perf_counter() - t0
            res.new_conf.append((bname, t_bmap, t_bconn))
            print(f"{bname}: bound from {tm.calibration_source}", flush=True)
            bcheck = tm.checker(args.confidence)
            one_map(res, bname, bpl, trained_queries(bpl), bcheck, args, has_ompl, paper=False)
        sq = straight_pairs(pl, 20, np.random.default_rng(1))
        sms, sits = straight_latency(pl, sq, 10) if sq else ([], 0)
        res.straight.append((name, len(sq), sms, sits))
    return res


def targets(res: Results) -> list[tuple[str, bool]]:
    """Every printed target, checked: (what, met)."""

    def num(x: str) -> float:
        try:
            return float(x.rstrip("x"))
        except ValueError:
            return math.nan

    out = []
    for r in res.rows:
        name, method = r["map"], r["method"]
        if r["solved"].startswith("skipped"):
            continue
        if method == "fast":
            solved, n = (int(v) for v in r["solved"].split("/"))
            out.append((f"{name} fast: every query solved ({r['solved']})", solved == n))
            lim = 1.001 if name == "synthetic" else 1.01
            th = r["len/Theta* max"]
            out.append((f"{name} fast: len/Theta* max <= {lim} ({th})", num(th) <= lim))
            out.append((f"{name} fast: p50 <= 0.2 s ({r['p50 s']} s)", num(r["p50 s"]) <= 0.2))
            out.append((f"{name} fast: p99 <= 1 s ({r['p99 s']} s)", num(r["p99 s"]) <= 1.0))
            if name.startswith("trained"):
                out.append((f"{name} fast: p50 <= 0.1 s ({r['p50 s']} s)", num(r["p50 s"]) <= 0.1))
        if method in ("fast", "paper"):
            out.append((f"{name} {method}: 0 violations ({r['viol.']})", r["viol."] == "0"))
    for name, _wall, cpu, _ in res.refusals:
        p99 = pct(cpu, 99) * 1e3
        out.append((f"{name} refusals (fresh certificates): p99 cpu <= 10 ms ({p99:.2f} ms)",
                    p99 <= 10.0))  # fmt: skip
    for name, _n, sms, sits in res.straight:
        p50 = pct(sms, 50)
        out.append((f"{name} straight 600 m pairs: planning_ms p50 <= 5 ms ({p50:.2f})", p50 <= 5))
        out.append((f"{name} straight 600 m pairs: answered without RRT* ({sits} its)", sits == 0))
    return out


def print_tables(res: Results, args: argparse.Namespace) -> None:
    w = [max(len(h), *(len(r.get(h, "")) for r in res.rows)) for h in HEAD]
    print("\n| " + " | ".join(h.ljust(w[i]) for i, h in enumerate(HEAD)) + " |")
    print("|" + "|".join("-" * (x + 2) for x in w) + "|")
    for r in res.rows:
        print("| " + " | ".join(r.get(h, "").ljust(w[i]) for i, h in enumerate(HEAD)) + " |")
    print("(len/line: over the straight-line distance, a lower bound; len/Theta*: over Theta* on "
          "the raster, not a lower bound)")  # fmt: skip
    print("\n| map | refusals (fresh certificates): p50 ms | p99 ms | p50 cpu ms | p99 cpu ms "
          "| reasons |\n|---|---|---|---|---|---|")  # fmt: skip
    for name, wall, cpu, reasons in res.refusals:
        print(f"| {name} | {pct(wall, 50) * 1e3:.2f} | {pct(wall, 99) * 1e3:.2f} | "
              f"{pct(cpu, 50) * 1e3:.2f} | {pct(cpu, 99) * 1e3:.2f} | {reasons} |")  # fmt: skip
    print("\n| map | 600 m straight pairs | planning_ms p50 | p99 | RRT* iterations |")
    print("|---|---|---|---|---|")
    for name, n, sms, sits in res.straight:
        print(f"| {name} | {n} | {pct(sms, 50):.2f} | {pct(sms, 99):.2f} | {sits} |")
    print("\n| map | a new confidence: bound rasters s | connectivity s |\n|---|---|---|")
    for name, tb, tc in res.new_conf:
        print(f"| {name} | {tb:.2f} | {tc:.2f} |")
    print(f"\n(wall times include waiting for a core; cpu = this thread's CPU time); budget "
          f"{args.budget} s per request; OMPL time limit {args.ompl_time} s")  # fmt: skip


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
    ap.add_argument("--infeasible", type=int, default=200, help="refusal queries per map")
    ap.add_argument(
        "--confidence", type=float, default=0.95, help="confidence of the bound mode (0.5, 1)"
    )
    report.add_out_option(ap)
    args = ap.parse_args(argv)
    report.start(args.out, argv)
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
    res = run(args, has_ompl)
    print_tables(res, args)
    for what, ok in targets(res):
        print(f"{'PASS' if ok else 'FAIL'}  {what}")
    report.finish()
    sys.stdout.flush()
    if has_ompl:
        os._exit(0)  # skip OMPL's nanobind leak report at interpreter exit
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
