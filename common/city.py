"""A statistical city (ITU-R P.1410 buildings), its height raster and LoS by ray tracing.

ITU-R P.1410-5 Sec. 2.1.1 describes built-up areas by three parameters: alpha = ratio of land
area covered by buildings to total land area, beta = mean number of buildings per km^2, gamma =
scale of the Rayleigh distribution of building heights, P(H <= h) = 1 - exp(-h^2 / (2 gamma^2)).
Its reference geometry is a regular lattice of square buildings of side W = 1000 sqrt(alpha/beta)
m repeating every 1000 / sqrt(beta) m (so a fraction alpha of the land is built and there are beta
buildings per km^2); that is the lattice generated here, shifted by a seeded random offset. The
defaults are SNARM's (Zeng, Xu, Jin, Zhang, "Simultaneous navigation and radio mapping for
cellular-connected UAV with deep reinforcement learning", IEEE TWC 2021, and its public code):
alpha = 0.3, beta = 300 /km^2, gamma = 50 m, heights clipped at 90 m (MAXHeight = 90 there) for a
UAV at 100 m: with gamma = 50 m about 20% of the buildings would otherwise be taller than 90 m and
a UAV position inside such a footprint would be impossible. Clipping at `max_height_m` (< UAV
altitude) is applied to generated and user-supplied buildings alike, so every point of the area
is flyable and has a defined outage.

A link is LoS when the straight segment from the GBS antenna (x, y, h_GBS) to the UAV (x, y, h)
passes above every building it crosses (sampled at half the raster resolution), as SNARM's
`checkLoS` does on its height map.
"""

from __future__ import annotations

import csv
import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uavfl.common.errors import ScenarioError
from uavfl.common.jit import njit

CSV_HEADER = ("x0_m", "y0_m", "x1_m", "y1_m", "height_m")


def generate_buildings(
    width_m: float,
    length_m: float,
    alpha: float,
    beta_per_km2: float,
    gamma_m: float,
    seed: int,
    keep_clear_xy: np.ndarray | None = None,
) -> np.ndarray:
    """P.1410 lattice of square buildings, rows (x0, y0, x1, y1, height_m), unclipped heights.

    Buildings whose footprint contains a point of keep_clear_xy (the GBS sites) are left out: the
    masts stand in the street/plaza, not inside a building.
    """
    if not (0 < alpha < 1 and beta_per_km2 > 0 and gamma_m > 0):
        raise ScenarioError("city: need 0 < alpha < 1, beta > 0 and gamma_m > 0")
    period = 1000.0 / math.sqrt(beta_per_km2)
    side = 1000.0 * math.sqrt(alpha / beta_per_km2)
    rng = np.random.default_rng(int(seed))
    ox, oy = rng.uniform(0.0, period, size=2)
    xs = np.arange(ox - period, width_m, period)
    ys = np.arange(oy - period, length_m, period)
    gx, gy = np.meshgrid(xs, ys)
    x0, y0 = gx.ravel(), gy.ravel()
    x1, y1 = x0 + side, y0 + side
    inside = (x1 > 0) & (y1 > 0) & (x0 < width_m) & (y0 < length_m)
    x0 = np.clip(x0[inside], 0.0, width_m)
    y0 = np.clip(y0[inside], 0.0, length_m)
    x1 = np.clip(x1[inside], 0.0, width_m)
    y1 = np.clip(y1[inside], 0.0, length_m)
    heights = rng.rayleigh(gamma_m, size=x0.shape[0])
    keep = np.ones(x0.shape[0], dtype=bool)
    if keep_clear_xy is not None:
        for sx, sy in np.asarray(keep_clear_xy, dtype=np.float64).reshape(-1, 2):
            keep &= ~((x0 <= sx) & (sx <= x1) & (y0 <= sy) & (sy <= y1))
    return np.column_stack([x0, y0, x1, y1, heights])[keep]


def clip_heights(buildings: np.ndarray, max_height_m: float) -> np.ndarray:
    out = np.array(buildings, dtype=np.float64, copy=True).reshape(-1, 5)
    out[:, 4] = np.minimum(out[:, 4], max_height_m)
    return out


def buildings_sha256(buildings: np.ndarray) -> str:
    """Content hash of the (clipped) building table: ties caches to the city."""
    arr = np.ascontiguousarray(buildings, dtype="<f8").reshape(-1, 5)
    return hashlib.sha256(arr.tobytes()).hexdigest()


def write_buildings_csv(path: str | Path, buildings: np.ndarray) -> None:
    """CSV x0_m,y0_m,x1_m,y1_m,height_m; repr() of each float, so reading back is exact."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_HEADER)
        for row in np.asarray(buildings, dtype=np.float64).reshape(-1, 5):
            w.writerow([repr(float(v)) for v in row])


def read_buildings_csv(path: str | Path, width_m: float, length_m: float) -> np.ndarray:
    """Rectangles x0,y0,x1,y1,height_m (metres, header row required); errors name the row."""
    p = Path(path)
    if not p.is_file():
        raise ScenarioError(f"city.buildings_file: {p} does not exist")
    rows = []
    with open(p, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header) != CSV_HEADER:
            raise ScenarioError(f"{p}: first row must be the header {','.join(CSV_HEADER)}")
        for i, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            try:
                vals = [float(c) for c in row]
            except ValueError as err:
                raise ScenarioError(f"{p}: row {i}: not a number: {err}") from err
            if len(vals) != 5 or not all(math.isfinite(v) for v in vals):
                raise ScenarioError(f"{p}: row {i}: need 5 finite numbers, got {row}")
            x0, y0, x1, y1, h = vals
            if not (x0 < x1 and y0 < y1 and h >= 0):
                raise ScenarioError(f"{p}: row {i}: need x0 < x1, y0 < y1, height_m >= 0")
            rows.append((max(x0, 0.0), max(y0, 0.0), min(x1, width_m), min(y1, length_m), h))
    return np.asarray(rows, dtype=np.float64).reshape(-1, 5)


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
def _los_kernel(raster, res, hmax, sx, sy, sh, px, py, uav_h):  # type: ignore[no-untyped-def]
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


def los_by_ray(
    raster: np.ndarray,
    resolution_m: float,
    site_xy: np.ndarray,
    site_h: np.ndarray,
    xy: np.ndarray,
    uav_h: float,
) -> np.ndarray:
    """True where the GBS-to-UAV segment clears every building, shape (n points, J sites)."""
    pts = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
    s = np.ascontiguousarray(site_xy, dtype=np.float64).reshape(-1, 2)
    hmax = float(raster.max()) if raster.size else 0.0
    return np.asarray(
        _los_kernel(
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
class CitySpec:
    """The `[city]` table: P.1410 parameters and seed, or a buildings file (which then wins).

    Only what changes the world enters `Scenario.sha256`: the content hash of the clipped
    buildings, max_height_m and resolution_m (the generator's parameters are kept for provenance).
    """

    alpha: float = 0.3
    beta_per_km2: float = 300.0
    gamma_m: float = 50.0
    seed: int = 0
    max_height_m: float = 90.0
    resolution_m: float = 5.0
    buildings_file: str = ""
    buildings_path: str = field(default="", compare=False)
    buildings_sha256: str = ""

    def world_key(self) -> dict[str, object]:
        return {
            "buildings_sha256": self.buildings_sha256,
            "max_height_m": self.max_height_m,
            "resolution_m": self.resolution_m,
        }


_BY_SHA: dict[str, np.ndarray] = {}


def build_city(
    spec: CitySpec, width_m: float, length_m: float, site_xy: np.ndarray
) -> tuple[np.ndarray, str]:
    """The clipped building table of a city spec and its sha256 (kept in a per-process cache)."""
    if spec.buildings_sha256 and spec.buildings_sha256 in _BY_SHA:
        return _BY_SHA[spec.buildings_sha256], spec.buildings_sha256
    if spec.buildings_file:
        raw = read_buildings_csv(spec.buildings_path or spec.buildings_file, width_m, length_m)
    else:
        raw = generate_buildings(
            width_m, length_m, spec.alpha, spec.beta_per_km2, spec.gamma_m, spec.seed, site_xy
        )
    arr = clip_heights(raw, spec.max_height_m)
    arr.setflags(write=False)
    sha = buildings_sha256(arr)
    if spec.buildings_sha256 and sha != spec.buildings_sha256:
        raise ScenarioError(
            f"city.buildings_file: {spec.buildings_file} changed since the scenario was loaded"
        )
    _BY_SHA[sha] = arr
    return arr, sha
