"""The maps and queries of bench.planner, the OMPL baseline, and an independent outage check.

Maps: a synthetic 10 km union-of-disks raster (10 m cells, ~50% connected) and a trained model
of the paper scenario (its calibrated upper bound too). Each comes with a `Checker`: the outage
at any point computed without the planner, the authority bench.planner counts violations by.
For the synthetic map that is the disks' formula evaluated afresh; for a trained map, the model
file loaded again (common/modelfile.py) and run through common/model.py `predict_outage`, plus
the calibration's margin (common/calibration.py) for the bound.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.oracles import disks_outage_fn, train_model
from uavfl.common.area import inside_area
from uavfl.planner.core import Planner
from uavfl.planner.outage_map import OutageMap, build_map, model_outage_fn

STEP = 25.0


@dataclass
class Query:
    start: tuple[float, float]
    goal: tuple[float, float]
    p0: float


@dataclass(frozen=True)
class Checker:
    """Outage at points and the area, computed without the planner or its OutageMap."""

    outage: Callable[[np.ndarray], np.ndarray]
    width_m: float
    length_m: float
    source: str  # what `outage` is, for the table's legend

    def inside(self, xy: np.ndarray) -> np.ndarray:
        return inside_area(xy, self.width_m, self.length_m)


@dataclass
class TrainedMap:
    omap: OutageMap
    label: str
    path: Path
    calibration: object
    calibration_source: str

    def checker(self, confidence: float | None = None) -> Checker:
        """The model file loaded afresh: its predicted outage, or its calibrated bound."""
        from uavfl.common.model import predict_outage
        from uavfl.common.modelfile import load_model

        model, meta = load_model(self.path)
        cal = self.calibration

        def outage(xy: np.ndarray) -> np.ndarray:
            pred = predict_outage(model, np.asarray(xy, dtype=np.float64))
            if confidence is None:
                return pred
            return np.asarray(cal.bound(xy, pred, confidence))  # type: ignore[attr-defined]

        what = (
            "the model file's prediction"
            if confidence is None
            else (f"the model file's prediction + the calibration's margin at {confidence:g}")
        )
        return Checker(outage, meta.spec.width_m, meta.spec.length_m, what)


def synthetic_disks(seed: int) -> list[tuple[float, float, float]]:
    """The synthetic map's disks (x, y, radius in metres): random ones and two chains."""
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
    return disks


def synthetic_checker(seed: int) -> Checker:
    """The synthetic map's outage from its disks' formula, built apart from the planner's map."""
    return Checker(disks_outage_fn(synthetic_disks(seed)), 1e4, 1e4, "the disks' formula")


def synthetic(seed: int) -> tuple[OutageMap, list[Query]]:
    """Random disks (outage 0.1 inside, 0.9 outside); queries join the largest connected region's
    points nearest to opposite corners."""
    from scipy import ndimage

    omap = build_map(disks_outage_fn(synthetic_disks(seed)), 1e4, 1e4, 10.0)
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


def trained(model_arg: str | None, raster_m: float) -> TrainedMap:
    """The trained map (--model, else a model fitted centrally to the truth grid, cached) and
    its calibration: the file's, or for a model without one a held-out calibration made here."""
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
    cal: object = meta.calibration
    src = "the file's calibration"
    if cal is None:
        cal, src = holdout_calibration(model, meta), "a held-out calibration made here (40,000)"
    return TrainedMap(omap, f"{meta.version} ({path})", path, cal, src)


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


def ompl_plan(pl: Planner, q: Query, time_s: float) -> tuple[np.ndarray | None, float, float]:
    """OMPL's RRT* on the same free cells at q.p0: (path or None, wall s, CPU s)."""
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
    dt, cpu = time.perf_counter() - t0, time.thread_time() - c0
    if not pdef.hasExactSolution():
        return None, dt, cpu
    path = pdef.getSolutionPath()
    pts = np.array(
        [[path.getState(i)[0], path.getState(i)[1]] for i in range(path.getStateCount())]
    )
    return pts, dt, cpu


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
