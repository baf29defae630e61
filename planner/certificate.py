"""The exact least P0 of a pair: the straight segment, or a bottleneck path checked exactly.

The least P0 a planner reports must be the P0 from which it answers with a path. The raster
bottleneck is a corner maximum and the model can rise slightly above it inside a cell, so the
bottleneck alone is not it: a path at the bottleneck level, checked exactly, is. Any such path
will do (its exact maximum is what it proves); the connectivity's spanning tree holds one for
every pair (planner/connectivity.py), read in time proportional to its length - no search, so a
refusal costs a lookup and one model call on the path's waypoints. That path winds (~3.8x the
straight distance on the trained map, ~2.6x thinned), so it is pulled taut first over cells whose
raster maximum is at most the bottleneck level (1.0-2.4x, median 1.1, on 14 trained-map pairs):
fewer waypoints, fewer model calls.
The straight segment, the other candidate, is evaluated only as far as it decides (`Straight`).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from uavfl.common.errors import PlanFailure
from uavfl.planner.connectivity import Connectivity
from uavfl.planner.geometry import resample, shortcut_below
from uavfl.planner.outage_map import OutageMap

# Within this much above the raster bottleneck, `Planner.plan` computes the certificate first:
# there the model's rise inside a cell could decide between a path and a refusal.
NEAR = 1e-3

# Certificates kept per planner: the latest (start, goal) pairs asked, so a refusal followed by
# the request at its reported P0 reuses the same path.
CERT_CACHE_SIZE = 64


@dataclass(frozen=True, eq=False)
class Certificate:
    """A path found at the raster bottleneck, every waypoint checked exactly; valid at P0 >= p0."""

    waypoints: np.ndarray
    outage: np.ndarray
    p0: float


# The look-ahead (vertices) of each pass of `pull`: the first, on the tree path's cells, also
# thins it (the path winds, ~2 cells per 10 m of progress on the trained map, so a one-step hop
# often skips 5-10 of them); the later ones, on the fewer vertices each kept, reach further.
PULL_WINDOWS = (16, 48, 48, 48)


def pull(
    upper: np.ndarray, cell: tuple[float, float], pts: np.ndarray, level: float, hop: float
) -> np.ndarray:
    """A subsequence of pts (ends kept) whose edges are hops <= `hop` or cross only cells with
    `upper` <= level (C-contiguous corner maxima: the model stays near the level there). Only
    waypoints are constrained, so a path of free cell centres stays one."""
    idx = np.arange(len(pts))
    for window in PULL_WINDOWS:
        idx = idx[shortcut_below(upper, level, cell[0], cell[1], pts[idx], hop, window)]
    return pts[idx]


# The straight segment's waypoints are evaluated in these blocks, highest raster cell first, so a
# refusal usually stops after the first: the blocks are fixed per pair, hence so are the numbers.
# A segment of at most STRAIGHT_WHOLE waypoints is one block (one model call: a short plan).
STRAIGHT_BLOCKS = (16, 64)
STRAIGHT_WHOLE = 32


class Straight:
    """The straight segment cut into <= one-step waypoints; their exact outages are evaluated
    lazily, in the waypoints' order of decreasing raster `upper` (where the model is highest)."""

    def __init__(
        self, omap: OutageMap, start: tuple[float, float], goal: tuple[float, float], step_m: float
    ) -> None:
        self.omap = omap
        self.wp = resample(np.array([start, goal], dtype=np.float64), step_m)
        iy, ix = omap.cell_index(self.wp)
        self._order = np.argsort(-omap.upper[iy, ix], kind="stable")
        self._out = np.full(len(self.wp), np.nan)
        self._done = 0  # the first `_done` of `_order` are evaluated
        self._seen = -math.inf  # their largest outage

    def _more(self) -> bool:
        """Evaluate the next block; False when all are evaluated."""
        n = len(self._order)
        if self._done >= n:
            return False
        end = n
        for b in STRAIGHT_BLOCKS if n > STRAIGHT_WHOLE else ():
            if self._done < b < n:
                end = b
                break
        sel = self._order[self._done : end]
        vals = self.omap.exact(self.wp[sel])
        self._out[sel] = vals
        top = float(vals.max())
        self._seen = max(self._seen, math.inf if math.isnan(top) else top)  # NaN: never free
        self._done = end
        return True

    def exceeds(self, level: float) -> bool:
        """Some waypoint's exact outage is > level (evaluates only until that is known)."""
        while self._seen <= level and self._more():
            pass
        return self._seen > level

    def reaches(self, level: float) -> bool:
        """Some waypoint's exact outage is >= level."""
        while self._seen < level and self._more():
            pass
        return self._seen >= level

    def outage(self) -> np.ndarray:
        """Every waypoint's exact outage."""
        while self._more():
            pass
        return self._out

    def certificate(self) -> Certificate:
        out = self.outage()
        return Certificate(self.wp, out, float(out.max()))


class LeastP0:
    """The least P0 of pairs on one map (immutable inputs, a locked cache: thread-safe)."""

    def __init__(self, omap: OutageMap, conn: Connectivity, step_m: float) -> None:
        self.omap = omap
        self.conn = conn
        self.step_m = float(step_m)
        self._cache: OrderedDict[tuple[tuple[float, float], ...], Certificate] = OrderedDict()
        self._lock = threading.Lock()
        self._upper = conn.values.reshape(omap.shape)  # C-contiguous (a view, no copy)

    def ends(self, start: tuple[float, float], goal: tuple[float, float]) -> np.ndarray:
        return self.omap.exact(np.array([start, goal], dtype=np.float64))

    def bottleneck(
        self, start: tuple[float, float], goal: tuple[float, float], ex: np.ndarray | None = None
    ) -> float:
        """max(exact endpoint outages, raster bottleneck): no path below it (inf: none)."""
        if ex is None:
            ex = self.ends(start, goal)
        return max(float(ex[0]), float(ex[1]), self.conn.bottleneck(start, goal))

    def straight(self, start: tuple[float, float], goal: tuple[float, float]) -> Straight:
        return Straight(self.omap, start, goal, self.step_m)

    def least(
        self,
        start: tuple[float, float],
        goal: tuple[float, float],
        ex: np.ndarray | None = None,
        st: Straight | None = None,
    ) -> Certificate | None:
        """The certificate with the least P0 (straight segment or `certificate`), None: no path
        below P0 = 1 (or an end outside the area). The straight segment is evaluated only as
        far as it can matter: whole when it may beat the certificate, else until it is known not
        to (one waypoint at or above the certificate's P0)."""
        pts = np.array([start, goal], dtype=np.float64)
        if not bool(np.all(self.omap.contains(pts))):
            return None
        if st is None:
            st = self.straight(start, goal)
        if ex is None:
            ex = self.ends(start, goal)
        if not st.exceeds(self.bottleneck(start, goal, ex)):  # no certificate can beat it
            best = st.certificate()
            return best if best.p0 < 1.0 else None
        cert = self.certificate(start, goal, ex)
        if cert is None or not st.reaches(cert.p0):
            best = st.certificate()
            if cert is not None and cert.p0 < best.p0:
                best = cert
        else:
            best = cert
        return best if math.isfinite(best.p0) and best.p0 < 1.0 else None

    def certificate(
        self, start: tuple[float, float], goal: tuple[float, float], ex: np.ndarray | None = None
    ) -> Certificate | None:
        """A path at the raster bottleneck level and the least P0 it proves (None: no path).

        The spanning-tree path between the entry cells that give the bottleneck (hops <= one
        step plus the edge neighbours, every cell's upper <= the bottleneck); its cell centres,
        thinned and pulled taut over cells with upper <= the level (`pull`), cut into <= one-step
        waypoints, are checked exactly: p0 = max(bottleneck, endpoint and waypoint outages).
        Cached per pair."""
        key = (start, goal)
        with self._lock:
            hit = self._cache.get(key)
        if hit is not None:
            return hit
        if ex is None:
            ex = self.ends(start, goal)
        raster, cells = self.conn.bottleneck_path(start, goal)
        raw = max(float(ex[0]), float(ex[1]), raster)
        if not (math.isfinite(raw) and raw < 1.0) or cells.size == 0:
            return None
        cx, cy = self.omap.cell_x, self.omap.cell_y
        iy, ix = np.divmod(cells, self.omap.shape[1])
        mid = np.column_stack([(ix + 0.5) * cx, (iy + 0.5) * cy])
        pts = np.vstack([np.asarray([start]), mid, np.asarray([goal])])
        hop = self.step_m * (1.0 - 1e-9)
        cert = self._checked(pull(self._upper, (cx, cy), pts, raw, hop), raw)
        if cert.p0 >= raw + NEAR:
            # The model is far above the raster inside a cell the pulled path crosses (a
            # function not close to linear across a cell): there the search could beat it, so
            # try the tree path's own cell centres, hops only (level -inf), and keep the lower.
            alt = self._checked(pull(self._upper, (cx, cy), pts, -math.inf, hop), raw)
            if alt.p0 < cert.p0:
                cert = alt
        with self._lock:
            self._cache[key] = cert
            while len(self._cache) > CERT_CACHE_SIZE:
                self._cache.popitem(last=False)
        return cert

    def _checked(self, pts: np.ndarray, raw: float) -> Certificate:
        wp = resample(pts, self.step_m)
        out = self.omap.exact(wp)
        return Certificate(wp, out, max(raw, float(out.max())))

    def check(
        self,
        start: tuple[float, float],
        goal: tuple[float, float],
        p0: float,
        st: Straight | None = None,
    ) -> Certificate | None:
        """Raise PlanFailure for the instantly decidable failures (the straight segment aside).

        Returns the certificate when it was computed (p0 within NEAR of the bottleneck, where
        it decides), else None: then the raster says connected and a certificate exists at
        every P0 >= the bottleneck + NEAR in practice (the model's rise inside a cell is ~1e-5).
        """
        for name, pt in (("start", start), ("goal", goal)):
            if not bool(self.omap.contains(np.array(pt))):
                raise PlanFailure(
                    "out_of_area",
                    f"{name} ({pt[0]:g}, {pt[1]:g}) is outside the area "
                    f"[0, {self.omap.width_m:g}] x [0, {self.omap.length_m:g}] m",
                )
        ex = self.ends(start, goal)
        raw = self.bottleneck(start, goal, ex)
        cert = None
        if raw <= p0 < raw + NEAR:
            cert = self.certificate(start, goal, ex)
            if cert is not None and cert.p0 <= p0:
                return cert
        if ex[0] <= p0 and ex[1] <= p0 and raw <= p0 and cert is None:
            return None
        self.refuse(start, goal, p0, ex, st)
        raise AssertionError("unreachable")  # refuse raises

    def refuse(
        self,
        start: tuple[float, float],
        goal: tuple[float, float],
        p0: float,
        ex: np.ndarray | None = None,
        st: Straight | None = None,
    ) -> None:
        """Raise the PlanFailure of a pair that has no path at p0, with the exact least P0."""
        if ex is None:
            ex = self.ends(start, goal)
        best = self.least(start, goal, ex, st)
        mfp = None if best is None else best.p0
        hint = (
            f"; the pair becomes feasible from p0 = {mfp!r}"
            if mfp is not None
            else "; no p0 below 1 joins them on this map"
        )
        if ex[0] > p0:
            raise PlanFailure(
                "start_in_outage",
                f"start is in outage: predicted outage {ex[0]:.4f} > p0 = {p0:g}{hint}",
                mfp,
            )
        if ex[1] > p0:
            raise PlanFailure(
                "goal_in_outage",
                f"goal is in outage: predicted outage {ex[1]:.4f} > p0 = {p0:g}{hint}",
                mfp,
            )
        raise PlanFailure(
            "infeasible", f"start and goal are not connected at p0 = {p0:g}{hint}", mfp
        )
