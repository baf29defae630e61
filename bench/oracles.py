"""Known answers for the planner tests and the bench; never imported by the service.

- `reference_path`: the reference optimum, Theta* (any-angle A*) on the free-cell raster.
  Vertices are cell centres (start and goal at their exact positions); an edge to any earlier
  vertex is taken whenever the straight segment stays inside free cells, so the path is not
  restricted to grid directions. Result edges are inside free cells; cut into one-step waypoints
  it satisfies both constraints on the raster.
- `disks_outage_fn`: a synthetic outage map with a known shape (a union of disks).
- `train_model`: an OutageNet fitted centrally to the paper scenario's truth grid (no Flower).
"""

from __future__ import annotations

import heapq
import math
from pathlib import Path

import numpy as np

from uavfl.common.jit import njit
from uavfl.planner.geometry import segment_free
from uavfl.planner.outage_map import OutageFn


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


def disks_outage_fn(
    disks: list[tuple[float, float, float]], inside: float = 0.1, outside: float = 0.9
) -> OutageFn:
    """A synthetic map with a known answer: `inside` in a union of disks, `outside` elsewhere
    (swapped, disk-shaped obstacles). A smooth ramp (about 1 m wide) keeps it a continuous
    function like a real model."""
    arr = np.asarray(disks, dtype=np.float64).reshape(-1, 3)

    def fn(xy: np.ndarray) -> np.ndarray:
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        d = np.hypot(pts[:, None, 0] - arr[None, :, 0], pts[:, None, 1] - arr[None, :, 1])
        signed = (d - arr[None, :, 2]).min(axis=1)  # < 0 inside the union
        w = np.clip(0.5 + signed, 0.0, 1.0)
        return inside + (outside - inside) * w

    return fn


def train_model(path: Path, round_: int = 1, steps: int = 150, seed: int = 0) -> None:
    """Fit an OutageNet to the paper scenario's 50 x 50 truth grid (soft labels, Adam) and save."""
    import torch

    from uavfl.common.model import ModelSpec, build_model, get_weights, predict_outage
    from uavfl.common.modelfile import ModelMeta, save_model
    from uavfl.common.scenario import load_scenario
    from uavfl.common.truth import truth_grid

    scn = load_scenario()
    truth = truth_grid(scn, n=50, draws=500)
    spec = ModelSpec(width_m=scn.width_m, length_m=scn.length_m)
    model = build_model(spec, init_seed=seed)
    x = torch.tensor(truth.points, dtype=torch.float32)
    y = torch.tensor(truth.outage.ravel(), dtype=torch.float32)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        for _ in range(steps):
            logp = torch.log_softmax(model(x), dim=-1)
            loss = -(y * logp[:, 0] + (1 - y) * logp[:, 1]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    mae = float(np.abs(predict_outage(model, truth.points) - truth.outage.ravel()).mean())
    meta = ModelMeta(
        round=round_,
        scenario_name=scn.name,
        scenario_sha256=scn.sha256,
        spec=spec,
        metrics={"mae": mae, "train_loss": float(loss.detach())},
    )
    save_model(path, get_weights(model), meta)
