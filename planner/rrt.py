"""RRT* in two modes over a free-cell raster: `paper` (Algorithm 2 literally) and `fast`.

`paper`: uniform samples, nearest vertex, steer to <= one step, accept the new point if its cell
is connected, cheapest parent within one step, rewire within one step; plus the goal connection
the paper leaves out (a vertex within one step of the goal joins it; rewiring improves it).
Only waypoints are constrained, so edges need no check.

`fast`: long edges that stay entirely inside free cells (cut into <= one-step waypoints later),
RRT* shrinking-radius rewiring with subtree cost propagation, goal bias, informed (ellipse)
sampling once a solution exists, and a final shortcut/corner-cutting pass.

Both run one skeleton (`_skeleton`: sample, nearest, steer, choose parent, add, connect the goal,
rewire); the mode picks the sampling, steering and parent policies and whether edges are checked.
Both are deterministic per seed: the iteration counts are fixed by the seed and the map, the
clock only cuts a run short (the result says how many iterations were done).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from uavfl.common.jit import njit
from uavfl.planner import buckets
from uavfl.planner.geometry import cut_corners, free_prefix, point_free, segment_free, shortcut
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
def _sample_uniform(width, length, gx, gy, goal_bias):  # type: ignore[no-untyped-def]
    """paper: the goal with probability goal_bias (no draw when it is 0), else uniform."""
    if goal_bias > 0.0 and np.random.random() < goal_bias:
        return gx, gy
    return np.random.random() * width, np.random.random() * length


@njit
def _sample_informed(free, cx, cy, width, length, gx, gy, goal_bias, best, ell):  # type: ignore[no-untyped-def]
    """fast: goal bias until a solution exists, then samples in the ellipse of paths shorter than
    `best` (ell = cmin, cos, sin, centre x, centre y); up to 30 tries for a free cell."""
    qx = gx
    qy = gy
    if best < math.inf or np.random.random() >= goal_bias:
        cmin, ca, sa, mx, my = ell
        for _t in range(30):
            if best < math.inf:
                a = 0.5 * best
                b = 0.5 * math.sqrt(max(best * best - cmin * cmin, 0.0))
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
    return qx, qy


@njit
def _steer_point(free, cx, cy, x, y, dx, dy, d, reach):  # type: ignore[no-untyped-def]
    """paper: at most one step towards the sample; the new point's cell must be connected."""
    if d > reach:
        dx *= reach / d
        dy *= reach / d
    tx = x + dx
    ty = y + dy
    return point_free(free, cx, cy, tx, ty), tx, ty


@njit
def _steer_edge(free, cx, cy, x, y, dx, dy, d, reach):  # type: ignore[no-untyped-def]
    """fast: a long edge towards the sample, stopping before the first blocked cell."""
    if d > reach:
        dx *= reach / d
        dy *= reach / d
        d = reach
    t = free_prefix(free, cx, cy, x, y, x + dx, y + dy)
    if t < 0.0:
        return False, x, y
    if t <= 1.0:
        t -= 0.25 * min(cx, cy) / d
        if t * d < min(cx, cy):
            return False, x, y
        dx *= t
        dy *= t
    return True, x + dx, y + dy


@njit
def _parent_cheapest(px, py, cost, near, k, tx, ty, nn):  # type: ignore[no-untyped-def]
    """paper: the cheapest near vertex (waypoints only are constrained: no edge check)."""
    best_p = nn
    best_c = cost[nn] + math.hypot(tx - px[nn], ty - py[nn])
    for m in range(k):
        j = near[m]
        c = cost[j] + math.hypot(tx - px[j], ty - py[j])
        if c < best_c:
            best_c = c
            best_p = j
    return best_p, best_c


@njit
def _parent_lazy(free, cx, cy, px, py, cost, near, cc, k, tx, ty, nn):  # type: ignore[no-untyped-def]
    """fast: the cheapest near vertex with a free edge, checking edges cheapest first.

    The next cheapest is picked by a linear scan, not a sort: the first or second candidate is
    usually free (so this is O(k), not O(k log k)), and numba's sort would cost a second of
    compilation at every fresh start."""
    best_p = nn
    best_c = cost[nn] + math.hypot(tx - px[nn], ty - py[nn])
    for m in range(k):
        j = near[m]
        cc[m] = cost[j] + math.hypot(tx - px[j], ty - py[j])
    for _ in range(k):
        sel = -1
        c = best_c - 1e-9
        for m in range(k):
            if cc[m] < c:
                c = cc[m]
                sel = m
        if sel < 0:
            break
        cc[sel] = math.inf  # checked
        j = near[sel]
        if segment_free(free, cx, cy, px[j], py[j], tx, ty):
            return j, c
    return best_p, best_c


def _skeleton(fast: bool):  # type: ignore[no-untyped-def]
    """The RRT* iteration kernel of one mode. `fast` is a closure constant, so numba compiles
    (and caches) each mode's kernel with only its own policies: no per-iteration mode test.
    `grow` is one ~100-line loop on purpose: numba compiles it as one kernel; split into calls,
    each iteration would pay them."""

    def grow(
        free,
        cx,
        cy,
        width,
        length,
        gx,
        gy,
        reach,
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
        """n_iter iterations (sample, nearest, steer, parent, add, goal, rewire); the goal or -1."""
        cap = px.shape[0]
        ang = math.atan2(gy - py[0], gx - px[0])
        ell = (
            math.hypot(gx - px[0], gy - py[0]),
            math.cos(ang),
            math.sin(ang),
            0.5 * (px[0] + gx),
            0.5 * (py[0] + gy),
        )
        cc = np.empty(near.shape[0])
        for _ in range(n_iter):
            n = meta[0]
            if n >= cap - 2:
                break
            meta[2] += 1
            gi = meta[1]
            if fast:
                best = cost[gi] if gi >= 0 else math.inf
                qx, qy = _sample_informed(free, cx, cy, width, length, gx, gy, goal_bias, best, ell)
            else:
                qx, qy = _sample_uniform(width, length, gx, gy, goal_bias)
            nn = buckets.nearest(head, nxt, px, py, qx, qy, bsize, nbx, nby)
            dx = qx - px[nn]
            dy = qy - py[nn]
            d = math.hypot(dx, dy)
            if d < 1e-9:
                continue
            if fast:
                ok, tx, ty = _steer_edge(free, cx, cy, px[nn], py[nn], dx, dy, d, reach)
                rad = min(max(gamma * math.sqrt(math.log(n + 1.0) / (n + 1.0)), rmin), reach)
            else:
                ok, tx, ty = _steer_point(free, cx, cy, px[nn], py[nn], dx, dy, d, reach)
                rad = reach
            if not ok:
                continue
            k = buckets.within(head, nxt, px, py, tx, ty, rad, bsize, nbx, nby, near)
            if fast:
                best_p, best_c = _parent_lazy(free, cx, cy, px, py, cost, near, cc, k, tx, ty, nn)
            else:
                best_p, best_c = _parent_cheapest(px, py, cost, near, k, tx, ty, nn)
            i = add_vertex(
                px, py, parent, cost, first_child, next_sib, head, nxt, meta,
                tx, ty, best_p, best_c, bsize, nbx, nby,
            )  # fmt: skip
            # --- goal connection (and improvement of the goal's parent through the new vertex)
            dg = math.hypot(gx - tx, gy - ty)
            if dg <= reach:
                if gi < 0:
                    if not fast or segment_free(free, cx, cy, tx, ty, gx, gy):
                        add_vertex(
                            px, py, parent, cost, first_child, next_sib, head, nxt, meta,
                            gx, gy, i, best_c + dg, bsize, nbx, nby,
                        )  # fmt: skip
                        meta[1] = meta[0] - 1
                elif best_c + dg < cost[gi] - 1e-9 and (
                    not fast or segment_free(free, cx, cy, tx, ty, gx, gy)
                ):
                    reparent(parent, cost, first_child, next_sib, stack, gi, i, best_c + dg)
            # --- rewire the near vertices through the new one
            for m in range(k):
                j = near[m]
                if j in (best_p, i):
                    continue
                c = best_c + math.hypot(px[j] - tx, py[j] - ty)
                if c < cost[j] - 1e-9 and (
                    not fast or segment_free(free, cx, cy, tx, ty, px[j], py[j])
                ):
                    reparent(parent, cost, first_child, next_sib, stack, j, i, c)
        return meta[1]

    grow.__qualname__ = grow.__name__ = "grow_fast" if fast else "grow_paper"
    return njit(grow)


_GROW = {"fast": _skeleton(True), "paper": _skeleton(False)}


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
    fast = mode == "fast"
    cx, cy = float(cell[0]), float(cell[1])
    width, length = float(area[0]), float(area[1])
    free = np.ascontiguousarray(free, dtype=np.bool_)
    if fast:
        max_it, chunk, patience = cfg.fast_max_iterations, _CHUNK, cfg.fast_patience
        reach = cfg.fast_eta_frac * max(width, length)  # the longest edge
        tree = Tree.empty(max_it + 8, width, length, bsize=max(width, length) / 50.0, near_cap=4096)
        free_area = float(free.mean()) * width * length
        gamma = 2.0 * math.sqrt(1.5) * math.sqrt(free_area / math.pi)
        rmin, goal_bias = 2.0 * step_m, cfg.fast_goal_bias
    else:
        max_it, chunk, patience = cfg.paper_max_iterations, 16 * _CHUNK, None
        reach = step_m * (1.0 - 1e-9)  # one step, and the fixed near radius
        tree = Tree.empty(max_it + 8, width, length, bsize=4.0 * step_m, near_cap=1024)
        gamma, rmin, goal_bias = 0.0, reach, cfg.paper_goal_bias
    tree.add_root(float(start[0]), float(start[1]))
    grow = _GROW[mode]
    _seed(int(seed) % (2**32))
    best = math.inf
    last_gain_at = 0
    timed_out = False
    while int(tree.meta[2]) < max_it:
        if time.perf_counter() > deadline:
            timed_out = True
            break
        n_it = min(chunk, max_it - int(tree.meta[2]))
        gi = grow(
            free,
            cx,
            cy,
            width,
            length,
            float(goal[0]),
            float(goal[1]),
            reach,
            gamma,
            rmin,
            goal_bias,
            n_it,
            *tree.kernel_args(),
        )
        if int(tree.meta[0]) >= tree.px.shape[0] - 2:
            break
        if patience is not None and gi >= 0:
            c = float(tree.cost[gi])
            if c < best * (1.0 - 1e-4):
                best = c
                last_gain_at = int(tree.meta[2])
            elif int(tree.meta[2]) - last_gain_at >= patience:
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
