"""RRT* in two modes over a free-cell raster: `paper` (Algorithm 2 literally) and `fast`.

`paper`: uniform samples, nearest vertex, steer to <= one step, accept the new point if its cell
is connected, cheapest parent within one step, rewire within one step; plus the goal connection
the paper leaves out (a vertex within one step of the goal joins it; rewiring improves it).
Only waypoints are constrained, so edges need no check.

`fast`: long edges that stay entirely inside free cells (cut into <= one-step waypoints later),
RRT* shrinking-radius rewiring with subtree cost propagation, goal bias, informed (ellipse)
sampling once a solution exists, and a final shortcut/corner-cutting pass.

Both are deterministic per seed: the iteration counts are fixed by the seed and the map, the
clock only cuts a run short (the result says how many iterations were done).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from uavfl.planner import buckets
from uavfl.planner.geometry import cut_corners, free_prefix, point_free, segment_free, shortcut
from uavfl.planner.jit import njit
from uavfl.planner.tree import Tree, add_vertex, reparent

MODES = ("fast", "paper")
_CHUNK = 256


@dataclass(frozen=True)
class RRTConfig:
    """Knobs of both modes; the defaults are what the service uses."""

    fast_max_iterations: int = 6000
    fast_patience: int = 1500  # stop after this many iterations without a 0.01% gain
    fast_eta_frac: float = 0.3  # longest edge, as a fraction of the area's larger side
    fast_goal_bias: float = 0.05
    paper_max_iterations: int = 400_000
    paper_goal_bias: float = 0.0  # Algorithm 2 samples uniformly
    refine_passes: int = 30


@dataclass(frozen=True)
class RRTResult:
    """A raw RRT* result: vertices of the best path (unrefined edges) or None."""

    path: np.ndarray | None
    iterations: int
    vertices: int
    cost: float
    timed_out: bool


@njit
def _seed(seed: int) -> None:
    np.random.seed(seed)


@njit
def _fast_iterate(
    free,
    cx,
    cy,
    width,
    length,
    gx,
    gy,
    eta,
    gamma,
    rmin,
    goal_bias,
    n_iter,
    px,
    py,
    parent,
    cost,
    first_child,
    next_sib,
    head,
    nxt,
    stack,
    near,
    meta,
    bsize,
    nbx,
    nby,
):  # type: ignore[no-untyped-def]
    cap = px.shape[0]
    sx = px[0]
    sy = py[0]
    cmin = math.hypot(gx - sx, gy - sy)
    ang = math.atan2(gy - sy, gx - sx)
    ca = math.cos(ang)
    sa = math.sin(ang)
    mx = 0.5 * (sx + gx)
    my = 0.5 * (sy + gy)
    cell = min(cx, cy)
    cc = np.empty(near.shape[0])
    for _ in range(n_iter):
        n = meta[0]
        if n >= cap - 2:
            break
        meta[2] += 1
        gi = meta[1]
        # --- sample: goal bias, then informed ellipse once a solution exists, else uniform
        qx = gx
        qy = gy
        if gi >= 0 or np.random.random() >= goal_bias:
            for _t in range(30):
                if gi >= 0:
                    cb = cost[gi]
                    a = 0.5 * cb
                    b = 0.5 * math.sqrt(max(cb * cb - cmin * cmin, 0.0))
                    r = math.sqrt(np.random.random())
                    th = 2.0 * math.pi * np.random.random()
                    ex = a * r * math.cos(th)
                    ey = b * r * math.sin(th)
                    qx = mx + ca * ex - sa * ey
                    qy = my + sa * ex + ca * ey
                    if qx < 0.0 or qx > width or qy < 0.0 or qy > length:
                        continue
                else:
                    qx = np.random.random() * width
                    qy = np.random.random() * length
                if point_free(free, cx, cy, qx, qy):
                    break
        # --- nearest + steer along a long edge, stopping before the first blocked cell
        nn = buckets.nearest(head, nxt, px, py, qx, qy, bsize, nbx, nby)
        dx = qx - px[nn]
        dy = qy - py[nn]
        d = math.hypot(dx, dy)
        if d < 1e-9:
            continue
        if d > eta:
            dx *= eta / d
            dy *= eta / d
            d = eta
        t = free_prefix(free, cx, cy, px[nn], py[nn], px[nn] + dx, py[nn] + dy)
        if t < 0.0:
            continue
        if t <= 1.0:
            t -= 0.25 * cell / d
            if t * d < cell:
                continue
            dx *= t
            dy *= t
        tx = px[nn] + dx
        ty = py[nn] + dy
        # --- choose the cheapest parent among the near vertices (lazy: cheapest first)
        rad = gamma * math.sqrt(math.log(n + 1.0) / (n + 1.0))
        rad = min(max(rad, rmin), eta)
        k = buckets.within(head, nxt, px, py, tx, ty, rad, bsize, nbx, nby, near)
        best_p = nn
        best_c = cost[nn] + math.hypot(tx - px[nn], ty - py[nn])
        for m in range(k):
            j = near[m]
            cc[m] = cost[j] + math.hypot(tx - px[j], ty - py[j])
        order = np.argsort(cc[:k])
        for m in range(k):
            j = near[order[m]]
            c = cc[order[m]]
            if c >= best_c - 1e-9:
                break
            if segment_free(free, cx, cy, px[j], py[j], tx, ty):
                best_p = j
                best_c = c
                break
        i = add_vertex(
            px,
            py,
            parent,
            cost,
            first_child,
            next_sib,
            head,
            nxt,
            meta,
            tx,
            ty,
            best_p,
            best_c,
            bsize,
            nbx,
            nby,
        )
        # --- goal connection (and improvement of the goal's parent through the new vertex)
        dg = math.hypot(gx - tx, gy - ty)
        if dg <= eta:
            if gi < 0:
                if segment_free(free, cx, cy, tx, ty, gx, gy):
                    add_vertex(
                        px,
                        py,
                        parent,
                        cost,
                        first_child,
                        next_sib,
                        head,
                        nxt,
                        meta,
                        gx,
                        gy,
                        i,
                        best_c + dg,
                        bsize,
                        nbx,
                        nby,
                    )
                    meta[1] = meta[0] - 1
            elif best_c + dg < cost[gi] - 1e-9 and segment_free(free, cx, cy, tx, ty, gx, gy):
                reparent(parent, cost, first_child, next_sib, stack, gi, i, best_c + dg)
        # --- rewire the near vertices through the new one
        for m in range(k):
            j = near[m]
            if j in (best_p, i):
                continue
            c = best_c + math.hypot(px[j] - tx, py[j] - ty)
            if c < cost[j] - 1e-9 and segment_free(free, cx, cy, tx, ty, px[j], py[j]):
                reparent(parent, cost, first_child, next_sib, stack, j, i, c)
    return meta[1]


@njit
def _paper_iterate(
    free,
    cx,
    cy,
    width,
    length,
    gx,
    gy,
    step,
    goal_bias,
    n_iter,
    px,
    py,
    parent,
    cost,
    first_child,
    next_sib,
    head,
    nxt,
    stack,
    near,
    meta,
    bsize,
    nbx,
    nby,
):  # type: ignore[no-untyped-def]
    cap = px.shape[0]
    for _ in range(n_iter):
        n = meta[0]
        if n >= cap - 2:
            break
        meta[2] += 1
        gi = meta[1]
        if goal_bias > 0.0 and np.random.random() < goal_bias:
            qx = gx
            qy = gy
        else:
            qx = np.random.random() * width
            qy = np.random.random() * length
        nn = buckets.nearest(head, nxt, px, py, qx, qy, bsize, nbx, nby)
        dx = qx - px[nn]
        dy = qy - py[nn]
        d = math.hypot(dx, dy)
        if d < 1e-9:
            continue
        if d > step:
            dx *= step / d
            dy *= step / d
        tx = px[nn] + dx
        ty = py[nn] + dy
        if not point_free(free, cx, cy, tx, ty):
            continue
        k = buckets.within(head, nxt, px, py, tx, ty, step, bsize, nbx, nby, near)
        best_p = nn
        best_c = cost[nn] + math.hypot(tx - px[nn], ty - py[nn])
        for m in range(k):
            j = near[m]
            c = cost[j] + math.hypot(tx - px[j], ty - py[j])
            if c < best_c:
                best_c = c
                best_p = j
        i = add_vertex(
            px,
            py,
            parent,
            cost,
            first_child,
            next_sib,
            head,
            nxt,
            meta,
            tx,
            ty,
            best_p,
            best_c,
            bsize,
            nbx,
            nby,
        )
        dg = math.hypot(gx - tx, gy - ty)
        if dg <= step:
            if gi < 0:
                add_vertex(
                    px,
                    py,
                    parent,
                    cost,
                    first_child,
                    next_sib,
                    head,
                    nxt,
                    meta,
                    gx,
                    gy,
                    i,
                    best_c + dg,
                    bsize,
                    nbx,
                    nby,
                )
                meta[1] = meta[0] - 1
            elif best_c + dg < cost[gi] - 1e-9:
                reparent(parent, cost, first_child, next_sib, stack, gi, i, best_c + dg)
        for m in range(k):
            j = near[m]
            if j in (best_p, i):
                continue
            c = best_c + math.hypot(px[j] - tx, py[j] - ty)
            if c < cost[j] - 1e-9:
                reparent(parent, cost, first_child, next_sib, stack, j, i, c)
    return meta[1]


def _tree_args(t: Tree) -> tuple:  # type: ignore[type-arg]
    return (
        t.px,
        t.py,
        t.parent,
        t.cost,
        t.first_child,
        t.next_sib,
        t.head,
        t.nxt,
        t.stack,
        t.near,
        t.meta,
        t.bsize,
        t.nbx,
        t.nby,
    )


def run_rrt(
    mode: str,
    free: np.ndarray,
    cell: tuple[float, float],
    area: tuple[float, float],
    start: tuple[float, float],
    goal: tuple[float, float],
    step_m: float,
    seed: int,
    deadline: float,
    cfg: RRTConfig = RRTConfig(),
) -> RRTResult:
    """Grow the tree until the iteration cap (or, for `fast`, convergence) or the deadline."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    cx, cy = float(cell[0]), float(cell[1])
    width, length = float(area[0]), float(area[1])
    hop = step_m * (1.0 - 1e-9)
    free = np.ascontiguousarray(free, dtype=np.bool_)
    if mode == "fast":
        max_it = cfg.fast_max_iterations
        cap = max_it + 8
        eta = cfg.fast_eta_frac * max(width, length)
        tree = Tree.empty(cap, width, length, bsize=max(width, length) / 50.0, near_cap=4096)
        free_area = float(free.mean()) * width * length
        gamma = 2.0 * math.sqrt(1.5) * math.sqrt(free_area / math.pi)
    else:
        max_it = cfg.paper_max_iterations
        cap = max_it + 8
        tree = Tree.empty(cap, width, length, bsize=4.0 * step_m, near_cap=1024)
    add_vertex(
        tree.px,
        tree.py,
        tree.parent,
        tree.cost,
        tree.first_child,
        tree.next_sib,
        tree.head,
        tree.nxt,
        tree.meta,
        float(start[0]),
        float(start[1]),
        -1,
        0.0,
        tree.bsize,
        tree.nbx,
        tree.nby,
    )
    _seed(int(seed) % (2**32))
    chunk = _CHUNK if mode == "fast" else 16 * _CHUNK
    best = math.inf
    last_gain_at = 0
    timed_out = False
    while int(tree.meta[2]) < max_it:
        if time.perf_counter() > deadline:
            timed_out = True
            break
        n_it = min(chunk, max_it - int(tree.meta[2]))
        if mode == "fast":
            gi = _fast_iterate(
                free,
                cx,
                cy,
                width,
                length,
                float(goal[0]),
                float(goal[1]),
                eta,
                gamma,
                2.0 * step_m,
                cfg.fast_goal_bias,
                n_it,
                *_tree_args(tree),
            )
        else:
            gi = _paper_iterate(
                free,
                cx,
                cy,
                width,
                length,
                float(goal[0]),
                float(goal[1]),
                hop,
                cfg.paper_goal_bias,
                n_it,
                *_tree_args(tree),
            )
        if int(tree.meta[0]) >= cap - 2:
            break
        if mode == "fast" and gi >= 0:
            c = float(tree.cost[gi])
            if c < best * (1.0 - 1e-4):
                best = c
                last_gain_at = int(tree.meta[2])
            elif int(tree.meta[2]) - last_gain_at >= cfg.fast_patience:
                break
    gi = int(tree.meta[1])
    path = tree.path_to(gi) if gi >= 0 else None
    return RRTResult(
        path=path,
        iterations=int(tree.meta[2]),
        vertices=int(tree.meta[0]),
        cost=float(tree.cost[gi]) if gi >= 0 else math.inf,
        timed_out=timed_out,
    )


def refine(
    free: np.ndarray, cell: tuple[float, float], path: np.ndarray, step_m: float, passes: int
) -> np.ndarray:
    """Shortcut and corner-cut a valid polyline (edges in free cells or hops <= one step)."""
    hop = step_m * (1.0 - 1e-9)
    free = np.ascontiguousarray(free, dtype=np.bool_)
    pts = shortcut(free, float(cell[0]), float(cell[1]), np.ascontiguousarray(path), hop)
    if passes > 0:
        pts = cut_corners(free, float(cell[0]), float(cell[1]), pts, passes, hop)
    return pts
