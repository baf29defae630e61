"""A quick path over free cells that certifies the least P0: weighted A* on the hop graph.

The least P0 a planner reports must be the P0 from which it answers with a path. The raster
bottleneck is a corner maximum and the model can rise slightly above it inside a cell, so the
bottleneck alone is not it: a path found at the bottleneck level, checked exactly, is. Any path
will do (its exact maximum is what it proves), so the search is greedy: f = g + WEIGHT * h
expands a few thousand cells where plain A* over a 10 km region expands hundreds of thousands.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from uavfl.common.jit import njit

WEIGHT = 4.0


@njit
def _weighted_astar(free, cx, cy, offs, s_cells, g_cells, gx, gy, weight):  # type: ignore[no-untyped-def]
    ny, nx = free.shape
    n = ny * nx
    gcost = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    is_goal = np.zeros(n, dtype=np.bool_)
    for k in range(g_cells.shape[0]):
        is_goal[g_cells[k]] = True
    heap = [(0.0, np.int64(-1))]
    heapq.heappop(heap)
    for k in range(s_cells.shape[0]):
        c = s_cells[k]
        cyy = c // nx
        if free[cyy, c - cyy * nx]:
            gcost[c] = 0.0
            parent[c] = -2
            x = (c - cyy * nx + 0.5) * cx
            y = (cyy + 0.5) * cy
            heapq.heappush(heap, (weight * math.hypot(gx - x, gy - y), c))
    found = -1
    while len(heap) > 0:
        f, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = True
        if is_goal[u]:
            found = u
            break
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
                heapq.heappush(heap, (c + weight * math.hypot(gx - x, gy - y), v))
    if found < 0:
        return np.empty(0, dtype=np.int64)
    count = 1
    cur = found
    while parent[cur] >= 0:
        cur = parent[cur]
        count += 1
    out = np.empty(count, dtype=np.int64)
    cur = found
    for i in range(count - 1, -1, -1):
        out[i] = cur
        cur = parent[cur]
    return out


def cell_path(
    free: np.ndarray,
    cell: tuple[float, float],
    offsets: np.ndarray,
    start_cells: np.ndarray,
    goal_cells: np.ndarray,
    goal: tuple[float, float],
) -> np.ndarray:
    """Flat indices of free cells from one of start_cells to one of goal_cells (empty: none)."""
    return np.asarray(
        _weighted_astar(
            np.ascontiguousarray(free, dtype=np.bool_),
            float(cell[0]),
            float(cell[1]),
            np.ascontiguousarray(offsets, dtype=np.int64),
            np.ascontiguousarray(start_cells, dtype=np.int64),
            np.ascontiguousarray(goal_cells, dtype=np.int64),
            float(goal[0]),
            float(goal[1]),
            WEIGHT,
        )
    )
