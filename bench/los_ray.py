"""The exact LoS ray test (building index + slab test) against the former 5 m raster, city-18.

Run from the repository root: `python -m bench.los_ray [--links 20000]`. Links from a random site
to a point at a distance in each band (and the truth grid's case: every site to uniform points);
per band the seconds of each test (after a warm-up that compiles both kernels), their ratio
(raster / exact: > 1 means the exact test is faster), the LoS fractions and where they disagree.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uavfl.common import city
from uavfl.common.scenario import city_buildings, load_scenario

BANDS = ((0, 50), (50, 100), (100, 200), (200, 500), (500, 1000), (1000, 3000))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--links", type=int, default=20_000, help="links per distance band")
    args = ap.parse_args()
    scn = load_scenario("city-18")
    b = city_buildings(scn)
    res = 5.0
    city.los_by_raster(city.height_raster(b[:1], 10.0, 10.0, res), res, *_warm())
    city.exact_los(city.building_index(b[:1]), *_warm()[:2], *_warm()[2:])
    t0 = time.perf_counter()
    raster = city.height_raster(b, scn.width_m, scn.length_m, res)
    t_raster = time.perf_counter() - t0
    t0 = time.perf_counter()
    index = city.building_index(b)
    t_index = time.perf_counter() - t0
    print(
        f"city-18: {len(b)} buildings; build: raster {res:g} m {t_raster * 1e3:.0f} ms, "
        f"index ({index.cell_m:.1f} m cells) {t_index * 1e3:.0f} ms"
    )
    head = (
        f"{'links':<14} {'n':>7} {'raster s':>9} {'exact s':>8} {'ratio':>6} "
        f"{'LoS exact':>9} {'LoS raster':>10} {'disagree':>8} {'raster LoS, exact NLoS':>22}"
    )
    print(head)
    rng = np.random.default_rng(4)
    cases = []
    for lo, hi in BANDS:
        site = rng.integers(0, len(scn.gbs), args.links)
        d, a = rng.uniform(lo, hi, args.links), rng.uniform(0, 2 * np.pi, args.links)
        pts = np.clip(scn.gbs_xy[site] + np.c_[d * np.cos(a), d * np.sin(a)], 0, scn.width_m)
        cases.append((f"{lo}-{hi} m", site, pts))
    n_grid = max(1, args.links // len(scn.gbs))
    grid_pts = rng.uniform(0, scn.width_m, (n_grid, 2))
    cases.append(("all sites", None, grid_pts))
    for label, site, pts in cases:
        t_old = t_new = 0.0
        if site is None:
            t0 = time.perf_counter()
            old = city.los_by_raster(raster, res, scn.gbs_xy, scn.gbs_height, pts, 100.0)
            t_old = time.perf_counter() - t0
            t0 = time.perf_counter()
            new = city.exact_los(index, scn.gbs_xy, scn.gbs_height, pts, 100.0)
            t_new = time.perf_counter() - t0
        else:
            old = np.empty(len(pts), dtype=bool)
            new = np.empty(len(pts), dtype=bool)
            for j in range(len(scn.gbs)):
                m = site == j
                sxy, sh = scn.gbs_xy[[j]], scn.gbs_height[[j]]
                t0 = time.perf_counter()
                old[m] = city.los_by_raster(raster, res, sxy, sh, pts[m], 100.0)[:, 0]
                t_old += time.perf_counter() - t0
                t0 = time.perf_counter()
                new[m] = city.exact_los(index, sxy, sh, pts[m], 100.0)[:, 0]
                t_new += time.perf_counter() - t0
        print(
            f"{label:<14} {old.size:>7} {t_old:>9.3f} {t_new:>8.3f} {t_old / t_new:>6.2f} "
            f"{new.mean():>9.3f} {old.mean():>10.3f} {np.mean(old != new):>8.4f} "
            f"{np.mean(old & ~new):>22.4f}"
        )


def _warm() -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    return np.zeros((1, 2)), np.zeros(1), np.ones((1, 2)), 100.0


if __name__ == "__main__":
    main()
