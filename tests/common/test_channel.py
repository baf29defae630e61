"""Channel model against hand-computed values and the closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavfl.common.channel import (
    SPEED_OF_LIGHT,
    los_probability,
    mean_rx_power,
    outage_closed_form,
    outage_monte_carlo,
    path_loss,
    sample_labels,
    sinr,
)
from uavfl.common.scenario import GBS, Scenario, load_scenario


def two_gbs(**kw: object) -> Scenario:
    return Scenario(name="two", gbs=(GBS(0.0, 0.0), GBS(1000.0, 0.0, 0.0, 0.1)), **kw)  # type: ignore[arg-type]


def test_path_loss_matches_free_space_by_hand() -> None:
    scn = two_gbs()
    pl = path_loss(scn, np.array([[300.0, 400.0]]))
    # 3-D distance to GBS 0: sqrt(300^2 + 400^2 + 100^2) m; to GBS 1: sqrt(700^2 + 400^2 + 100^2).
    k = (4 * math.pi * 2e9 / SPEED_OF_LIGHT) ** 2
    assert pl[0, 0] == pytest.approx(k * 260_000.0, rel=1e-12)
    assert pl[0, 1] == pytest.approx(k * 660_000.0, rel=1e-12)
    # Textbook FSPL: 20 log10(d) + 20 log10(f) - 147.55 dB = 92.62 dB at d = 509.9 m, 2 GHz.
    assert 10 * math.log10(pl[0, 0]) == pytest.approx(92.62, abs=0.01)


def test_mean_power_and_sinr_by_hand() -> None:
    scn = two_gbs()
    s = mean_rx_power(scn, np.array([[300.0, 400.0]]))[0]
    k = (4 * math.pi * 2e9 / SPEED_OF_LIGHT) ** 2
    assert s[0] == pytest.approx(0.2 / (k * 260_000.0))
    assert s[1] == pytest.approx(0.1 / (k * 660_000.0))
    rx = np.array([2e-10, 5e-11])
    got = sinr(rx, 1e-14)
    assert got[0] == pytest.approx(2e-10 / (5e-11 + 1e-14))
    assert got[1] == pytest.approx(5e-11 / (2e-10 + 1e-14))


def test_elevation_los_model() -> None:
    scn = two_gbs(los_model="elevation")
    # Directly above GBS 0: psi = 90 deg -> xi ~ 1; 10 km away: psi ~ 0.57 deg -> mostly NLoS.
    xi = los_probability(scn, np.array([[0.0, 0.0], [0.0, 10_000.0]]))
    assert xi[0, 0] == pytest.approx(1 / (1 + 5 * math.exp(-0.5 * 85)), rel=1e-9)
    psi = math.degrees(math.atan2(100, 10_000))
    assert xi[1, 0] == pytest.approx(1 / (1 + 5 * math.exp(-0.5 * (psi - 5))), rel=1e-9)
    pl_los = path_loss(two_gbs(), np.array([[0.0, 10_000.0]]))
    pl = path_loss(scn, np.array([[0.0, 10_000.0]]))
    assert pl[0, 0] == pytest.approx(pl_los[0, 0] * (xi[1, 0] + 20 * (1 - xi[1, 0])))


@pytest.mark.parametrize("gamma", [1.0, 2.0])
def test_monte_carlo_within_three_standard_errors_of_closed_form(gamma: float) -> None:
    scn = load_scenario()
    pts = np.random.default_rng(7).uniform(0, 10_000, size=(12, 2))
    exact = outage_closed_form(scn, pts, gamma)
    mc, se = outage_monte_carlo(
        scn, pts, draws=20_000, rng=np.random.default_rng(11), gamma_th=gamma
    )
    z = np.abs(mc - exact) / np.maximum(se, 1e-4)
    assert np.all(z < 3.0), z
    assert 0.2 < np.mean(z**2) < 3.0  # the errors are of the size the standard error says


def test_closed_form_refused_below_one() -> None:
    with pytest.raises(ValueError, match="gamma_th >= 1"):
        outage_closed_form(load_scenario(), np.zeros((1, 2)), 0.65)


def test_labels_follow_the_outage_probability() -> None:
    scn = load_scenario()
    pt = np.array([[4200.0, 3300.0]])
    p_out, _ = outage_monte_carlo(scn, pt, draws=50_000, rng=np.random.default_rng(1))
    labels = sample_labels(scn, np.repeat(pt, 20_000, axis=0), np.random.default_rng(2))
    assert set(np.unique(labels)) <= {0, 1}
    assert 1 - labels.mean() == pytest.approx(p_out[0], abs=4 * math.sqrt(0.25 / 20_000) + 0.005)


def test_default_layout_connected_fractions_match_the_paper_notes() -> None:
    from uavfl.common.truth import truth_grid

    g = truth_grid(load_scenario(), n=50, draws=1000)
    assert (g.outage <= 0.3).mean() == pytest.approx(0.26, abs=0.03)
    assert (g.outage <= 0.5).mean() == pytest.approx(0.53, abs=0.03)
    assert 0.0 <= g.outage.min() < 0.02 and 0.8 < g.outage.max() < 0.95


# sha256 (first 16 hex digits) of sample_labels / outage_monte_carlo on main 226c65c, before the
# fading became a scenario key: with Rayleigh the same random numbers must still be drawn.
RAYLEIGH_PINS = {
    "paper-18": ("bca2e7a680e31466", "de78a415a2c67b08"),
    "uma-av-18": ("c310b170bfc6a979", "a34e1727212283e5"),
}


@pytest.mark.parametrize("name", sorted(RAYLEIGH_PINS))
def test_rayleigh_draws_are_bit_for_bit_the_former_ones(name: str) -> None:
    import hashlib

    scn = load_scenario(name)
    assert scn.fading == "rayleigh"
    pts = np.random.default_rng(5).uniform(0, 10_000, size=(400, 2))
    labels = sample_labels(scn, pts, np.random.default_rng(77))
    mc, _ = outage_monte_carlo(scn, pts[:50], draws=300, rng=np.random.default_rng(3))
    got = (
        hashlib.sha256(labels.astype("<i8").tobytes()).hexdigest()[:16],
        hashlib.sha256(mc.astype("<f8").tobytes()).hexdigest()[:16],
    )
    assert got == RAYLEIGH_PINS[name]
