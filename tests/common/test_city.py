"""The P.1410 city: building statistics, LoS by ray, saved-and-loaded worlds, bad cities."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from uavfl.common import city, largescale
from uavfl.common.channel import mean_rx_power, sample_labels
from uavfl.common.scenario import ScenarioError, city_buildings, load_scenario
from uavfl.common.scenario_save import save_scenario


def test_generated_buildings_follow_p1410_parameters() -> None:
    b = city.generate_buildings(3000.0, 3000.0, 0.3, 300.0, 50.0, seed=4)
    area_km2 = 9.0
    built = np.sum((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])) / (area_km2 * 1e6)
    assert built == pytest.approx(0.3, abs=0.01)  # alpha (edge buildings cut at the border)
    # beta per km^2: lattice corners inside the inner 2 km x 2 km window
    inner = (b[:, 0] >= 500) & (b[:, 0] < 2500) & (b[:, 1] >= 500) & (b[:, 1] < 2500)
    assert inner.sum() / 4.0 == pytest.approx(300.0, rel=0.03)
    h = b[:, 4]
    # Rayleigh(gamma = 50 m): mean gamma sqrt(pi/2), std gamma sqrt((4 - pi)/2), P(H <= gamma)
    # = 1 - exp(-1/2); all within 4 standard errors.
    n = len(h)
    assert abs(h.mean() - 50 * math.sqrt(math.pi / 2)) < 4 * 50 * math.sqrt((4 - math.pi) / 2 / n)
    p = 1 - math.exp(-0.5)
    assert abs(np.mean(h <= 50) - p) < 4 * math.sqrt(p * (1 - p) / n)


def test_city_scenario_clips_below_the_uav_and_keeps_sites_clear() -> None:
    scn = load_scenario("city-18")
    b = city_buildings(scn)
    assert b[:, 4].max() <= 90.0 < scn.altitude_m
    assert 25_000 < len(b) < 31_000
    for x, y in scn.gbs_xy:
        assert not np.any((b[:, 0] <= x) & (x <= b[:, 2]) & (b[:, 1] <= y) & (y <= b[:, 3]))


def test_los_by_ray_is_blocked_by_a_building_in_between() -> None:
    one = np.array([[480.0, 0.0, 520.0, 1000.0, 80.0]])  # a wall at x = 480..520 m, 80 m tall
    site_xy, site_h = np.array([[100.0, 500.0]]), np.array([25.0])
    # UAV at 100 m beyond the wall: the ray is at ~50-55 m over the wall -> blocked
    # UAV before the wall -> LoS; UAV beyond a wall that is low (20 m) -> LoS
    got = city.los_by_ray(one, site_xy, site_h, np.array([[900.0, 500.0], [400, 500]]), 100)
    assert got[:, 0].tolist() == [False, True]
    low = np.array([[480.0, 0.0, 520.0, 1000.0, 20.0]])
    assert city.los_by_ray(low, site_xy, site_h, np.array([[900.0, 500.0]]), 100)[0, 0]
    # the ray passes 1 km away from a single tower: not blocked
    tower = np.array([[480.0, 0.0, 520.0, 40.0, 89.0]])
    assert city.los_by_ray(tower, site_xy, site_h, np.array([[900.0, 500.0]]), 100)[0, 0]


def test_saved_city_loads_as_the_same_world(tmp_path: Path) -> None:
    scn = load_scenario("city-18")
    path = save_scenario(scn, tmp_path / "mycity.toml")
    assert (tmp_path / "mycity-buildings.csv").is_file()
    again = load_scenario(path)
    assert again.sha256 == scn.sha256 and again.n_cells == 54
    assert np.array_equal(city_buildings(again), city_buildings(scn))
    pts = np.random.default_rng(3).uniform(0, 10_000, size=(300, 2))
    largescale._WORLDS.clear()
    a = sample_labels(again, pts, np.random.default_rng(9))
    b = sample_labels(scn, pts, np.random.default_rng(9))
    assert np.array_equal(a, b)
    assert np.array_equal(mean_rx_power(again, pts), mean_rx_power(scn, pts))


def test_user_buildings_file_changes_the_world(tmp_path: Path) -> None:
    text = """
name = "mini"
[area]
width_m = 1000.0
length_m = 1000.0
[channel]
model = "city"
[city]
buildings_file = "b.csv"
[[gbs]]
x_m = 100.0
y_m = 500.0
height_m = 25.0
"""
    (tmp_path / "s.toml").write_text(text)
    city.write_buildings_csv(tmp_path / "b.csv", np.array([[480.0, 0.0, 520.0, 1000.0, 80.0]]))
    scn = load_scenario(tmp_path / "s.toml")
    pts = np.array([[900.0, 500.0], [400.0, 500.0]])
    assert largescale.los_state(scn, pts)[:, 0].tolist() == [False, True]
    city.write_buildings_csv(tmp_path / "b.csv", np.array([[480.0, 0.0, 520.0, 1000.0, 20.0]]))
    other = load_scenario(tmp_path / "s.toml")
    assert other.sha256 != scn.sha256
    assert largescale.los_state(other, pts)[:, 0].tolist() == [True, True]


def test_user_buildings_taller_than_max_height_are_refused_or_clipped_aloud(
    tmp_path: Path,
) -> None:
    head = (
        'name = "mini"\n[area]\nwidth_m = 1000.0\nlength_m = 1000.0\n[channel]\n'
        'model = "city"\n[city]\nbuildings_file = "b.csv"\n'
    )
    gbs = "[[gbs]]\nx_m = 100.0\ny_m = 500.0\nheight_m = 25.0\n"
    rows = np.array(
        [[480.0, 0.0, 520.0, 100.0, 150.0], [600.0, 0.0, 620.0, 50.0, 95.0], [700, 0, 720, 9, 30]]
    )
    city.write_buildings_csv(tmp_path / "b.csv", rows)
    (tmp_path / "s.toml").write_text(head + gbs)
    with pytest.raises(ScenarioError, match=re.escape("2 of 3 buildings")) as err:
        load_scenario(tmp_path / "s.toml")
    assert "the tallest 150 m at x 480-520" in str(err.value)
    assert "clip_tall_buildings" in str(err.value) and "\n" not in str(err.value)
    (tmp_path / "s.toml").write_text(head + "clip_tall_buildings = true\n" + gbs)
    with pytest.warns(UserWarning, match=re.escape("2 of 3 buildings")):
        scn = load_scenario(tmp_path / "s.toml")
    assert city_buildings(scn)[:, 4].tolist() == [90.0, 90.0, 30.0]
    # saved and reloaded: the clipped buildings are the file now, no refusal, the same world
    again = load_scenario(save_scenario(scn, tmp_path / "saved.toml"))
    assert again.sha256 == scn.sha256


@pytest.mark.parametrize(
    ("extra", "rows", "message"),
    [
        ("max_height_m = 120.0\n", "", "city.max_height_m"),
        ("", "90.0,490.0,110.0,510.0,40.0\n", "gbs[0] at (100.0, 500.0) is inside a building"),
        ("", "1,2,3\n", "row 2: need 5 finite numbers"),
        ("", "5,1,3,4,10\n", "row 2: need x0 < x1"),
    ],
)
def test_bad_cities_name_the_problem(tmp_path: Path, extra: str, rows: str, message: str) -> None:
    (tmp_path / "b.csv").write_text("x0_m,y0_m,x1_m,y1_m,height_m\n" + rows)
    (tmp_path / "s.toml").write_text(
        'name = "bad"\n[area]\nwidth_m = 1000.0\nlength_m = 1000.0\n[channel]\nmodel = "city"\n'
        f'[city]\nbuildings_file = "b.csv"\n{extra}'
        "[[gbs]]\nx_m = 100.0\ny_m = 500.0\nheight_m = 25.0\n"
    )
    with pytest.raises(ScenarioError, match=re.escape(message)):
        load_scenario(tmp_path / "s.toml")
