"""A* over the step-bounded hop graph of free cells: the exact fallback when RRT* finds nothing.

It searches the same graph the connectivity structure is built on, so whenever that structure
says two points are joined at P0 this finds a path (cell centres, every hop <= one step).
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from uavfl.common.jit import njit


@njit
def _astar(free, cx, cy, offs, s_cells, s_cost, g_cells, g_cost, gx, gy):  # type: ignore[no-untyped-def]
    ny, nx = free.shape
    n = ny * nx
    gcost = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    goal_extra = np.full(n, np.inf)
    for k in range(g_cells.shape[0]):
        goal_extra[g_cells[k]] = g_cost[k]
    heap = [(0.0, np.int64(-1))]
    heapq.heappop(heap)
    for k in range(s_cells.shape[0]):
        c = s_cells[k]
        cyy = c // nx
        if free[cyy, c - cyy * nx] and s_cost[k] < gcost[c]:
            gcost[c] = s_cost[k]
            parent[c] = -2  # joined to the start point
            x = (c - cyy * nx + 0.5) * cx
            y = (cyy + 0.5) * cy
            heapq.heappush(heap, (s_cost[k] + math.hypot(gx - x, gy - y), c))
    best = np.inf
    best_cell = -1
    while len(heap) > 0:
        f, u = heapq.heappop(heap)
        if f >= best:
            break
        if closed[u]:
            continue
        closed[u] = True
        if goal_extra[u] < np.inf and gcost[u] + goal_extra[u] < best:
            best = gcost[u] + goal_extra[u]
            best_cell = u
        uy = u // nx
        ux = u - uy * nx
        for o in range(offs.shape[0]):
            vy = uy + offs[o, 0]
            vx = ux + offs[o, 1]
            if vx < 0 or vx >= nx or vy < 0 or vy >= ny or not free[vy, vx]:
                continue
            v = vy * nx + vx
            if closed[v]:
                continue
            c = gcost[u] + math.hypot(offs[o, 1] * cx, offs[o, 0] * cy)
            if c < gcost[v]:
                gcost[v] = c
                parent[v] = u
                x = (vx + 0.5) * cx
                y = (vy + 0.5) * cy
                heapq.heappush(heap, (c + math.hypot(gx - x, gy - y), v))
    if best_cell < 0:
        return np.empty(0, dtype=np.int64)
    rev = [best_cell]
    cur = best_cell
    for _ in range(n):
        if parent[cur] < 0:
            break
        cur = parent[cur]
        rev.append(cur)
    out = np.empty(len(rev), dtype=np.int64)
    for i in range(len(rev)):
        out[i] = rev[len(rev) - 1 - i]
    return out


def hop_path(
    free: np.ndarray,
    cell: tuple[float, float],
    offsets: np.ndarray,
    start: tuple[float, float],
    goal: tuple[float, float],
    step_m: float,
) -> np.ndarray | None:
    """Shortest start -> goal path over free cell centres with hops <= step_m, or None."""
    cx, cy = float(cell[0]), float(cell[1])
    ny, nx = free.shape
    bound = step_m * (1.0 - 1e-9)

    def around(p: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        ix = min(max(int(p[0] / cx), 0), nx - 1)
        iy = min(max(int(p[1] / cy), 0), ny - 1)
        rx, ry = int(bound // cx) + 1, int(bound // cy) + 1
        cells, costs = [], []
        for yy in range(max(0, iy - ry), min(ny, iy + ry + 1)):
            for xx in range(max(0, ix - rx), min(nx, ix + rx + 1)):
                d = math.hypot((xx + 0.5) * cx - p[0], (yy + 0.5) * cy - p[1])
                if d <= bound:
                    cells.append(yy * nx + xx)
                    costs.append(d)
        return np.asarray(cells, dtype=np.int64), np.asarray(costs, dtype=np.float64)

    # Only true hops: the edge-neighbour links the connectivity adds for coarse cells are longer.
    lengths = np.hypot(offsets[:, 1] * cx, offsets[:, 0] * cy)
    offsets = offsets[lengths <= bound]
    sc, scost = around(start)
    gc, gcost = around(goal)
    if sc.size == 0 or gc.size == 0:
        return None
    cells = _astar(
        np.ascontiguousarray(free, dtype=np.bool_),
        cx,
        cy,
        np.ascontiguousarray(offsets, dtype=np.int64),
        sc,
        scost,
        gc,
        gcost,
        float(goal[0]),
        float(goal[1]),
    )
    if cells.size == 0:
        return None
    iy, ix = np.divmod(cells, nx)
    mid = np.column_stack([(ix + 0.5) * cx, (iy + 0.5) * cy])
    return np.vstack(
        [np.asarray([start], dtype=np.float64), mid, np.asarray([goal], dtype=np.float64)]
    )
