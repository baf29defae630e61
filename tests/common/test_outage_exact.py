"""The exact Rayleigh outage from mean powers (common/outage_exact.py) against Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest

from uavfl.common.channel import mean_rx_power, outage_monte_carlo
from uavfl.common.outage_exact import outage_from_powers
from uavfl.common.scenario import load_scenario


@pytest.mark.parametrize("world", ["paper-18", "uma-av-18", "city-18"])
@pytest.mark.parametrize("gamma_th", [0.65, 1.0, 2.0])
def test_the_closed_form_matches_monte_carlo(world: str, gamma_th: float) -> None:
    scn = load_scenario(world)
    pts = np.random.default_rng(3).uniform(0.0, 10_000.0, size=(60, 2))
    exact = outage_from_powers(mean_rx_power(scn, pts), scn.noise_w, gamma_th)
    mc, se = outage_monte_carlo(
        scn, pts, draws=20_000, rng=np.random.default_rng(4), gamma_th=gamma_th
    )
    z = (exact - mc) / np.maximum(se, 1e-3)
    # 60 points, each within 4.5 s.e. of its Monte Carlo estimate, and no bias on average
    assert np.all(np.abs(z) < 4.5), np.abs(z).max()
    assert abs(float(np.mean(exact - mc))) < 0.004
    assert float(np.std(exact)) > 0.05 and np.all((exact >= 0) & (exact <= 1))


def test_the_pair_term_is_what_makes_it_exact_below_one() -> None:
    # Two equal cells, no noise: at T = 0.65 both can pass at once, and leaving the pair term
    # out would count those draws twice (coverage above the truth).
    s = np.array([[1.0, 1.0]])
    exact = outage_from_powers(s, 0.0, 0.65)
    rng = np.random.default_rng(0)
    r = rng.exponential(1.0, size=(400_000, 2))
    sinr = r / (r[:, ::-1])
    mc = float(np.mean(sinr.max(axis=1) < 0.65))
    assert abs(exact[0] - mc) < 0.004
    singles_only = 1.0 - 2.0 / (1.0 + 0.65)
    assert abs(singles_only - mc) > 0.1


def test_thresholds_below_one_half_are_refused() -> None:
    with pytest.raises(ValueError, match="gamma_th >= 1/2"):
        outage_from_powers(np.ones((1, 3)), 0.0, 0.4)
