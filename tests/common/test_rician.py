"""Rician fading on LoS links (`[channel] fading = "rician"`): its law, its K factor, its limits."""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import ncx2

from uavfl.common import largescale
from uavfl.common.channel import (
    fading_power,
    k_factor,
    mean_rx_power,
    outage_closed_form,
    outage_monte_carlo,
    sample_labels,
)
from uavfl.common.scenario import GBS, Scenario, ScenarioError, load_scenario
from uavfl.common.scenario_save import save_scenario


def one_cell(**kw: object) -> Scenario:
    return Scenario(name="one", gbs=(GBS(0.0, 0.0),), fading="rician", **kw)  # type: ignore[arg-type]


def test_single_cell_outage_is_the_noncentral_chi_square_cdf() -> None:
    # One cell, noise only: outage = P(S h / sigma < T) and 2 (K + 1) h ~ ncx2(2, 2K) (Marcum Q).
    scn = one_cell()
    k = 10 ** (9.0 / 10)  # TR 38.901 UMa LoS mu_K, constant on the paper's all-LoS world
    pt = np.array([[300.0, 400.0]])
    assert k_factor(scn, pt)[0, 0] == pytest.approx(k)
    s = mean_rx_power(scn, pt)[0, 0]
    for p in (0.01, 0.05, 0.3, 0.7, 0.95):
        x = ncx2.ppf(p, 2, 2 * k) / (2 * (k + 1))  # the fading level with P(h < x) = p
        t = x * s / scn.noise_w
        mc, se = outage_monte_carlo(
            scn, pt, draws=200_000, rng=np.random.default_rng(4), gamma_th=t
        )
        assert abs(mc[0] - p) < 4 * se[0]
        if p <= 0.3:  # in the lower tail (deep fades) Rayleigh is far off: the law did change
            assert 1 - math.exp(-x) > p + 20 * se[0]


def test_fading_power_has_unit_mean_and_the_rician_variance() -> None:
    scn = one_cell(rician_k_db=3.0)
    k = 10**0.3
    h = fading_power(scn, np.zeros((1, 2)), np.random.default_rng(1), draws=400_000)
    assert h.shape == (1, 400_000, 1)
    n = h.size
    assert abs(h.mean() - 1.0) < 4 * math.sqrt((2 * k + 1) / (k + 1) ** 2 / n)
    assert h.var() == pytest.approx((2 * k + 1) / (k + 1) ** 2, rel=0.02)
    # without draws: one value per (point, cell)
    assert fading_power(scn, np.zeros((3, 2)), np.random.default_rng(1)).shape == (3, 1)


@pytest.mark.parametrize("gamma", [1.0, 2.0])
def test_k_to_zero_is_rayleigh(gamma: float) -> None:
    paper = load_scenario()
    scn = replace(paper, fading="rician", rician_k_db=-80.0)
    pts = np.random.default_rng(7).uniform(0, 10_000, size=(12, 2))
    exact = outage_closed_form(paper, pts, gamma)  # Rayleigh's closed form, Dhillon et al.
    mc, se = outage_monte_carlo(
        scn, pts, draws=20_000, rng=np.random.default_rng(2), gamma_th=gamma
    )
    assert np.all(np.abs(mc - exact) < 4 * np.maximum(se, 1e-4))
    with pytest.raises(ValueError, match="Rayleigh fading only"):
        outage_closed_form(scn, pts, gamma)


def test_large_k_approaches_no_fading() -> None:
    paper = load_scenario()
    scn = replace(paper, fading="rician", rician_k_db=40.0)
    pts = np.random.default_rng(3).uniform(0, 10_000, size=(400, 2))
    s = mean_rx_power(paper, pts)
    best = (s / (s.sum(axis=1, keepdims=True) - s + paper.noise_w)).max(axis=1)
    clear = np.abs(np.log(best / paper.gamma_th)) > 0.1  # the mean SINR is not at the threshold
    mc, _ = outage_monte_carlo(scn, pts[clear], draws=2000, rng=np.random.default_rng(5))
    assert np.all(np.abs(mc - (best[clear] < paper.gamma_th)) < 0.01)
    assert 0.1 < np.mean(best[clear] < paper.gamma_th) < 0.9  # both sides are checked
    ray, _ = outage_monte_carlo(paper, pts[clear], draws=2000, rng=np.random.default_rng(5))
    assert np.mean(np.abs(ray - (best[clear] < paper.gamma_th))) > 0.05  # Rayleigh is not


def test_uma_av_k_factor_is_frozen_log_normal_on_los_links_only() -> None:
    base = load_scenario("uma-av-18")
    scn = replace(base, fading="rician")
    assert scn.sha256 != base.sha256
    rng = np.random.default_rng(6)
    # points within 200 m of the sites, where most links to the near site are LoS
    site = rng.integers(0, 18, 3000)
    ang, dist = rng.uniform(0, 2 * np.pi, 3000), rng.uniform(5, 200, 3000)
    pts = base.gbs_xy[site] + np.c_[dist * np.cos(ang), dist * np.sin(ang)]
    k = k_factor(scn, pts)
    los = largescale.los_state(scn, pts)[:, base.cell_site]
    assert np.all((k > 0) == los) and np.all(k_factor(base, pts) == 0)
    # the three sectors of a site share its K; over the sites' LoS links K (dB) is N(9, 3.5)
    assert np.array_equal(k[:, 0::3], k[:, 1::3])
    kdb = 10 * np.log10(k[:, 0::3][los[:, 0::3]])
    assert kdb.size > 3000
    assert kdb.mean() == pytest.approx(9.0, abs=0.3) and kdb.std() == pytest.approx(3.5, rel=0.1)
    # frozen: rebuilt from the seed it is the same map; other seeds give another one
    largescale._WORLDS.clear()
    assert np.array_equal(k_factor(scn, pts), k)
    # the K map decorrelates over 12 m (TR 38.901 Table 7.5-6, UMa LOS): corr(12 m) ~ 1/e
    far = np.c_[np.arange(4000) * 97.0 % 10_000, np.arange(4000) * 61.0 % 10_000]
    z0 = largescale.k_factor_db(scn, far)
    z1 = largescale.k_factor_db(scn, far + [12.0, 0.0])
    corr = np.corrcoef(z0.ravel(), z1.ravel())[0, 1]
    assert corr == pytest.approx(math.exp(-1), abs=0.05)
    # with shadowing off there are no frozen maps: K is mu_K on every LoS link
    flat = replace(scn, shadowing=replace(scn.shadowing, enabled=False))
    kf = k_factor(flat, pts)
    assert np.allclose(kf[kf > 0], 10**0.9)


def test_rician_labels_follow_the_rician_outage() -> None:
    scn = replace(load_scenario("uma-av-18"), fading="rician")
    pt = np.array([[5150.0, 5080.0]])  # 170 m from a site: LoS links there
    assert k_factor(scn, pt).max() > 0
    p_out, _ = outage_monte_carlo(scn, pt, draws=50_000, rng=np.random.default_rng(1))
    labels = sample_labels(scn, np.repeat(pt, 20_000, axis=0), np.random.default_rng(2))
    assert 1 - labels.mean() == pytest.approx(p_out[0], abs=4 * math.sqrt(0.25 / 20_000) + 0.005)


GOOD = 'name = "r"\n[channel]\n{}\n[[gbs]]\nx_m = 500.0\ny_m = 500.0\n'


@pytest.mark.parametrize(
    ("channel", "message"),
    [
        ('fading = "nakagami"', "channel.fading: must be one of rayleigh, rician"),
        ('fading = "rician"\nrician_k_sigma_db = -1.0', "channel.rician_k_sigma_db: must be >= 0"),
        ('fading = "rician"\nrician_k_db = "high"', "channel.rician_k_db: expected a number"),
        ('fading = "rician"\nlos_model = "elevation"', "los_model = 'elevation'"),
    ],
)
def test_bad_fading_keys_name_the_problem(tmp_path: Path, channel: str, message: str) -> None:
    (tmp_path / "s.toml").write_text(GOOD.format(channel))
    with pytest.raises(ScenarioError, match=re.escape(message)):
        load_scenario(tmp_path / "s.toml")
    if "elevation" in channel:  # built directly, not loaded: refused where K is asked for
        with pytest.raises(ValueError, match="LoS state"):
            k_factor(one_cell(los_model="elevation"), np.zeros((1, 2)))


def test_a_rician_scenario_file_loads_and_saves_as_the_same_world(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text(GOOD.format('fading = "rician"\nrician_k_db = 15.0'))
    scn = load_scenario(tmp_path / "s.toml")
    assert scn.fading == "rician" and scn.rician_k_db == 15.0 and scn.rician_k_sigma_db == 3.5
    again = load_scenario(save_scenario(scn, tmp_path / "saved.toml"))
    assert again == scn and again.sha256 == scn.sha256
    plain = load_scenario(save_scenario(load_scenario("uma-av-18"), tmp_path / "u.toml"))
    assert plain.sha256 == load_scenario("uma-av-18").sha256  # rayleigh written, hash kept
