"""Reference optimum for tests and the bench: Theta* (any-angle A*) on the free-cell raster.

Vertices are cell centres (start and goal at their exact positions); an edge to any earlier
vertex is taken whenever the straight segment stays inside free cells, so the path is not
restricted to grid directions. Result edges are inside free cells; cut into one-step waypoints
it satisfies both constraints on the raster.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from uavfl.planner.geometry import segment_free
from uavfl.planner.jit import njit


@njit
def _theta_star(free, cx, cy, sx, sy, gx, gy):  # type: ignore[no-untyped-def]
    ny, nx = free.shape
    n = ny * nx
    six = min(max(int(sx / cx), 0), nx - 1)
    siy = min(max(int(sy / cy), 0), ny - 1)
    gix = min(max(int(gx / cx), 0), nx - 1)
    giy = min(max(int(gy / cy), 0), ny - 1)
    s = siy * nx + six
    g = giy * nx + gix
    posx = np.empty(n)
    posy = np.empty(n)
    for iy in range(ny):
        for ix in range(nx):
            posx[iy * nx + ix] = (ix + 0.5) * cx
            posy[iy * nx + ix] = (iy + 0.5) * cy
    posx[s] = sx
    posy[s] = sy
    posx[g] = gx
    posy[g] = gy
    gcost = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    gcost[s] = 0.0
    parent[s] = s
    heap = [(math.hypot(gx - sx, gy - sy), s)]
    dxs = np.array([1, -1, 0, 0, 1, 1, -1, -1])
    dys = np.array([0, 0, 1, -1, 1, -1, 1, -1])
    while len(heap) > 0:
        _f, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = True
        if u == g:
            break
        uy = u // nx
        ux = u - uy * nx
        p = parent[u]
        for k in range(8):
            vx = ux + dxs[k]
            vy = uy + dys[k]
            if vx < 0 or vx >= nx or vy < 0 or vy >= ny:
                continue
            v = vy * nx + vx
            if closed[v] or not free[vy, vx]:
                continue
            if segment_free(free, cx, cy, posx[p], posy[p], posx[v], posy[v]):
                c = gcost[p] + math.hypot(posx[v] - posx[p], posy[v] - posy[p])
                par = p
            elif segment_free(free, cx, cy, posx[u], posy[u], posx[v], posy[v]):
                c = gcost[u] + math.hypot(posx[v] - posx[u], posy[v] - posy[u])
                par = u
            else:
                continue
            if c < gcost[v] - 1e-9:
                gcost[v] = c
                parent[v] = par
                heapq.heappush(heap, (c + math.hypot(gx - posx[v], gy - posy[v]), v))
    if not closed[g]:
        return np.empty((0, 2))
    rev = [g]
    cur = g
    for _ in range(n):
        if cur == s:
            break
        cur = parent[cur]
        rev.append(cur)
    out = np.empty((len(rev), 2))
    for i in range(len(rev)):
        out[i, 0] = posx[rev[len(rev) - 1 - i]]
        out[i, 1] = posy[rev[len(rev) - 1 - i]]
    return out


def reference_path(
    free: np.ndarray,
    cell: tuple[float, float],
    start: tuple[float, float],
    goal: tuple[float, float],
) -> np.ndarray | None:
    """Theta* polyline from start to goal over free cells, or None if they are not joined."""
    out = _theta_star(
        np.ascontiguousarray(free, dtype=np.bool_),
        float(cell[0]),
        float(cell[1]),
        float(start[0]),
        float(start[1]),
        float(goal[0]),
        float(goal[1]),
    )
    return out if out.shape[0] >= 2 else None
