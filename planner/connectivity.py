"""Bottleneck (minimax) outage between raster cells over the hop graph, O(log n) per query.

Cells are joined when their centres are at most one step (25 m) apart. Adding cells in order of
increasing outage to a union-by-rank forest (no path compression, so depth stays O(log n)) and
stamping each link with the outage at which it was made gives, for any two cells, the least P0
at which they lie in one connected region: the largest stamp on the forest path between them.
The cell pair behind each link is a minimum spanning tree of the hop graph (edge weight: the
larger outage of its ends), kept rooted: its path between two cells is a bottleneck path, found
in time proportional to its length (the least-P0 certificate's path, planner/certificate.py).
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


def _build(values: np.ndarray, ny: int, nx: int, offs: np.ndarray) -> tuple[np.ndarray, ...]:
    """(parent, level, tree, depth): the forest and the rooted spanning tree. The sort and the
    allocations are numpy's: inside a kernel numba would compile its own merge sort, seconds of
    every fresh start."""
    n = ny * nx
    order = np.argsort(values, kind="stable")
    parent = np.arange(n, dtype=np.int64)
    level = np.full(n, np.inf)
    eu = np.full(n, -1, dtype=np.int64)
    ev = np.full(n, -1, dtype=np.int64)
    rank = np.zeros(n, dtype=np.int8)
    _link(values, nx, ny, offs, order, parent, rank, level, np.zeros(n, bool), eu, ev)
    tree = np.full(n, -1, dtype=np.int64)
    depth = np.full(n, -1, dtype=np.int64)
    start = np.zeros(n + 1, dtype=np.int64)
    _root_tree(eu, ev, start, np.empty(2 * n, dtype=np.int64), tree, depth, np.empty(n, np.int64))
    return parent, level, tree, depth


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
    eu: np.ndarray,
    ev: np.ndarray,
) -> None:
    """Union by rank in `order`, stamping each link with the outage it was made at and keeping
    the cell pair (eu, ev) that made it (a spanning-tree edge)."""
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
            eu[rb] = c
            ev[rb] = nb_
            if rank[ra] == rank[rb]:
                rank[ra] += 1


@njit
def _root_tree(
    eu: np.ndarray,
    ev: np.ndarray,
    start: np.ndarray,
    adj: np.ndarray,
    tree: np.ndarray,
    depth: np.ndarray,
    queue: np.ndarray,
) -> None:
    """Root the spanning forest of edges (eu[k], ev[k]) (k with eu[k] >= 0): tree parent and
    depth of every cell, breadth first from the lowest cell of each component."""
    n = eu.shape[0]
    for k in range(n):  # adjacency in CSR form: counts, prefix sums, fill
        if eu[k] >= 0:
            start[eu[k] + 1] += 1
            start[ev[k] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:-1].copy()
    for k in range(n):
        if eu[k] >= 0:
            adj[fill[eu[k]]] = ev[k]
            fill[eu[k]] += 1
            adj[fill[ev[k]]] = eu[k]
            fill[ev[k]] += 1
    for r in range(n):
        if depth[r] >= 0:
            continue
        depth[r] = 0
        queue[0] = r
        head, tail = 0, 1
        while head < tail:
            u = queue[head]
            head += 1
            for e in range(start[u], start[u + 1]):
                w = adj[e]
                if depth[w] < 0:
                    depth[w] = depth[u] + 1
                    tree[w] = u
                    queue[tail] = w
                    tail += 1


@njit
def _tree_path(tree: np.ndarray, depth: np.ndarray, a: int, b: int) -> np.ndarray:
    """Cells on the spanning-tree path a -> b (both ends included; empty: not joined)."""
    x, y, na, nb = a, b, 0, 0
    while depth[x] > depth[y]:
        x = tree[x]
        na += 1
    while depth[y] > depth[x]:
        y = tree[y]
        nb += 1
    while x != y:
        if tree[x] < 0 or tree[y] < 0:
            return np.empty(0, dtype=np.int64)
        x, y = tree[x], tree[y]
        na += 1
        nb += 1
    out = np.empty(na + nb + 1, dtype=np.int64)
    x = a
    for i in range(na + 1):  # a up to the meeting cell
        out[i] = x
        x = tree[x]
    y = b
    for i in range(nb):  # b up to just below it, written from the far end
        out[na + nb - i] = y
        y = tree[y]
    return out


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
) -> tuple[float, int, int]:
    """The least bottleneck over the pairs (sa[i], ga[j]) and the first pair that has it."""
    best = np.inf
    bi, bj = 0, 0
    for i in range(sa.shape[0]):
        for j in range(ga.shape[0]):
            v = _bottleneck(parent, level, values, sa[i], ga[j])
            if v < best:
                best = v
                bi, bj = i, j
    return best, bi, bj


class Connectivity:
    """Instant answers: are two points in one connected region at P0, and from which P0 on."""

    def __init__(
        self,
        omap: OutageMap,
        step_m: float,
        forest: tuple[np.ndarray, ...] | None = None,
    ) -> None:
        """`forest` = (parent, level, tree, depth) saved from an earlier build of the same map
        and step."""
        self.omap = omap
        self.step_m = float(step_m)
        ny, nx = omap.shape
        self.offsets = hop_offsets(omap.cell_x, omap.cell_y, step_m)
        self.values = np.ascontiguousarray(omap.upper.ravel(), dtype=np.float64)
        if forest is None:
            forest = _build(self.values, ny, nx, self.offsets)
        if len(forest) != 4 or any(a.shape != (ny * nx,) for a in forest):
            raise ValueError("saved connectivity does not match the map's shape")
        self.parent, self.tree, self.depth = (
            np.ascontiguousarray(forest[i], dtype=np.int64) for i in (0, 2, 3)
        )
        self.level = np.ascontiguousarray(forest[1], dtype=np.float64)

    @property
    def forest(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What `Connectivity(omap, step_m, forest=...)` rebuilds this from (saved on disk)."""
        return self.parent, self.level, self.tree, self.depth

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
        return self.bottleneck_path(a, b, cells=False)[0]

    def bottleneck_path(
        self, a: tuple[float, float], b: tuple[float, float], cells: bool = True
    ) -> tuple[float, np.ndarray]:
        """(least raster P0 joining the cells around a and b, inf if never; with `cells`, the
        flat indices of a path of cells joined by hops from a's cells to b's at that P0: every
        cell's `upper` is <= it)."""
        sa, ga = self.entry_cells(a), self.entry_cells(b)
        best, i, j = _best_pair(self.parent, self.level, self.values, sa, ga)
        if not cells or not math.isfinite(best):
            return float(best), np.empty(0, dtype=np.int64)
        return float(best), _tree_path(self.tree, self.depth, int(sa[i]), int(ga[j]))

    def cell_bottleneck(self, ca: int, cb: int) -> float:
        return float(_bottleneck(self.parent, self.level, self.values, ca, cb))
