"""The LoS test of a city: is the ray from a site's mast to the UAV above every building?

Exact against the buildings themselves (axis-aligned boxes): a grid index over the buildings and
an exact segment-against-box (slab) test for every building the ray's cells hold
(`los_by_ray`); the former raster test (`los_by_raster`: a height raster read at steps along
the ray, which disagreed with the exact test on ~1.8 % of links) is kept for the benchmark
(`python -m bench.los_ray`). Split from common/city.py, which makes the buildings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uavfl.common.jit import njit


def height_raster(
    buildings: np.ndarray, width_m: float, length_m: float, resolution_m: float
) -> np.ndarray:
    """Building height (m) on cells of resolution_m, shape (ny, nx): a cell takes the tallest
    building whose footprint contains the cell centre."""
    nx = max(1, int(math.ceil(width_m / resolution_m)))
    ny = max(1, int(math.ceil(length_m / resolution_m)))
    r = np.zeros((ny, nx), dtype=np.float32)
    for x0, y0, x1, y1, h in np.asarray(buildings, dtype=np.float64).reshape(-1, 5):
        i0 = max(0, int(math.ceil(x0 / resolution_m - 0.5)))
        i1 = min(nx, int(math.floor(x1 / resolution_m - 0.5)) + 1)
        j0 = max(0, int(math.ceil(y0 / resolution_m - 0.5)))
        j1 = min(ny, int(math.floor(y1 / resolution_m - 0.5)) + 1)
        if i1 > i0 and j1 > j0:
            np.maximum(r[j0:j1, i0:i1], np.float32(h), out=r[j0:j1, i0:i1])
    return r


@njit
def _raster_kernel(raster, res, hmax, sx, sy, sh, px, py, uav_h):  # type: ignore[no-untyped-def]
    ny, nx = raster.shape
    n = px.shape[0]
    m = sx.shape[0]
    out = np.ones((n, m), dtype=np.bool_)
    step = 0.5 * res
    for i in range(n):
        for j in range(m):
            dx = px[i] - sx[j]
            dy = py[i] - sy[j]
            dz = uav_h - sh[j]
            # only the part of the ray below the tallest building can be blocked
            tmax = 1.0 if dz <= 0.0 else min(1.0, (hmax - sh[j]) / dz)
            if tmax <= 0.0:
                continue
            length = math.sqrt(dx * dx + dy * dy)
            steps = int(math.ceil(length * tmax / step)) + 1
            for k in range(steps + 1):
                t = tmax * k / steps
                ix = int((sx[j] + t * dx) / res)
                iy = int((sy[j] + t * dy) / res)
                if ix < 0 or iy < 0 or ix >= nx or iy >= ny:
                    continue
                if raster[iy, ix] > sh[j] + t * dz:
                    out[i, j] = False
                    break
    return out


def los_by_raster(
    raster: np.ndarray,
    resolution_m: float,
    site_xy: np.ndarray,
    site_h: np.ndarray,
    xy: np.ndarray,
    uav_h: float,
) -> np.ndarray:
    """The former, approximate LoS test (kept as the benchmark's baseline, bench/los_ray.py).

    It reads a height raster (height_raster) at half-cell steps along the ray, so it misses
    corners and thin parts of buildings: on city-18 it disagrees with the exact test on ~1.8 % of
    links, mostly calling them LoS. Shape (n points, J sites).
    """
    pts = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
    s = np.ascontiguousarray(site_xy, dtype=np.float64).reshape(-1, 2)
    hmax = float(raster.max()) if raster.size else 0.0
    return np.asarray(
        _raster_kernel(
            raster,
            float(resolution_m),
            hmax,
            s[:, 0].copy(),
            s[:, 1].copy(),
            np.ascontiguousarray(site_h, dtype=np.float64),
            pts[:, 0].copy(),
            pts[:, 1].copy(),
            float(uav_h),
        )
    )


@dataclass(frozen=True)
class BuildingIndex:
    """A uniform grid over the buildings: cell (iy, ix) lists (CSR: start, items) every building
    whose footprint, grown by `eps` m, overlaps it, and `cell_max` holds their tallest roof."""

    boxes: np.ndarray  # (B, 5) x0, y0, x1, y1, height_m, only buildings that can block
    x0: float
    y0: float
    cell_m: float
    nx: int
    ny: int
    start: np.ndarray  # (nx * ny + 1,) int64
    items: np.ndarray  # building ids, int64
    cell_max: np.ndarray  # (ny * nx,) float64
    eps: float

    @property
    def hmax(self) -> float:
        return float(self.boxes[:, 4].max()) if self.boxes.shape[0] else 0.0


@njit
def _index_cells(boxes, x0, y0, cell, nx, ny, eps):  # type: ignore[no-untyped-def]
    b = boxes.shape[0]
    count = np.zeros(nx * ny + 1, dtype=np.int64)
    span = np.empty((b, 4), dtype=np.int64)
    for k in range(b):
        i0 = max(0, min(nx - 1, int(math.floor((boxes[k, 0] - eps - x0) / cell))))
        i1 = max(0, min(nx - 1, int(math.floor((boxes[k, 2] + eps - x0) / cell))))
        j0 = max(0, min(ny - 1, int(math.floor((boxes[k, 1] - eps - y0) / cell))))
        j1 = max(0, min(ny - 1, int(math.floor((boxes[k, 3] + eps - y0) / cell))))
        span[k, 0], span[k, 1], span[k, 2], span[k, 3] = i0, i1, j0, j1
        for jy in range(j0, j1 + 1):
            for ix in range(i0, i1 + 1):
                count[jy * nx + ix + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    items = np.empty(start[-1], dtype=np.int64)
    cell_max = np.zeros(nx * ny, dtype=np.float64)
    for k in range(b):
        for jy in range(span[k, 2], span[k, 3] + 1):
            for ix in range(span[k, 0], span[k, 1] + 1):
                c = jy * nx + ix
                items[fill[c]] = k
                fill[c] += 1
                cell_max[c] = max(cell_max[c], boxes[k, 4])
    return start, items, cell_max


def building_index(buildings: np.ndarray, cell_m: float | None = None) -> BuildingIndex:
    """Index the buildings (rows x0, y0, x1, y1, height_m) for exact_los.

    The cell defaults to the mean spacing of the buildings (sqrt(area / count), 57.7 m on a
    P.1410 city of 300 /km^2), clipped to 5-500 m: about one building per cell.
    """
    b = np.asarray(buildings, dtype=np.float64).reshape(-1, 5)
    b = np.ascontiguousarray(b[(b[:, 0] < b[:, 2]) & (b[:, 1] < b[:, 3]) & (b[:, 4] > 0.0)])
    if b.shape[0] == 0:
        z = np.zeros(1, dtype=np.int64)
        return BuildingIndex(b, 0.0, 0.0, 1.0, 1, 1, np.zeros(2, np.int64), z[:0], z * 0.0, 0.0)
    bx0, by0 = float(b[:, 0].min()), float(b[:, 1].min())
    w = max(float(b[:, 2].max()) - bx0, 1e-9)
    h = max(float(b[:, 3].max()) - by0, 1e-9)
    if cell_m is None:
        cell_m = float(np.clip(math.sqrt(w * h / b.shape[0]), 5.0, 500.0))
    nx = max(1, int(math.ceil(w / cell_m)))
    ny = max(1, int(math.ceil(h / cell_m)))
    # Buildings are registered in every cell within eps of their footprint, so a ray that rounding
    # puts in the neighbouring cell still meets them (eps is far above double rounding at 10 km).
    eps = 1e-6 * max(w, h, 1.0)
    start, items, cell_max = _index_cells(b, bx0, by0, float(cell_m), nx, ny, eps)
    return BuildingIndex(b, bx0, by0, float(cell_m), nx, ny, start, items, cell_max, eps)


@njit
def _box_blocks(boxes, k, sx, sy, sz, dx, dy, dz):  # type: ignore[no-untyped-def]
    # Slab test of the segment p(t) = s + t d, 0 <= t <= 1, against building k: it is blocked
    # when it passes through the open footprint below the roof. In the footprint t runs over one
    # interval (lo, hi); the height is linear in t, so its lowest value there is at lo or hi.
    lo = 0.0
    hi = 1.0
    if dx != 0.0:
        ta = (boxes[k, 0] - sx) / dx
        tb = (boxes[k, 2] - sx) / dx
        lo = max(lo, min(ta, tb))
        hi = min(hi, max(ta, tb))
    elif not (boxes[k, 0] < sx < boxes[k, 2]):
        return False
    if dy != 0.0:
        ta = (boxes[k, 1] - sy) / dy
        tb = (boxes[k, 3] - sy) / dy
        lo = max(lo, min(ta, tb))
        hi = min(hi, max(ta, tb))
    elif not (boxes[k, 1] < sy < boxes[k, 3]):
        return False
    if not lo < hi:
        return False
    return min(sz + lo * dz, sz + hi * dz) < boxes[k, 4]


@njit
def _exact_kernel(  # type: ignore[no-untyped-def]
    boxes, gx0, gy0, cell, nx, ny, start, items, cell_max, eps, hmax, sx, sy, sh, px, py, uav_h
):
    n = px.shape[0]
    m = sx.shape[0]
    out = np.ones((n, m), dtype=np.bool_)
    gx1 = gx0 + nx * cell
    gy1 = gy0 + ny * cell
    for i in range(n):
        for j in range(m):
            dx = px[i] - sx[j]
            dy = py[i] - sy[j]
            dz = uav_h - sh[j]
            # Above the tallest roof nothing blocks: march only the part of the ray below it
            # (a little beyond, so rounding never cuts a building off).
            t0 = 0.0
            t1 = 1.0 if dz <= 0.0 else min(1.0, (hmax - sh[j]) / dz + 1e-9)
            # ... and inside the grid (grown by eps)
            if dx != 0.0:
                ta = (gx0 - eps - sx[j]) / dx
                tb = (gx1 + eps - sx[j]) / dx
                t0 = max(t0, min(ta, tb))
                t1 = min(t1, max(ta, tb))
            elif not (gx0 - eps <= sx[j] <= gx1 + eps):
                continue
            if dy != 0.0:
                ta = (gy0 - eps - sy[j]) / dy
                tb = (gy1 + eps - sy[j]) / dy
                t0 = max(t0, min(ta, tb))
                t1 = min(t1, max(ta, tb))
            elif not (gy0 - eps <= sy[j] <= gy1 + eps):
                continue
            if t0 > t1:
                continue
            # Columns of cells along x, in the ray's direction; in each the ray spans a t interval
            # [ca, cb] (adjacent columns share their boundary's t exactly) and a y range, whose
            # cells (grown by eps) are checked: a superset of the cells the ray crosses.
            ia = min(nx - 1, max(0, int(math.floor((sx[j] + t0 * dx - gx0) / cell))))
            ib = min(nx - 1, max(0, int(math.floor((sx[j] + t1 * dx - gx0) / cell))))
            step = 1 if ib >= ia else -1
            blocked = False
            ix = ia
            while True:
                ca = t0
                cb = t1
                if dx != 0.0:
                    ta = (gx0 + ix * cell - sx[j]) / dx
                    tb = (gx0 + (ix + 1) * cell - sx[j]) / dx
                    ca = max(ca, min(ta, tb))
                    cb = min(cb, max(ta, tb))
                if ca <= cb:
                    ya = sy[j] + ca * dy
                    yb = sy[j] + cb * dy
                    ja = int(math.floor((min(ya, yb) - eps - gy0) / cell))
                    jb = int(math.floor((max(ya, yb) + eps - gy0) / cell))
                    ja = min(ny - 1, max(0, ja))
                    jb = min(ny - 1, max(0, jb))
                    # the lowest point of the ray in this column: nothing lower than it blocks
                    zlow = sh[j] + (ca if dz > 0.0 else cb) * dz
                    for jj in range(jb - ja + 1):
                        jy = ja + jj if dy >= 0.0 else jb - jj
                        c = jy * nx + ix
                        if cell_max[c] <= zlow:
                            continue
                        for q in range(start[c], start[c + 1]):
                            if _box_blocks(boxes, items[q], sx[j], sy[j], sh[j], dx, dy, dz):
                                blocked = True
                                break
                        if blocked:
                            break
                if blocked or ix == ib:
                    break
                ix += step
            if blocked:
                out[i, j] = False
    return out


def exact_los(
    index: BuildingIndex,
    site_xy: np.ndarray,
    site_h: np.ndarray,
    xy: np.ndarray,
    uav_h: float,
) -> np.ndarray:
    """True where the GBS-to-UAV segment clears every building, shape (n points, J sites).

    Exact against the boxes: a link is NLoS when the segment from (x, y, h_GBS) to (x, y, h_UAV)
    passes through the open footprint of a building below its roof (slab test per building). A
    ray that only touches a roof edge, a corner or runs along a wall is LoS. Candidates come from
    the grid index, so a link costs the cells it crosses below the tallest roof, not the city.
    """
    pts = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
    s = np.ascontiguousarray(site_xy, dtype=np.float64).reshape(-1, 2)
    if index.boxes.shape[0] == 0:
        return np.ones((pts.shape[0], s.shape[0]), dtype=bool)
    return np.asarray(
        _exact_kernel(
            index.boxes,
            index.x0,
            index.y0,
            index.cell_m,
            index.nx,
            index.ny,
            index.start,
            index.items,
            index.cell_max,
            index.eps,
            index.hmax,
            s[:, 0].copy(),
            s[:, 1].copy(),
            np.ascontiguousarray(site_h, dtype=np.float64),
            pts[:, 0].copy(),
            pts[:, 1].copy(),
            float(uav_h),
        )
    )


def los_by_ray(
    buildings: np.ndarray,
    site_xy: np.ndarray,
    site_h: np.ndarray,
    xy: np.ndarray,
    uav_h: float,
) -> np.ndarray:
    """exact_los on a building table (indexes it first; reuse a building_index for many calls)."""
    return exact_los(building_index(buildings), site_xy, site_h, xy, uav_h)
