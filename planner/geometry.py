"""Raster geometry kernels (numba): segment-in-free-cells tests, path shortening, resampling."""

from __future__ import annotations

import math

import numpy as np

from uavfl.common.jit import njit

# Grid coordinates are clamped this far inside the raster so a point on the far edge of the
# area (x == width) falls into the last cell instead of one past it.
_EDGE = 1e-9


@njit
def _cell(g: float, n: int) -> int:
    i = int(math.floor(g))
    if i < 0:
        return 0
    if i > n - 1:
        return n - 1
    return i


@njit
def _blocked_prefix(
    grid: np.ndarray,
    level: float,
    sign: int,
    cx: float,
    cy: float,
    x0: float,
    y0: float,
    x1: float,
    y1: float,
) -> float:
    """Walk every cell the segment touches (supercover DDA); a cell is blocked when
    sign * grid > level (a free mask: sign -1, level -0.5; a raster under a level: 1, level).

    Returns 2.0 when no touched cell is blocked, -1.0 when the first cell is blocked, else the
    segment parameter t in [0, 1] at which the first blocked cell is entered. Where the segment
    passes exactly through a cell corner both side cells must be free (conservative).

    One loop on purpose: a numba kernel of the planner's hottest path, where a call per cell
    would cost more than the walk."""
    ny, nx = grid.shape
    gx0 = min(max(x0 / cx, 0.0), nx - _EDGE)
    gy0 = min(max(y0 / cy, 0.0), ny - _EDGE)
    gx1 = min(max(x1 / cx, 0.0), nx - _EDGE)
    gy1 = min(max(y1 / cy, 0.0), ny - _EDGE)
    ix = _cell(gx0, nx)
    iy = _cell(gy0, ny)
    ex = _cell(gx1, nx)
    ey = _cell(gy1, ny)
    if sign * grid[iy, ix] > level:
        return -1.0
    dx = gx1 - gx0
    dy = gy1 - gy0
    inf = 1e300
    if dx > 0:
        sx = 1
        tdx = 1.0 / dx
        tmx = (ix + 1 - gx0) / dx
    elif dx < 0:
        sx = -1
        tdx = -1.0 / dx
        tmx = (gx0 - ix) / -dx
    else:
        sx = 0
        tdx = inf
        tmx = inf
    if dy > 0:
        sy = 1
        tdy = 1.0 / dy
        tmy = (iy + 1 - gy0) / dy
    elif dy < 0:
        sy = -1
        tdy = -1.0 / dy
        tmy = (gy0 - iy) / -dy
    else:
        sy = 0
        tdy = inf
        tmy = inf
    limit = abs(ex - ix) + abs(ey - iy) + 4
    for _ in range(limit):
        if ix == ex and iy == ey:
            return 2.0
        if abs(tmx - tmy) < 1e-12:
            t = tmx
            if t > 1.0:
                return 2.0
            # exact corner crossing: both side cells count as touched
            nx_ = ix + sx
            ny_ = iy + sy
            if nx_ < 0 or nx_ >= nx or ny_ < 0 or ny_ >= ny:
                return 2.0
            if sign * grid[iy, nx_] > level or sign * grid[ny_, ix] > level:
                return t
            ix = nx_
            iy = ny_
            tmx += tdx
            tmy += tdy
        elif tmx < tmy:
            t = tmx
            if t > 1.0:
                return 2.0
            ix += sx
            if ix < 0 or ix >= nx:
                return 2.0
            tmx += tdx
        else:
            t = tmy
            if t > 1.0:
                return 2.0
            iy += sy
            if iy < 0 or iy >= ny:
                return 2.0
            tmy += tdy
        if sign * grid[iy, ix] > level:
            return t
    return 2.0


@njit
def free_prefix(
    free: np.ndarray, cx: float, cy: float, x0: float, y0: float, x1: float, y1: float
) -> float:
    """`_blocked_prefix` on a free mask: 2.0 all free, -1.0 first cell blocked, else the t at
    which the first blocked cell is entered."""
    return _blocked_prefix(free, -0.5, -1, cx, cy, x0, y0, x1, y1)


@njit
def segment_below(
    grid: np.ndarray, level: float, cx: float, cy: float, x0: float, y0: float, x1: float, y1: float
) -> bool:
    """True when every cell the segment touches has grid <= level: `segment_free` on the mask
    grid <= level without building it (the same supercover walk, corners counting both sides)."""
    return _blocked_prefix(grid, level, 1, cx, cy, x0, y0, x1, y1) == 2.0


@njit
def segment_free(
    free: np.ndarray, cx: float, cy: float, x0: float, y0: float, x1: float, y1: float
) -> bool:
    """True when every raster cell the segment touches is free."""
    return free_prefix(free, cx, cy, x0, y0, x1, y1) > 1.5


@njit
def point_free(free: np.ndarray, cx: float, cy: float, x: float, y: float) -> bool:
    ny, nx = free.shape
    return free[
        _cell(min(max(y / cy, 0.0), ny - _EDGE), ny), _cell(min(max(x / cx, 0.0), nx - _EDGE), nx)
    ]


@njit
def _edge_ok(
    free: np.ndarray, cx: float, cy: float, p: np.ndarray, i: int, j: int, hop: float
) -> bool:
    # An edge is usable if it stays inside free cells, or if it is one hop of at most the step
    # bound between two free waypoints (only waypoints are constrained).
    d = math.hypot(p[j, 0] - p[i, 0], p[j, 1] - p[i, 1])
    if d <= hop:
        return True
    return segment_free(free, cx, cy, p[i, 0], p[i, 1], p[j, 0], p[j, 1])


@njit
def shortcut(free: np.ndarray, cx: float, cy: float, pts: np.ndarray, hop: float) -> np.ndarray:
    """Greedy shortcut: from each kept vertex jump to the farthest vertex reachable by a valid edge.

    Consecutive input vertices must already be joined by valid edges; the result is a subsequence.
    """
    n = pts.shape[0]
    keep = np.empty(n, dtype=np.int64)
    k = 0
    i = 0
    keep[k] = 0
    k += 1
    while i < n - 1:
        j = n - 1
        while j > i + 1 and not _edge_ok(free, cx, cy, pts, i, j, hop):
            j -= 1
        keep[k] = j
        k += 1
        i = j
    out = np.empty((k, 2))
    for m in range(k):
        out[m, 0] = pts[keep[m], 0]
        out[m, 1] = pts[keep[m], 1]
    return out


@njit
def shortcut_below(
    grid: np.ndarray, level: float, cx: float, cy: float, pts: np.ndarray, hop: float, window: int
) -> np.ndarray:
    """The indices of a greedy shortcut of pts (ends kept): from each kept vertex the farthest of
    the next `window` joined to it by a hop <= hop or a segment over cells with grid <= level.
    Linear in the path's length (an unbounded look-ahead is quadratic)."""
    n = pts.shape[0]
    keep = np.empty(n, dtype=np.int64)
    k = 1
    keep[0] = 0
    i = 0
    while i < n - 1:
        j = min(n - 1, i + window)
        while j > i + 1:
            d = math.hypot(pts[j, 0] - pts[i, 0], pts[j, 1] - pts[i, 1])
            if d <= hop or segment_below(
                grid, level, cx, cy, pts[i, 0], pts[i, 1], pts[j, 0], pts[j, 1]
            ):
                break
            j -= 1
        keep[k] = j
        k += 1
        i = j
    return keep[:k].copy()


@njit
def cut_corners(
    free: np.ndarray, cx: float, cy: float, pts: np.ndarray, passes: int, hop: float
) -> np.ndarray:
    """Tighten a polyline towards the taut path of its homotopy class.

    At each interior vertex b (neighbours a, c, both edges inside free cells) find by bisection
    the largest lambda with the chord b + lambda(a - b) -> b + lambda(c - b) inside free cells and
    replace b by the chord's ends; then drop vertices made redundant by a greedy shortcut.
    Every edge of the result is inside free cells or a short hop that was already there.
    """
    cur = pts.copy()
    for _ in range(passes):
        n = cur.shape[0]
        if n < 3:
            break
        out = np.empty((2 * n, 2))
        # Rows are copied element by element: a row assignment (out[m] = cur[0]) makes numba
        # compile its shape-mismatch error message, seconds of a fresh start.
        out[0, 0] = cur[0, 0]
        out[0, 1] = cur[0, 1]
        m = 1
        changed = False
        for i in range(1, n - 1):
            ax = out[m - 1, 0]
            ay = out[m - 1, 1]
            bx = cur[i, 0]
            by = cur[i, 1]
            qx = cur[i + 1, 0]
            qy = cur[i + 1, 1]
            ok_ab = segment_free(free, cx, cy, ax, ay, bx, by)
            ok_bc = segment_free(free, cx, cy, bx, by, qx, qy)
            if not (ok_ab and ok_bc):
                out[m, 0] = bx
                out[m, 1] = by
                m += 1
                continue
            lo = 0.0
            hi = 1.0
            if segment_free(free, cx, cy, ax, ay, qx, qy):
                lo = 1.0
            else:
                for _b in range(20):
                    mid = 0.5 * (lo + hi)
                    px = bx + mid * (ax - bx)
                    py = by + mid * (ay - by)
                    rx = bx + mid * (qx - bx)
                    ry = by + mid * (qy - by)
                    if segment_free(free, cx, cy, px, py, rx, ry):
                        lo = mid
                    else:
                        hi = mid
            if lo >= 1.0:
                changed = True  # b is redundant
                continue
            if lo < 1e-6:
                out[m, 0] = bx
                out[m, 1] = by
                m += 1
                continue
            changed = True
            out[m, 0] = bx + lo * (ax - bx)
            out[m, 1] = by + lo * (ay - by)
            m += 1
            out[m, 0] = bx + lo * (qx - bx)
            out[m, 1] = by + lo * (qy - by)
            m += 1
        out[m, 0] = cur[n - 1, 0]
        out[m, 1] = cur[n - 1, 1]
        m += 1
        cur = shortcut(free, cx, cy, out[:m].copy(), hop)
        if not changed:
            break
    return cur


def resample(pts: np.ndarray, step_m: float) -> np.ndarray:
    """Cut every edge into equal pieces no longer than step_m (vertices are kept)."""
    pts = np.asarray(pts, dtype=np.float64)
    d_all = np.hypot(*np.diff(pts, axis=0).T) if len(pts) > 1 else np.empty(0)
    out = [pts[:1]]
    prev = 0  # edges before `prev` are in `out`; an edge <= step_m stays as it is
    for i in map(int, np.flatnonzero(d_all > step_m)):
        out.append(pts[prev + 1 : i + 1])
        a, b = pts[i], pts[i + 1]
        d = float(d_all[i])
        k = max(1, math.ceil(d / step_m - 1e-12))
        for _ in range(4):  # float rounding may leave a piece a hair above the bound
            t = (np.arange(1, k + 1) / k)[:, None]
            seg = np.vstack([a, a + t * (b - a)])
            seg[-1] = b
            if max_step(seg) <= step_m:
                break
            k += 1
        out.append(seg[1:])
        prev = i + 1
    out.append(pts[prev + 1 :])
    return np.vstack(out)


def path_length(pts: np.ndarray) -> float:
    pts = np.asarray(pts, dtype=np.float64)
    if len(pts) < 2:
        return 0.0
    return float(np.hypot(*np.diff(pts, axis=0).T).sum())


def max_step(pts: np.ndarray) -> float:
    pts = np.asarray(pts, dtype=np.float64)
    if len(pts) < 2:
        return 0.0
    return float(np.hypot(*np.diff(pts, axis=0).T).max())
