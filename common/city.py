"""A statistical city (ITU-R P.1410 buildings) and LoS by an exact ray test against it.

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
a UAV position inside such a footprint would be impossible. The generated city is clipped at
`max_height_m` (< UAV altitude) by design; a user's buildings file taller than it is refused, or
clipped with a warning when `clip_tall_buildings = true`, so every point of the area is flyable.

Buildings are boxes: footprint [x0, x1] x [y0, y1], from the ground to height_m. A link is LoS
when the straight segment from the GBS antenna (x, y, h_GBS) to the UAV (x, y, h) passes above
every building it crosses, decided exactly per building (slab test, exact_los) on candidates from
a uniform grid index; SNARM's `checkLoS` (and this module before) sampled a height raster along
the ray instead, which misses corners (los_by_raster, kept as the benchmark's baseline).
"""

from __future__ import annotations

import csv
import hashlib
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# the city's LoS test lives in common/city_los.py; its names are re-exported here
from uavfl.common.city_los import BuildingIndex as BuildingIndex
from uavfl.common.city_los import building_index as building_index
from uavfl.common.city_los import exact_los as exact_los
from uavfl.common.city_los import height_raster as height_raster
from uavfl.common.city_los import los_by_raster as los_by_raster
from uavfl.common.city_los import los_by_ray as los_by_ray
from uavfl.common.errors import ScenarioError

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


@dataclass(frozen=True)
class CitySpec:
    """The `[city]` table: P.1410 parameters and seed, or a buildings file (which then wins).

    Only what changes the world enters `Scenario.sha256`: the content hash of the clipped
    buildings, max_height_m and resolution_m (the generator's parameters are kept for provenance).
    resolution_m was the LoS raster's cell; the ray test is exact now and does not read it, but it
    stays in the hash so that existing scenarios keep theirs (the world-code version in
    uavfl.common.largescale tells the two ray tests apart). clip_tall_buildings: cut a buildings
    file's roofs above max_height_m instead of refusing the file (its effect is in the hash).
    """

    alpha: float = 0.3
    beta_per_km2: float = 300.0
    gamma_m: float = 50.0
    seed: int = 0
    max_height_m: float = 90.0
    resolution_m: float = 5.0
    buildings_file: str = ""
    clip_tall_buildings: bool = False
    buildings_path: str = field(default="", compare=False)
    buildings_sha256: str = ""

    def world_key(self) -> dict[str, object]:
        return {
            "buildings_sha256": self.buildings_sha256,
            "max_height_m": self.max_height_m,
            "resolution_m": self.resolution_m,
        }


_BY_SHA: dict[str, np.ndarray] = {}


def _check_tall(raw: np.ndarray, spec: CitySpec) -> None:
    """A user's buildings above max_height_m: refused, or (clip_tall_buildings) clipped aloud.

    The UAV flies at one altitude above max_height_m, so a taller building cannot stand in its
    world as it is; cutting it silently would change the user's city behind their back (the
    generated P.1410 city clips by design: its Rayleigh heights have no upper bound).
    """
    tall = raw[:, 4] > spec.max_height_m
    if not np.any(tall):
        return
    k = int(np.argmax(raw[:, 4]))
    x0, y0, x1, y1, h = (float(v) for v in raw[k])
    what = (
        f"city.buildings_file: {int(tall.sum())} of {raw.shape[0]} buildings in "
        f"{spec.buildings_file} are taller than city.max_height_m = {spec.max_height_m:g} m "
        f"(the tallest {h:g} m at x {x0:g}-{x1:g}, y {y0:g}-{y1:g} m)"
    )
    if not spec.clip_tall_buildings:
        raise ScenarioError(
            f"{what}: the UAV flies above max_height_m, so it would fly through them; lower them "
            "in the file, raise city.max_height_m (it must stay below uav.altitude_m), or set "
            "city.clip_tall_buildings = true to cut them to max_height_m"
        )
    warnings.warn(f"{what}: cut to {spec.max_height_m:g} m (clip_tall_buildings)", stacklevel=3)


def build_city(
    spec: CitySpec, width_m: float, length_m: float, site_xy: np.ndarray
) -> tuple[np.ndarray, str]:
    """The clipped building table of a city spec and its sha256 (kept in a per-process cache)."""
    if spec.buildings_sha256 and spec.buildings_sha256 in _BY_SHA:
        return _BY_SHA[spec.buildings_sha256], spec.buildings_sha256
    if spec.buildings_file:
        raw = read_buildings_csv(spec.buildings_path or spec.buildings_file, width_m, length_m)
        _check_tall(raw, spec)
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
