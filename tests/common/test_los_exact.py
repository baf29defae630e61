"""The exact LoS ray test: against a brute-force segment-vs-box test, at grazing and corner cases,
and where the former 5 m raster got it wrong."""

from __future__ import annotations

import numpy as np
import pytest

from uavfl.common import city, largescale
from uavfl.common.scenario import city_buildings, load_scenario


def brute_force_los(
    boxes: np.ndarray, site_xy: np.ndarray, site_h: np.ndarray, xy: np.ndarray, uav_h: float
) -> np.ndarray:
    """Every link against every building: blocked iff the segment enters the open footprint
    below the roof (slab test, vectorised over the buildings)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    out = np.ones((len(xy), len(site_xy)), dtype=bool)
    for i, (px, py) in enumerate(np.asarray(xy, dtype=np.float64)):
        for j, ((sx, sy), sz) in enumerate(zip(site_xy, site_h, strict=True)):
            d = (px - sx, py - sy)
            lo, hi = np.zeros(len(b)), np.ones(len(b))
            inside = np.ones(len(b), dtype=bool)
            for axis, (s, dd) in enumerate(((sx, d[0]), (sy, d[1]))):
                a, c = b[:, axis], b[:, axis + 2]
                if dd == 0.0:
                    inside &= (a < s) & (s < c)
                    continue
                ta, tb = (a - s) / dd, (c - s) / dd
                lo = np.maximum(lo, np.minimum(ta, tb))
                hi = np.minimum(hi, np.maximum(ta, tb))
            dz = uav_h - sz
            low = np.minimum(sz + lo * dz, sz + hi * dz)
            out[i, j] = not np.any(inside & (lo < hi) & (low < b[:, 4]))
    return out


def test_exact_los_agrees_with_brute_force_on_city18_links() -> None:
    scn = load_scenario("city-18")
    b = city_buildings(scn)
    rng = np.random.default_rng(21)
    # links of every length, most of them short (where buildings decide)
    site = rng.integers(0, 18, 600)
    dist = np.concatenate([rng.uniform(0, 300, 450), rng.uniform(300, 4000, 150)])
    ang = rng.uniform(0, 2 * np.pi, 600)
    pts = np.clip(scn.gbs_xy[site] + np.c_[dist * np.cos(ang), dist * np.sin(ang)], 0, 10_000)
    index = city.building_index(b)
    got = np.empty(600, dtype=bool)
    want = np.empty(600, dtype=bool)
    for j in range(18):
        m = site == j
        args = (scn.gbs_xy[[j]], scn.gbs_height[[j]], pts[m], scn.altitude_m)
        got[m] = city.exact_los(index, *args)[:, 0]
        want[m] = brute_force_los(b, *args)[:, 0]
    assert np.array_equal(got, want)
    assert 0.2 < got.mean() < 0.8  # both states are exercised


@pytest.mark.parametrize("cell_m", [None, 7.0, 300.0])
def test_exact_los_agrees_with_brute_force_on_random_boxes(cell_m: float | None) -> None:
    rng = np.random.default_rng(5)
    n = 150
    x0, y0 = rng.uniform(0, 950, n), rng.uniform(0, 950, n)
    w = rng.choice([0.5, 5.0, 30.0, 400.0], n) * rng.uniform(0.5, 1.0, n)  # thin to huge
    boxes = np.c_[x0, y0, x0 + w, y0 + w * rng.uniform(0.2, 3, n), rng.uniform(1, 95, n)]
    # ground-level and raised sites, some inside a footprint (above its roof or below it)
    site_xy = rng.uniform(0, 1000, (6, 2))
    site_h = np.array([0.0, 10.0, 25.0, 40.0, 60.0, 90.0])
    pts = rng.uniform(-50, 1050, (80, 2))  # some outside the buildings' extent
    got = city.exact_los(city.building_index(boxes, cell_m), site_xy, site_h, pts, 100.0)
    want = brute_force_los(boxes, site_xy, site_h, pts, 100.0)
    assert np.array_equal(got, want)
    assert 0.05 < got.mean() < 0.95


def test_grazing_and_corner_cases() -> None:
    # site at (0, 0, 0), UAV at 100 m; the ray's height is z = x for rays along the x axis
    box = np.array([[40.0, -10.0, 60.0, 10.0, 40.0]])
    site, h0 = np.zeros((1, 2)), np.zeros(1)

    def los(boxes: np.ndarray, pts: list[list[float]]) -> list[bool]:
        got = city.los_by_ray(boxes, site, h0, np.array(pts, dtype=np.float64), 100.0)[:, 0]
        assert np.array_equal(got, brute_force_los(boxes, site, h0, np.array(pts), 100.0)[:, 0])
        return [bool(v) for v in got]

    # the ray meets the roof edge exactly at its height (z = 40 at x = 40): it clears it
    assert los(box, [[100.0, 0.0]]) == [True]
    # a hair taller, or entered a hair lower: blocked
    assert los(box + [0, 0, 0, 0, 1e-9], [[100.0, 0.0]]) == [False]
    assert los(box + [-1e-9, 0, 0, 0, 0], [[100.0, 0.0]]) == [False]
    # along a wall (the ray in the plane y = 0 of a wall, far below its roof): LoS
    wall = np.array([[40.0, 0.0, 60.0, 10.0, 90.0]])
    assert los(wall, [[100.0, 0.0], [100.0, 0.001], [100.0, -0.001]]) == [True, False, True]
    # through the corner point (40, 10) only, at z = 50 below a 90 m roof: LoS; a hair inside
    # that corner: blocked
    tall = box + [0, 0, 0, 0, 50.0]
    assert los(tall, [[80.0, 20.0], [80.0, 19.999], [80.0, 20.001]]) == [True, False, True]
    # rays with dx = 0 (north-south): through a building, along its wall, beside it
    assert los(np.array([[-5.0, 40.0, 5.0, 60.0, 45.0]]), [[0.0, 100.0]]) == [False]
    assert los(np.array([[0.0, 70.0, 10.0, 80.0, 85.0]]), [[0.0, 100.0], [1e-3, 100.0]]) == [
        True,
        False,
    ]
    assert los(np.array([[0.5, 40.0, 10.0, 60.0, 45.0]]), [[0.0, 100.0]]) == [True]
    # the UAV right above a building and a site inside one's footprint above its roof
    assert los(np.array([[90.0, -5.0, 110.0, 5.0, 80.0]]), [[100.0, 0.0]]) == [True]
    assert los(np.array([[-5.0, -5.0, 5.0, 5.0, 0.0]]), [[100.0, 0.0]]) == [True]  # no height
    # no buildings at all
    assert los(np.zeros((0, 5)), [[100.0, 0.0]]) == [True]


def test_a_corner_the_raster_missed_now_blocks() -> None:
    # the ray crosses 0.3 m of a tall building's corner: between two 2.5 m samples of the former
    # raster (which called it LoS), and exactly blocked now
    box = np.array([[49.0, 0.0, 60.0, 11.0, 89.0]])
    # y = 0.2244 x: at x = 49 the ray is 4.4 cm inside the corner (49, 11), it leaves at x = 49.02
    site, h0, pt = np.zeros((1, 2)), np.array([25.0]), np.array([[100.0, 22.44]])
    assert not city.los_by_ray(box, site, h0, pt, 100.0)[0, 0]
    raster = city.height_raster(box, 200.0, 200.0, 5.0)
    assert city.los_by_raster(raster, 5.0, site, h0, pt, 100.0)[0, 0]
    assert not brute_force_los(box, site, h0, pt, 100.0)[0, 0]


def test_city18_world_uses_the_exact_test() -> None:
    scn = load_scenario("city-18")
    pts = np.random.default_rng(8).uniform(0, 10_000, (300, 2))
    want = city.exact_los(
        city.building_index(city_buildings(scn)), scn.gbs_xy, scn.gbs_height, pts, 100.0
    )
    assert np.array_equal(largescale.los_state(scn, pts), want)
