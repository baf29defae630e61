"""Scenario files: the embedded default and clear errors for bad files."""

from __future__ import annotations

from pathlib import Path

import pytest

from uavfl.common.scenario import ScenarioError, load_scenario

GOOD = """
name = "tiny"
[area]
width_m = 2000.0
length_m = 1000.0
[[gbs]]
x_m = 500.0
y_m = 500.0
power_w = 0.5
"""


def test_default_is_the_paper_layout() -> None:
    scn = load_scenario()
    assert scn.name == "paper-18" and len(scn.gbs) == 18
    assert (scn.gbs[0].x_m, scn.gbs[0].y_m) == (5000.0, 5000.0)
    assert scn.step_m == 25.0 and scn.gamma_th == 0.65 and scn.noise_w == 1e-14
    assert len(scn.sha256) == 64 and scn.sha256 == load_scenario().sha256


def test_load_file(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(GOOD)
    scn = load_scenario(p)
    assert scn.width_m == 2000.0 and scn.gbs[0].power_w == 0.5
    assert scn.sha256 != load_scenario().sha256


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (GOOD.replace('name = "tiny"', ""), "'name'"),
        (GOOD + "\n[uav]\nspeed = 3\n", "unknown key(s) ['speed'] in [uav]"),
        (GOOD.replace("width_m = 2000.0", 'width_m = "wide"'), "area.width_m: expected a number"),
        (GOOD.replace("width_m = 2000.0", "width_m = -1.0"), "area.width_m: must be > 0"),
        (GOOD.replace("x_m = 500.0", "x_m = 5000.0"), "gbs[0]: position"),
        (GOOD.replace("power_w = 0.5", "power_w = 0.0"), "gbs[0].power_w"),
        (GOOD.replace("y_m = 500.0", ""), "gbs[0]: missing key 'y_m'"),
        ('name = "x"\n', "at least one [[gbs]]"),
        (GOOD + "\n[channel]\nlos_model = 'magic'\n", "channel.los_model"),
        (GOOD + "\n[channel]\ngamma_th = nan\n", "channel.gamma_th: must be finite"),
        ("name = [", "not valid TOML"),
    ],
)
def test_errors_name_the_key(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(p)
    assert message in str(err.value) and str(p) in str(err.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "nope.toml")
