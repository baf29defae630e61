"""The modem's RSRP report (common/rsrp.py): what it reports, censoring, and its outage."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from uavfl.common import rsrp, tail_match
from uavfl.common.channel import mean_rx_power, sample_labels
from uavfl.common.errors import ConfigError
from uavfl.common.outage_exact import outage_from_powers
from uavfl.common.scenario import load_scenario


def test_a_report_holds_the_k_strongest_cells_in_1_db_steps() -> None:
    scn = load_scenario("city-18")
    spec = rsrp.RsrpSpec()
    pts = np.random.default_rng(0).uniform(0, 10_000, (500, 2))
    rep = rsrp.measure(scn, pts, spec, np.random.default_rng(1), 0.0)
    assert rep.cells.shape == rep.rsrp_dbm.shape == (500, spec.cells)
    assert np.all(rep.rsrp_dbm == np.floor(rep.rsrp_dbm))  # 1 dB steps
    assert np.all(np.diff(rep.rsrp_dbm, axis=1) <= 0)  # strongest first
    assert np.all(rep.rsrp_dbm >= spec.floor_dbm)
    true = rsrp.true_rsrp_dbm(scn, pts, spec)
    strongest = np.argmax(true, axis=1)
    # with 1 dB errors the true strongest cell is in the report almost always
    assert np.mean(np.any(rep.cells == strongest[:, None], axis=1)) > 0.99
    # the errors are the modem's: measured minus true ~ N(0, 1 dB) (+ the step's -0.5 on average)
    got = np.take_along_axis(true, rep.cells.astype(np.int64), axis=1)
    err = rep.rsrp_dbm + 0.5 - got
    assert abs(float(err.mean())) < 0.15 and 0.9 < float(err.std()) < 1.3


def test_cells_below_the_floor_are_censored_not_zero() -> None:
    scn = load_scenario("paper-18")
    spec = rsrp.RsrpSpec(floor_dbm=-100.0, error_db=0.0, bias_db=0.0)
    pts = np.random.default_rng(2).uniform(0, 10_000, (300, 2))
    rep = rsrp.measure(scn, pts, spec, np.random.default_rng(3), 0.0)
    true = rsrp.true_rsrp_dbm(scn, pts, spec)
    above = (true >= spec.floor_dbm + 1).sum(axis=1)
    empty = (rep.cells == rsrp.NO_CELL).sum(axis=1)
    assert np.any(empty > 0)  # some places see fewer than K cells above -100 dBm
    assert np.all(empty >= np.maximum(0, spec.cells - above - 1))
    assert np.all(rep.rsrp_dbm[rep.cells == rsrp.NO_CELL] == spec.floor_dbm)


def test_a_full_noise_free_report_gives_the_exact_outage() -> None:
    scn = load_scenario("uma-av-18")
    spec = rsrp.RsrpSpec(cells=scn.n_cells, error_db=0.0, bias_db=0.0, floor_dbm=-200.0)
    pts = np.random.default_rng(4).uniform(0, 10_000, (200, 2))
    rep = rsrp.measure(scn, pts, spec, np.random.default_rng(5), 0.0)
    truth = outage_from_powers(mean_rx_power(scn, pts), scn.noise_w, scn.gamma_th)
    got = rsrp.report_outage(scn, rep, spec)
    assert got.shape == (200, len(rsrp.TAIL_FRACTIONS))
    assert np.all(got == got[:, :1])  # every cell reported: no tail to guess
    got = got[:, 0]
    # only the 1 dB steps differ: read back at their middles, within 0.5 dB per cell
    assert float(np.mean(np.abs(got - truth))) < 0.03


@pytest.mark.parametrize("world", ["paper-18", "city-18"])
def test_the_censoring_bias_taken_out_with_the_uavs_own_bits(world: str) -> None:
    # One UAV's patch of 2 km x 2 km: the report's outage (tail at zero) is biased low; plus
    # the local kernel mean of (bit - report outage) it is unbiased.
    scn = load_scenario(world)
    rng = np.random.default_rng(6)
    xy = rng.uniform(3000, 5000, (30_000, 2))
    truth = outage_from_powers(mean_rx_power(scn, xy), scn.noise_w, scn.gamma_th)
    labels = sample_labels(scn, xy, rng)
    spec = rsrp.RsrpSpec()
    rep = rsrp.measure(scn, xy, spec, rng, rsrp.uav_bias_db(spec, 0, 1))
    outages = rsrp.report_outage(scn, rep, spec)
    raw = outages[:, 0]
    assert float(np.mean(truth - raw)) > 0.03  # censoring: the tail's interference is missing
    assert float(np.mean(outages[:, -1] - truth)) > 0.03  # each at its level: too much
    t = tail_match.targets(scn.width_m, scn.length_m, xy, labels, outages)
    assert abs(float(np.mean(t - truth))) < 0.01
    assert float(np.mean(np.abs(t - truth))) < 0.7 * float(np.mean(np.abs(raw - truth)))


def test_the_uav_bias_is_fixed_per_uav() -> None:
    spec = rsrp.RsrpSpec()
    assert rsrp.uav_bias_db(spec, 0, 3) == rsrp.uav_bias_db(spec, 0, 3)
    biases = [rsrp.uav_bias_db(spec, 0, u) for u in range(200)]
    assert 2.5 < float(np.std(biases)) < 3.5  # the spec's 3 dB (+/-6 dB absolute as 2 sigma)
    assert rsrp.uav_bias_db(replace(spec, bias_db=0.0), 0, 3) == 0.0


@pytest.mark.parametrize(
    "bad", [{"cells": 0}, {"error_db": -1.0}, {"bias_db": float("nan")}, {"floor_dbm": 10.0}]
)
def test_bad_modem_settings_are_refused(bad: dict) -> None:
    with pytest.raises(ValueError):
        rsrp.RsrpSpec(**bad)


def test_worlds_without_a_closed_form_are_refused() -> None:
    scn = replace(load_scenario("uma-av-18"), fading="rician")
    with pytest.raises(ConfigError, match="Rayleigh fading only"):
        rsrp.check_world(scn)


@pytest.mark.parametrize("separate", [False, True])
def test_the_tail_match_says_how_much_its_bits_move_the_targets(separate: bool) -> None:
    # Outages that grow linearly over the candidates, true at index 3: the bits pick it up to
    # their own noise, and the variance tail_match states is that of the targets it gives.
    rng = np.random.default_rng(11)
    size, n = 2_000.0, 12_000
    a = np.arange(len(rsrp.TAIL_FRACTIONS), dtype=np.float64)

    def outages(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = 0.3 + 0.15 * np.sin(xy[:, 0] / 700.0)
        return p, np.clip(p[:, None] + 0.04 * (a[None] - 3.0), 0.0, 1.0)

    xy = rng.uniform(0.0, size, (n, 2))
    truth, out = outages(xy)
    places = rng.uniform(300.0, size - 300.0, (40, 2))
    p_places, at_out = outages(places)
    out_xy = rng.uniform(0.0, size, (n // 4, 2)) if separate else None
    out_rows = outages(out_xy)[1] if out_xy is not None else out
    got, stated = [], []
    for _ in range(150):
        labels = (rng.random(n) >= truth).astype(np.int64)  # 1 = connected
        phi, var = tail_match.tail_match(size, size, xy, labels, out_xy, out_rows, places, at_out)
        got.append(tail_match.at_tail(at_out, phi) - p_places)
        stated.append(var)
    err = np.asarray(got)
    assert abs(float(err.mean())) < 0.01  # unbiased
    ratio = err.var(axis=0).mean() / np.mean(stated)
    assert 0.75 < ratio < 1.33, ratio
