"""TR 36.777 UMa-AV formulas against hand-computed numbers; frozen, correlated shadowing maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavfl.common import largescale, shadowing, uma_av
from uavfl.common.scenario import load_scenario


def plos_by_hand(h: float, d: float) -> float:
    # TR 36.777 Table B-1, UMa-AV, 22.5 m < h <= 100 m; P_LOS = 1 above 100 m.
    if h > 100:
        return 1.0
    d1 = max(460 * math.log10(h) - 700, 18)
    p1 = 4300 * math.log10(h) - 3800
    return 1.0 if d <= d1 else d1 / d + math.exp(-d / p1) * (1 - d1 / d)


# (h, d2D, P_LOS) worked out by hand from Table B-1: h = 50 m -> d1 = 81.5262 m, p1 = 3505.571 m;
# h = 100 m -> d1 = 220 m, p1 = 4800 m; h = 200 m -> 1.
PLOS_CASES = [
    (50.0, 50.0, 1.0),
    (50.0, 200.0, 0.96715),
    (50.0, 500.0, 0.888749),
    (50.0, 1000.0, 0.772052),
    (50.0, 3000.0, 0.440578),
    (100.0, 200.0, 1.0),
    (100.0, 500.0, 0.944602),
    (100.0, 1000.0, 0.85331),
    (100.0, 3000.0, 0.569342),
    (200.0, 3000.0, 1.0),
]


@pytest.mark.parametrize(("h", "d", "expected"), PLOS_CASES)
def test_los_probability_matches_the_tr_by_hand(h: float, d: float, expected: float) -> None:
    assert plos_by_hand(h, d) == pytest.approx(expected, abs=1e-6)
    assert float(uma_av.los_probability(np.array(d), h)) == pytest.approx(expected, abs=1e-6)


# (h, d2D, d3D with a 25 m mast, PL_LOS dB, PL_NLOS dB, sigma_LOS dB) at fc = 2 GHz, by hand:
# PL_LOS = 28 + 22 log10 d3D + 20 log10 2; PL_NLOS = -17.5 + (46 - 7 log10 h) log10 d3D
# + 20 log10(40 pi 2 / 3); sigma_LOS = 4.64 exp(-0.0066 h); sigma_NLOS = 6.
PL_CASES = [
    (50.0, 100.0, 103.0776, 78.3102, 89.6258, 3.3358),
    (50.0, 1000.0, 1000.3125, 100.0236, 123.2886, 3.3358),
    (50.0, 3000.0, 3000.1042, 110.5176, 139.5578, 3.3358),
    (100.0, 100.0, 125.0, 80.1526, 88.0635, 2.3982),
    (100.0, 1000.0, 1002.8086, 100.0474, 117.0013, 2.3982),
    (100.0, 3000.0, 3000.9374, 110.5203, 132.2346, 2.3982),
    (200.0, 100.0, 201.5564, 84.7173, 89.8472, 1.2395),
    (200.0, 1000.0, 1015.197, 100.1647, 110.8366, 1.2395),
    (200.0, 3000.0, 3005.0998, 110.5335, 124.9253, 1.2395),
]


@pytest.mark.parametrize(("h", "d2", "d3", "los_db", "nlos_db", "sig"), PL_CASES)
def test_path_loss_and_sigmas_match_the_tr_by_hand(
    h: float, d2: float, d3: float, los_db: float, nlos_db: float, sig: float
) -> None:
    assert math.hypot(d2, h - 25.0) == pytest.approx(d3, abs=1e-4)
    los_hand = 28.0 + 22 * math.log10(d3) + 20 * math.log10(2.0)
    nlos_hand = (
        -17.5 + (46 - 7 * math.log10(h)) * math.log10(d3) + 20 * math.log10(80 * math.pi / 3)
    )
    assert los_hand == pytest.approx(los_db, abs=1e-3)
    assert nlos_hand == pytest.approx(nlos_db, abs=1e-3)
    assert float(uma_av.pathloss_los_db(np.array(d3), 2.0)) == pytest.approx(los_db, abs=1e-3)
    assert float(uma_av.pathloss_nlos_db(np.array(d3), h, 2.0)) == pytest.approx(nlos_db, abs=1e-3)
    assert float(uma_av.shadow_sigma_db(h, True)) == pytest.approx(sig, abs=1e-4)
    assert float(uma_av.shadow_sigma_db(h, False)) == 6.0


def test_aerial_formulas_refuse_ground_heights() -> None:
    with pytest.raises(ValueError, match="22.5 m < h_UT <= 300 m"):
        uma_av.los_probability(np.array([100.0]), 10.0)


def test_shadowing_is_frozen_same_place_same_value() -> None:
    pts = np.array([[1234.5, 6789.0], [5000.0, 5000.0]])
    a = shadowing.evaluate_all(shadowing.make_waves(7, np.array([37.0, 50.0])), pts)
    b = shadowing.evaluate_all(shadowing.make_waves(7, np.array([37.0, 50.0])), pts)
    c = shadowing.evaluate_all(shadowing.make_waves(8, np.array([37.0, 50.0])), pts)
    assert np.array_equal(a, b) and not np.allclose(a, c)
    scn = load_scenario("uma-av-18")
    pl1 = largescale.pathloss_db(scn, pts)
    largescale._WORLDS.clear()  # rebuilt from the seed: the same world
    assert np.array_equal(pl1, largescale.pathloss_db(load_scenario("uma-av-18"), pts))


@pytest.mark.parametrize("d_corr", [37.0, 50.0])
def test_shadowing_correlation_falls_as_exp_minus_r_over_d(d_corr: float) -> None:
    maps = 300
    waves = shadowing.make_waves(3, np.full(maps, d_corr))
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 10_000, size=(40, 2))
    z0 = shadowing.evaluate_all(waves, q)
    assert abs(z0.mean()) < 0.05 and z0.std() == pytest.approx(1.0, abs=0.05)
    for lag in (10.0, d_corr, 2 * d_corr, 4 * d_corr):
        ang = rng.uniform(0, 2 * np.pi, size=(40, 1))
        zr = shadowing.evaluate_all(waves, q + lag * np.hstack([np.cos(ang), np.sin(ang)]))
        rho = float(np.mean(z0 * zr))
        assert rho == pytest.approx(math.exp(-lag / d_corr), abs=0.06), (lag, rho)


def test_frozen_los_state_has_the_tr_probability() -> None:
    scn = load_scenario("uma-av-18")
    ang = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    states = []
    for sx, sy in scn.gbs_xy:
        pts = np.column_stack([sx + 1000 * np.cos(ang), sy + 1000 * np.sin(ang)])
        j = int(np.argmin(np.hypot(*(scn.gbs_xy - [sx, sy]).T)))
        states.append(largescale.los_state(scn, pts)[:, j])
    frac = float(np.mean(states))
    assert frac == pytest.approx(plos_by_hand(100.0, 1000.0), abs=0.05)


def test_shadowing_in_the_world_has_the_tr_sigma() -> None:
    scn = load_scenario("uma-av-18")
    pts = np.random.default_rng(5).uniform(0, 10_000, size=(3000, 2))
    los = largescale.los_state(scn, pts)
    _, d3 = largescale.distances(scn, pts)
    mean_db = np.where(
        los, uma_av.pathloss_los_db(d3, 2.0), uma_av.pathloss_nlos_db(d3, 100.0, 2.0)
    )
    x = (largescale.pathloss_db(scn, pts) - mean_db) / uma_av.shadow_sigma_db(100.0, los)
    assert abs(x.mean()) < 0.1 and x.std() == pytest.approx(1.0, abs=0.1)


def test_decorrelation_distances_are_the_tr_values() -> None:
    """TR 38.901 V16.1.0 Table 7.5-6 Part-1 (UMa SF: 37 m LoS, 50 m NLoS) and Table 7.6.3.1-2
    (UMa LoS/NLoS state: 50 m), which TR 36.777 leaves in force for the aerial rows; the embedded
    3GPP worlds use them."""
    assert uma_av.SF_DECORRELATION_LOS_M == 37.0
    assert uma_av.SF_DECORRELATION_NLOS_M == 50.0
    assert uma_av.LOS_STATE_DECORRELATION_M == 50.0
    for name in ("uma-av-18", "city-18"):
        sh = load_scenario(name).shadowing
        assert (sh.los_decorrelation_m, sh.nlos_decorrelation_m) == (37.0, 50.0), name
        assert sh.los_state_decorrelation_m == 50.0, name


@pytest.mark.parametrize(("state", "d_corr"), [(True, 37.0), (False, 50.0)])
def test_world_shadowing_decorrelates_at_the_tr_distance_of_its_state(
    state: bool, d_corr: float
) -> None:
    """The shadowing term of the uma-av-18 world, (PL - PL_state) / sigma_state, correlates as
    exp(-r / d) with the d of the link's state (37 m in LoS, 50 m in NLoS): at r = 37 m the two
    laws give 0.37 and 0.48, so a swapped or wrong map is told apart (tolerance 0.05)."""
    scn = load_scenario("uma-av-18")
    rng = np.random.default_rng(11)
    q = rng.uniform(200, 9_800, size=(4000, 2))
    ang = rng.uniform(0, 2 * np.pi, size=(4000, 1))
    lag = 37.0
    q2 = q + lag * np.hstack([np.cos(ang), np.sin(ang)])

    def sf(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        los = largescale.los_state(scn, pts)
        _, d3 = largescale.distances(scn, pts)
        mean_db = np.where(
            los, uma_av.pathloss_los_db(d3, 2.0), uma_av.pathloss_nlos_db(d3, 100.0, 2.0)
        )
        return (largescale.pathloss_db(scn, pts) - mean_db) / uma_av.shadow_sigma_db(
            100.0, los
        ), los

    x1, los1 = sf(q)
    x2, los2 = sf(q2)
    both = (los1 == state) & (los2 == state)
    assert both.sum() > 3000, both.sum()
    rho = float(np.mean(x1[both] * x2[both]))
    assert rho == pytest.approx(math.exp(-lag / d_corr), abs=0.05), rho
