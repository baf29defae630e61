"""One planning request end to end: instant infeasibility answers, RRT*, exact verification."""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from uavfl.common.errors import PlanFailure
from uavfl.planner.certificate import Certificate, LeastP0, Straight
from uavfl.planner.connectivity import Connectivity
from uavfl.planner.geometry import max_step, path_length, point_free, resample, segment_free
from uavfl.planner.graph_search import hop_path
from uavfl.planner.outage_map import OutageMap
from uavfl.planner.rrt import MODES, RRTConfig, refine, run_rrt

# The `reason` of a PlanFailure (uavfl.common.errors) this planner raises.
REASONS = ("start_in_outage", "goal_in_outage", "out_of_area", "infeasible", "budget_exhausted")


@dataclass(frozen=True)
class PlanResult:
    """A verified path: every waypoint checked through the exact outage function."""

    waypoints: np.ndarray
    outage: np.ndarray
    length_m: float
    max_step_m: float
    max_outage: float
    mode: str
    iterations: int
    planning_ms: float
    notes: list[str] = field(default_factory=list)


# The least P0 is exact (no margin): it is the least P0 at which this planner answers with a
# path, by construction. Below it `plan` refuses; at or above it `plan` returns a path, falling
# back (fast mode) to the certificate path whose exact outage defines it (see `certificate`).


# Free masks kept per planner (one per P0 asked recently): 1 byte a cell, so 8 masks of the
# 1000 x 1000 service raster hold 8 MB. A new model gets a new Planner, hence an empty cache.
FREE_CACHE_SIZE = 8


class Planner:
    """Plans over one outage map with its connectivity structure (both immutable, thread-safe)."""

    def __init__(
        self,
        omap: OutageMap,
        step_m: float,
        conn: Connectivity | None = None,
        cfg: RRTConfig | None = None,
        verify_retries: int = 6,
        free_cache_size: int = FREE_CACHE_SIZE,
    ) -> None:
        self.omap = omap
        self.step_m = float(step_m)
        self.conn = conn if conn is not None else Connectivity(omap, step_m)
        self.cfg = cfg or RRTConfig()
        self.verify_retries = verify_retries
        self.free_cache_size = max(0, int(free_cache_size))
        self._free_cache: OrderedDict[float, np.ndarray] = OrderedDict()
        self._free_lock = threading.Lock()
        self.free_cache_misses = 0
        self.least_p0 = LeastP0(omap, self.conn, self.step_m)

    def free_mask(self, p0: float) -> np.ndarray:
        """The shared free mask at p0 (cached, LRU-bounded): callers must copy before writing."""
        with self._free_lock:
            m = self._free_cache.get(p0)
            if m is not None:
                self._free_cache.move_to_end(p0)
                return m
        m = np.ascontiguousarray(self.omap.free_mask(p0))
        with self._free_lock:
            self.free_cache_misses += 1
            if self.free_cache_size:
                self._free_cache[p0] = m
                while len(self._free_cache) > self.free_cache_size:
                    self._free_cache.popitem(last=False)
        return m

    def straight(
        self, start: tuple[float, float], goal: tuple[float, float], p0: float
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The straight segment cut into <= one-step waypoints, when every waypoint's exact
        outage is <= p0 (then it is the shortest path there is); else None."""
        st = self.least_p0.straight(start, goal)
        return None if st.exceeds(p0) else (st.wp, st.outage())

    @property
    def cell(self) -> tuple[float, float]:
        return (self.omap.cell_x, self.omap.cell_y)

    def min_feasible_p0(
        self, start: tuple[float, float], goal: tuple[float, float], ex: np.ndarray | None = None
    ) -> float | None:
        """The exact least P0 at which `plan` answers this pair with a path (None: none below 1).

        The least of: the straight segment's largest exact outage, and the certificate's value
        max(exact endpoint outage, raster bottleneck, certificate path's largest exact outage)."""
        best = self.least_p0.least(start, goal, ex)
        return None if best is None else best.p0

    def certificate(
        self, start: tuple[float, float], goal: tuple[float, float]
    ) -> Certificate | None:
        """The bottleneck path and the least P0 it proves (planner/certificate.py)."""
        return self.least_p0.certificate(start, goal)

    def _bottleneck(self, start: tuple[float, float], goal: tuple[float, float]) -> float:
        return self.least_p0.bottleneck(start, goal)

    def _free(
        self, p0: float, start: tuple[float, float], goal: tuple[float, float]
    ) -> tuple[np.ndarray, bool]:
        """(mask, owned): the cached mask when both endpoint cells are free in it (nothing to
        write, no copy), else a private copy with the endpoint cells opened (checked exactly)."""
        free = self.free_mask(p0)
        iy, ix = self.omap.cell_index(np.array([start, goal]))
        if bool(free[iy, ix].all()):
            return free, False
        free = free.copy()
        free[iy, ix] = True
        return free, True

    def _verify(
        self, wp: np.ndarray, start: tuple[float, float], goal: tuple[float, float], p0: float
    ) -> tuple[bool, np.ndarray]:
        out = self.omap.exact(wp)
        ok = (
            wp.shape[0] >= 2
            and bool(np.all(self.omap.contains(wp)))
            and bool(np.all(out <= p0))
            and max_step(wp) <= self.step_m
            and np.array_equal(wp[0], np.asarray(start, dtype=np.float64))
            and np.array_equal(wp[-1], np.asarray(goal, dtype=np.float64))
        )
        return ok, out

    def plan(
        self,
        start: tuple[float, float],
        goal: tuple[float, float],
        p0: float,
        mode: str = "fast",
        seed: int = 0,
        budget_s: float = 2.0,
    ) -> PlanResult:
        """A verified path or PlanFailure; deterministic in seed unless the budget cuts it short.
        Read top to bottom it is the pipeline (checks, certificate, search, verify); its
        stages share ~10 locals, which is why it stays one method (~100 lines)."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}")
        t0 = time.perf_counter()
        deadline = t0 + budget_s
        start = (float(start[0]), float(start[1]))
        goal = (float(goal[0]), float(goal[1]))
        st: Straight | None = None
        if bool(np.all(self.omap.contains(np.array([start, goal])))):
            # Cost follows the answer: a connected straight segment is optimal, and one exact
            # evaluation of its waypoints decides it (no raster, no search); a refusal reuses
            # what was evaluated of it (highest raster cells first: often one small block).
            st = self.least_p0.straight(start, goal)
            if not st.exceeds(p0):
                wp, out = st.wp, st.outage()
                return PlanResult(
                    waypoints=wp,
                    outage=out,
                    length_m=path_length(wp),
                    max_step_m=max_step(wp),
                    max_outage=float(out.max()),
                    mode=mode,
                    iterations=0,
                    planning_ms=(time.perf_counter() - t0) * 1e3,
                    notes=["straight segment connected"],
                )
        cert = self.least_p0.check(start, goal, p0, st)
        notes: list[str] = []
        iterations = 0
        timed_out = False
        free, owned = self._free(p0, start, goal)
        end_cells = self.omap.cell_index(np.array([start, goal]))
        raw: np.ndarray | None = None
        for attempt in range(self.verify_retries + 1):
            if raw is None or not path_valid(free, self.cell, raw, self.step_m):
                raw, its, cut = self._search(free, start, goal, mode, seed, deadline, notes)
                iterations += its
                timed_out = timed_out or cut
                if raw is None:
                    if mode == "fast":
                        return self._certified(start, goal, p0, cert, t0, iterations, notes, st)
                    if timed_out or mode == "paper":
                        raise PlanFailure(
                            "budget_exhausted",
                            f"no path found within the budget ({budget_s:g} s, {iterations} "
                            f"iterations, mode {mode}); the pair is feasible at this p0 - "
                            "retry with a larger time_budget_s or mode 'fast'",
                            self.min_feasible_p0(start, goal),
                        )
                    break
            path = raw
            if mode == "fast":
                path = refine(free, self.cell, raw, self.step_m, self.cfg.refine_passes)
            wp = resample(path, self.step_m)
            ok, out = self._verify(wp, start, goal, p0)
            if ok:
                return PlanResult(
                    waypoints=wp,
                    outage=out,
                    length_m=path_length(wp),
                    max_step_m=max_step(wp),
                    max_outage=float(out.max()),
                    mode=mode,
                    iterations=iterations,
                    planning_ms=(time.perf_counter() - t0) * 1e3,
                    notes=notes,
                )
            bad = out > p0
            notes.append(f"attempt {attempt}: {int(bad.sum())} waypoint(s) failed the exact check")
            # The raster called those cells connected but the model does not: block them (and,
            # after a few rounds, shrink the whole region by a cell) and plan again.
            iy, ix = self.omap.cell_index(wp[bad])
            if not owned:  # the cached mask is shared: write on a private copy
                free, owned = free.copy(), True
            free[iy, ix] = False
            if attempt >= self.verify_retries // 2:
                free = np.ascontiguousarray(
                    ndimage.binary_erosion(free, structure=np.ones((3, 3), bool))
                )
            free[end_cells] = True
            if time.perf_counter() > deadline:
                break
        if mode == "fast":
            return self._certified(start, goal, p0, cert, t0, iterations, notes, st)
        raise PlanFailure(
            "budget_exhausted" if time.perf_counter() > deadline else "infeasible",
            "no path passed the exact check of every waypoint against the model "
            f"({'; '.join(notes) or 'no candidate'}); the connected corridor is too narrow at "
            f"p0 = {p0:g} - try a slightly larger p0",
            self.min_feasible_p0(start, goal),
        )

    def _certified(
        self,
        start: tuple[float, float],
        goal: tuple[float, float],
        p0: float,
        cert: Certificate | None,
        t0: float,
        iterations: int,
        notes: list[str],
        st: Straight | None = None,
    ) -> PlanResult:
        """The certificate path (exactly checked when made, valid at every P0 >= cert.p0) when
        the search found no verified path; else the refusal with the exact least P0."""
        if cert is None:
            cert = self.certificate(start, goal)
        if cert is None or cert.p0 > p0:
            self.least_p0.refuse(start, goal, p0, st=st)
        assert cert is not None
        return PlanResult(
            waypoints=cert.waypoints,
            outage=cert.outage,
            length_m=path_length(cert.waypoints),
            max_step_m=max_step(cert.waypoints),
            max_outage=float(cert.outage.max()),
            mode="fast",
            iterations=iterations,
            planning_ms=(time.perf_counter() - t0) * 1e3,
            notes=[*notes, "certificate path (the search found no verified path)"],
        )

    def _search(
        self,
        free: np.ndarray,
        start: tuple[float, float],
        goal: tuple[float, float],
        mode: str,
        seed: int,
        deadline: float,
        notes: list[str],
    ) -> tuple[np.ndarray | None, int, bool]:
        """A raw path (edges in free cells or hops) from the RRT*, with the exact fallback."""
        if math.hypot(goal[0] - start[0], goal[1] - start[1]) <= self.step_m:
            return np.array([start, goal]), 0, False
        res = run_rrt(
            mode,
            free,
            self.cell,
            (self.omap.width_m, self.omap.length_m),
            start,
            goal,
            self.step_m,
            seed,
            deadline,
            self.cfg,
        )
        path = res.path
        if path is None and mode == "fast":
            # Joined only through hops over gaps narrower than a step, or cut short: the hop
            # graph search always finds what the connectivity structure promised.
            path = hop_path(free, self.cell, self.conn.offsets, start, goal, self.step_m)
            if path is not None:
                notes.append("hop-graph fallback")
        return path, res.iterations, res.timed_out


def path_valid(
    free: np.ndarray, cell: tuple[float, float], path: np.ndarray, step_m: float
) -> bool:
    """Every vertex in a free cell and every edge inside free cells or a hop <= step_m."""
    hop = step_m * (1.0 - 1e-9)
    for a, b in zip(path[:-1], path[1:], strict=True):
        if not point_free(free, cell[0], cell[1], float(a[0]), float(a[1])):
            return False
        if math.hypot(*(b - a)) <= hop:
            continue
        if not segment_free(
            free, cell[0], cell[1], float(a[0]), float(a[1]), float(b[0]), float(b[1])
        ):
            return False
    return bool(point_free(free, cell[0], cell[1], float(path[-1][0]), float(path[-1][1])))


def warm_up(modes: tuple[str, ...] = MODES, hop_search: bool = True) -> None:
    """Compile (or load from numba's cache) the kernels the given modes run (RRT*, refinement,
    connectivity, the least-P0 certificate of their refusals) and, with hop_search, the
    hop-graph fallback, on a tiny raster: after it a request of those modes compiles nothing."""
    vals = np.full((30, 30), 0.1)
    vals[:22, 12:16] = 0.9  # a wall to plan around
    cell = 10.0

    def fn(xy: np.ndarray) -> np.ndarray:
        ix = np.clip((xy[:, 0] // cell).astype(np.int64), 0, vals.shape[1] - 1)
        iy = np.clip((xy[:, 1] // cell).astype(np.int64), 0, vals.shape[0] - 1)
        return vals[iy, ix]

    omap = OutageMap(300.0, 300.0, vals, vals, fn)
    # Few iterations: the point is to compile (or load) every kernel, not to plan well (paper
    # mode would otherwise run its 400,000 iterations on this tiny map: 5 s). No time budget: on
    # a busy machine compiling takes longer than any budget, and a run cut short before its
    # first iteration would leave that mode's kernels for the first request to compile.
    pl = Planner(
        omap,
        25.0,
        cfg=RRTConfig(fast_max_iterations=600, fast_patience=300, paper_max_iterations=3000),
    )
    start, goal = (50.0, 50.0), (250.0, 50.0)
    for mode in modes:
        pl.plan(start, goal, 0.5, mode=mode, seed=1, budget_s=math.inf)
    if modes:  # every mode's refusals report the least P0: the certificate's search
        pl.min_feasible_p0(start, goal)
    if hop_search:
        hop_path(omap.free_mask(0.5), pl.cell, pl.conn.offsets, start, goal, 25.0)
