"""The embedded worlds: names, cells, hashes, determinism, Monte Carlo vs the closed form."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from uavfl.common import largescale, uma_av
from uavfl.common.channel import (
    mean_rx_power,
    outage_closed_form,
    outage_monte_carlo,
    sample_labels,
)
from uavfl.common.city import write_buildings_csv
from uavfl.common.scenario import ScenarioError, Shadowing, load_scenario
from uavfl.common.truth import truth_grid

PAPER_SHA = "f7323f1c8ddf39ae44739a33a2d8a4ad4d8e32a9fe22eda7ed6102b821df8603"


def test_paper_world_and_its_hash_are_unchanged() -> None:
    scn = load_scenario("paper-18")
    assert scn.sha256 == PAPER_SHA == load_scenario().sha256 == load_scenario("").sha256
    assert (
        scn.model == "paper"
        and scn.n_cells == 18
        and mean_rx_power(scn, np.zeros((1, 2))).shape == (1, 18)
    )


@pytest.mark.parametrize("name", ["uma-av-18", "city-18"])
def test_embedded_3gpp_worlds(name: str) -> None:
    scn = load_scenario(name)
    paper = load_scenario()
    assert scn.name == name and len(scn.gbs) == 18 and scn.sectors == 3 and scn.n_cells == 54
    assert np.array_equal(scn.gbs_xy, paper.gbs_xy)  # sites stay the GBS positions
    assert np.all(scn.gbs_height == 25.0) and scn.cell_xy.shape == (54, 2)
    assert scn.sha256 != paper.sha256
    g = truth_grid(scn, n=20, draws=300)
    assert 0.1 < np.mean(g.outage <= 0.3) < 0.9  # a world with both coverage and holes


def test_the_world_enters_the_hash() -> None:
    scn = load_scenario("uma-av-18")
    assert replace(scn, shadowing=Shadowing(seed=19)).sha256 != scn.sha256
    assert replace(scn, shadowing=Shadowing(enabled=False)).sha256 != scn.sha256
    assert replace(scn, model="paper").sha256 != scn.sha256
    city = load_scenario("city-18")
    assert city.city is not None
    other_city = replace(city.city, buildings_sha256="0" * 64)
    assert replace(city, city=other_city).sha256 != city.sha256


@pytest.mark.parametrize("name", ["uma-av-18", "city-18"])
@pytest.mark.parametrize("gamma", [1.0, 2.0])
def test_monte_carlo_matches_closed_form_on_the_new_worlds(name: str, gamma: float) -> None:
    scn = load_scenario(name)
    pts = np.random.default_rng(7).uniform(0, 10_000, size=(12, 2))
    exact = outage_closed_form(scn, pts, gamma)
    mc, se = outage_monte_carlo(
        scn, pts, draws=20_000, rng=np.random.default_rng(11), gamma_th=gamma
    )
    z = np.abs(mc - exact) / np.maximum(se, 1e-4)
    assert np.all(z < 4.0), z


def test_pure_los_city_is_free_of_buildings_and_matches_closed_form(tmp_path: Path) -> None:
    write_buildings_csv(tmp_path / "none.csv", np.zeros((0, 5)))
    text = (Path(__file__).parents[2] / "common" / "scenarios" / "city18.toml").read_text()
    text = text.replace("resolution_m = 5.0", 'resolution_m = 5.0\nbuildings_file = "none.csv"')
    text = text.replace("[shadowing]\nenabled = true", "[shadowing]\nenabled = false")
    (tmp_path / "open.toml").write_text(text)
    scn = load_scenario(tmp_path / "open.toml")
    pts = np.random.default_rng(2).uniform(0, 10_000, size=(10, 2))
    assert largescale.los_state(scn, pts).all()
    _, d3 = largescale.distances(scn, pts)
    assert np.allclose(largescale.pathloss_db(scn, pts), uma_av.pathloss_los_db(d3, 2.0))
    for t in (1.0, 2.0):
        exact = outage_closed_form(scn, pts, t)
        mc, se = outage_monte_carlo(
            scn, pts, draws=20_000, rng=np.random.default_rng(3), gamma_th=t
        )
        assert np.all(np.abs(mc - exact) < 4 * np.maximum(se, 1e-4))


def test_every_process_sees_the_same_world() -> None:
    pts = [[1500.0, 2500.0], [7000.0, 3100.0], [5050.0, 5000.0]]
    code = (
        "import json, numpy as np\n"
        "from uavfl.common.scenario import load_scenario\n"
        "from uavfl.common.channel import mean_rx_power\n"
        f"print(json.dumps({{n: mean_rx_power(load_scenario(n), np.array({pts})).tolist() "
        "for n in ('uma-av-18', 'city-18')}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    other = json.loads(out.stdout)
    for name, values in other.items():
        here = mean_rx_power(load_scenario(name), np.array(pts))
        assert np.allclose(here, np.array(values), rtol=1e-9, atol=0)


def test_labels_of_a_round_stay_fast() -> None:
    scn = load_scenario("city-18")
    pts = np.random.default_rng(0).uniform(0, 10_000, size=(500, 2))
    sample_labels(scn, pts, np.random.default_rng(0))
    t0 = time.perf_counter()
    labels = sample_labels(scn, pts, np.random.default_rng(1))
    assert time.perf_counter() - t0 < 0.5 and set(np.unique(labels)) <= {0, 1}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[channel]\nmodel = 'ray'\n", "channel.model: must be one of paper, uma-av, city"),
        ("[city]\nseed = 1\n", "[city] needs channel.model = 'city'"),
        ("[antenna]\nsectors = 4\n", "antenna.sectors"),
        ("[shadowing]\nseed = 1.5\n", "shadowing.seed: expected an integer"),
        ("[channel]\nmodel = 'uma-av'\n[uav]\naltitude_m = 20.0\n", "uav.altitude_m"),
    ],
)
def test_world_options_errors_name_the_key(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "s.toml"
    p.write_text('name = "x"\n' + text + "[[gbs]]\nx_m = 1.0\ny_m = 1.0\n")
    with pytest.raises(ScenarioError) as err:
        load_scenario(p)
    assert message in str(err.value)
