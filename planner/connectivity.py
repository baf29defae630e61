"""Bottleneck (minimax) outage between raster cells over the hop graph, O(log n) per query.

Cells are joined when their centres are at most one step (25 m) apart. Adding cells in order of
increasing outage to a union-by-rank forest (no path compression, so depth stays O(log n)) and
stamping each link with the outage at which it was made gives, for any two cells, the least P0
at which they lie in one connected region: the largest stamp on the forest path between them.
"""

from __future__ import annotations

import math

import numpy as np

from uavfl.common.jit import njit
from uavfl.planner.outage_map import OutageMap


def hop_offsets(cell_x: float, cell_y: float, step_m: float) -> np.ndarray:
    """(k, 2) cell offsets (dy, dx): centres within the step bound, plus the 4 edge neighbours.

    Edge-adjacent free cells are always joined (a path crosses their shared edge in short steps),
    even when cells are coarser than the step.
    """
    bound = step_m * (1.0 - 1e-9)
    rx = int(bound // cell_x)
    ry = int(bound // cell_y)
    offs = [
        (dy, dx)
        for dy in range(-ry, ry + 1)
        for dx in range(-rx, rx + 1)
        if (dx or dy) and math.hypot(dx * cell_x, dy * cell_y) <= bound
    ]
    for o in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        if o not in offs:
            offs.append(o)
    return np.asarray(offs, dtype=np.int64).reshape(-1, 2)


@njit
def _find(parent: np.ndarray, a: int) -> int:
    while parent[a] != a:
        a = parent[a]
    return a


def _build(values: np.ndarray, ny: int, nx: int, offs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(parent, level) of the forest. The sort and the allocations are numpy's: inside the
    kernel numba would compile its own merge sort, seconds of every fresh start."""
    n = ny * nx
    order = np.argsort(values, kind="stable")
    parent = np.arange(n, dtype=np.int64)
    level = np.full(n, np.inf)
    _link(values, nx, ny, offs, order, parent, np.zeros(n, dtype=np.int8), level, np.zeros(n, bool))
    return parent, level


@njit
def _link(
    values: np.ndarray,
    nx: int,
    ny: int,
    offs: np.ndarray,
    order: np.ndarray,
    parent: np.ndarray,
    rank: np.ndarray,
    level: np.ndarray,
    active: np.ndarray,
) -> None:
    """Union by rank in `order`, stamping each link with the outage it was made at."""
    for k in range(order.shape[0]):
        c = order[k]
        active[c] = True
        v = values[c]
        cy = c // nx
        cx = c - cy * nx
        for o in range(offs.shape[0]):
            yy = cy + offs[o, 0]
            xx = cx + offs[o, 1]
            if yy < 0 or yy >= ny or xx < 0 or xx >= nx:
                continue
            nb_ = yy * nx + xx
            if not active[nb_]:
                continue
            ra = _find(parent, c)
            rb = _find(parent, nb_)
            if ra == rb:
                continue
            if rank[ra] < rank[rb]:
                ra, rb = rb, ra
            parent[rb] = ra
            level[rb] = v
            if rank[ra] == rank[rb]:
                rank[ra] += 1


@njit
def _bottleneck(parent: np.ndarray, level: np.ndarray, values: np.ndarray, a: int, b: int) -> float:
    res = max(values[a], values[b])
    # Link stamps grow towards the roots: climb the side with the smaller stamp until they meet.
    while a != b:
        la = level[a]
        lb = level[b]
        if la == np.inf and lb == np.inf:
            return np.inf
        if la <= lb:
            res = max(res, la)
            a = parent[a]
        else:
            res = max(res, lb)
            b = parent[b]
    return res


@njit
def _best_pair(
    parent: np.ndarray, level: np.ndarray, values: np.ndarray, sa: np.ndarray, ga: np.ndarray
) -> float:
    best = np.inf
    for i in range(sa.shape[0]):
        for j in range(ga.shape[0]):
            v = _bottleneck(parent, level, values, sa[i], ga[j])
            if v < best:
                best = v
    return best


class Connectivity:
    """Instant answers: are two points in one connected region at P0, and from which P0 on."""

    def __init__(
        self,
        omap: OutageMap,
        step_m: float,
        forest: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """`forest` = (parent, level) saved from an earlier build of the same map and step."""
        self.omap = omap
        self.step_m = float(step_m)
        ny, nx = omap.shape
        self.offsets = hop_offsets(omap.cell_x, omap.cell_y, step_m)
        self.values = np.ascontiguousarray(omap.upper.ravel(), dtype=np.float64)
        if forest is None:
            self.parent, self.level = _build(self.values, ny, nx, self.offsets)
        else:
            parent, level = forest
            if parent.shape != (ny * nx,) or level.shape != (ny * nx,):
                raise ValueError("saved connectivity does not match the map's shape")
            self.parent = np.ascontiguousarray(parent, dtype=np.int64)
            self.level = np.ascontiguousarray(level, dtype=np.float64)

    def entry_cells(self, xy: tuple[float, float]) -> np.ndarray:
        """Flat indices of cells a waypoint at xy can reach in one step (its own cell first)."""
        om = self.omap
        ny, nx = om.shape
        iy, ix = om.cell_index(np.array([xy]))
        iy0, ix0 = int(iy[0]), int(ix[0])
        cells = [iy0 * nx + ix0]
        bound = self.step_m * (1.0 - 1e-9)
        for dy, dx in self.offsets:
            yy, xx = iy0 + int(dy), ix0 + int(dx)
            if 0 <= yy < ny and 0 <= xx < nx:
                cxm, cym = om.cell_center(yy, xx)
                if math.hypot(cxm - xy[0], cym - xy[1]) <= bound:
                    cells.append(yy * nx + xx)
        return np.asarray(cells, dtype=np.int64)

    def bottleneck(self, a: tuple[float, float], b: tuple[float, float]) -> float:
        """Least raster P0 joining the cells around a and b (inf if never)."""
        return float(
            _best_pair(
                self.parent, self.level, self.values, self.entry_cells(a), self.entry_cells(b)
            )
        )

    def cell_bottleneck(self, ca: int, cb: int) -> float:
        return float(_bottleneck(self.parent, self.level, self.values, ca, cb))
