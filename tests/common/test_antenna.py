"""Sector antennas: the TR 38.901 element, the tilted ULA's main lobe and side lobes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavfl.common.antenna import (
    Antenna,
    array_factor_db,
    cell_gains,
    element_gain_db,
    sector_gain_db,
)


def test_element_pattern_table_7_3_1() -> None:
    assert float(element_gain_db(90.0, 0.0)) == pytest.approx(8.0)
    # 12 (65/65)^2 = 12 dB down at the horizontal 65-deg point, floors at 30 dB (-22 dBi)
    assert float(element_gain_db(90.0, 65.0)) == pytest.approx(8.0 - 12.0)
    assert float(element_gain_db(90.0, 180.0)) == pytest.approx(8.0 - 30.0)
    assert float(element_gain_db(90.0 + 32.5, 0.0)) == pytest.approx(8.0 - 3.0)
    assert float(element_gain_db(0.0, 120.0)) == pytest.approx(8.0 - 30.0)  # min(., 30) overall


def test_gain_is_max_on_boresight_and_tilt_and_has_side_lobes() -> None:
    ant = Antenna(sectors=3, downtilt_deg=10.0)
    theta = np.linspace(0.0, 180.0, 18001)
    cut = sector_gain_db(ant, theta, np.zeros_like(theta))
    assert theta[np.argmax(cut)] == pytest.approx(100.0, abs=0.5)
    # element 8 dBi - 12 (10/65)^2 at the tilt, plus the array gain 10 log10 8: 16.76 dBi
    on_tilt = 8.0 - 12 * (10 / 65) ** 2 + 10 * math.log10(8)
    assert float(sector_gain_db(ant, 100.0, 0.0)) == pytest.approx(on_tilt, abs=1e-9)
    assert cut.max() == pytest.approx(on_tilt, abs=0.05)
    assert sector_gain_db(ant, 100.0, 30.0) < sector_gain_db(ant, 100.0, 0.0)
    af = array_factor_db(theta, 8, 0.5, 10.0)
    peaks = np.flatnonzero((af[1:-1] > af[:-2]) & (af[1:-1] > af[2:])) + 1
    assert len(peaks) >= 4  # main lobe plus side lobes above and below it
    side = np.sort(af[peaks])[::-1]
    # uniform 8-element ULA: the strongest side lobe is ~12.8 dB below the main lobe
    assert side[0] - side[1] == pytest.approx(12.8, abs=0.3)


def test_each_sector_serves_its_own_direction() -> None:
    ant = Antenna(sectors=3)
    site = np.array([[0.0, 0.0]])
    pts = 1000.0 * np.array(
        [[math.cos(math.radians(a)), math.sin(math.radians(a))] for a in (30, 150, 270)]
    )
    g = cell_gains(ant, site, np.array([25.0]), pts, 100.0)
    assert g.shape == (3, 3) and np.argmax(g, axis=1).tolist() == [0, 1, 2]
    assert np.all(cell_gains(Antenna(), site, np.array([0.0]), pts, 100.0) == 1.0)
