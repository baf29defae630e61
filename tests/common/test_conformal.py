"""The RSRP mode's conformal bound (common/conformal.py) on residuals with a known law."""

from __future__ import annotations

import numpy as np
import pytest

from uavfl.common.conformal import (
    ConformalCalibration,
    conformal_from_parts,
    residual_histogram,
)
from uavfl.common.flight_weights import uniform_weights


def _world(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Predictions and true outages whose error grows with the prediction (heteroscedastic)."""
    pred = rng.uniform(0.0, 0.9, n)
    truth = np.clip(pred + rng.normal(0.0, 0.02 + 0.15 * pred, n), 0.0, 1.0)
    return pred, truth


@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
def test_the_bound_covers_new_points_at_the_nominal_rate(confidence: float) -> None:
    rng = np.random.default_rng(0)
    parts = [residual_histogram(*_world(rng, 20_000)) for _ in range(3)]  # three UAVs' sums
    cal = conformal_from_parts(parts, 60_000, 5)
    pred, truth = _world(rng, 50_000)
    bound = cal.bound(np.zeros((len(pred), 2)), pred, confidence)
    covered = float(np.mean(truth <= bound))
    assert confidence - 0.01 <= covered <= confidence + 0.015
    band = (bound >= 0.1) & (bound <= 0.6)
    assert confidence - 0.015 <= float(np.mean(truth[band] <= bound[band]))
    # informative: a bound of 1 everywhere would cover too
    assert float(np.mean(bound)) < float(np.mean(pred)) + 0.35 and np.mean(bound < 1) > 0.8


def test_a_single_global_quantile_would_not_cover_the_noisy_bins() -> None:
    # Mondrian by prediction: where the error is largest (high p), a pooled quantile fails.
    rng = np.random.default_rng(1)
    pred, truth = _world(rng, 60_000)
    d = truth - pred
    pooled = np.quantile(d, 0.95)
    hi = pred > 0.7
    assert np.mean(truth[hi] <= pred[hi] + pooled) < 0.9
    cal = conformal_from_parts([residual_histogram(pred, truth)], len(pred), 1)
    p2, t2 = _world(rng, 60_000)
    b = cal.bound(np.zeros((len(p2), 2)), p2, 0.95)
    assert np.mean(t2[p2 > 0.7] <= b[p2 > 0.7]) >= 0.935


def test_the_bound_is_monotone_in_the_prediction_and_at_least_it() -> None:
    rng = np.random.default_rng(2)
    cal = conformal_from_parts([residual_histogram(*_world(rng, 5_000))], 5_000, 1)
    p = np.linspace(0.0, 1.0, 2001)
    for c in (0.9, 0.99):
        b = cal.bound_of(p, c)
        assert np.all(np.diff(b) >= -1e-12) and np.all(b >= p) and np.all(b <= 1.0)


def test_sparse_bins_pool_with_their_neighbours_and_empty_ones_say_one() -> None:
    rng = np.random.default_rng(3)
    pred = np.concatenate([rng.uniform(0.2, 0.25, 500), rng.uniform(0.3, 0.35, 5)])
    truth = np.clip(pred + rng.normal(0, 0.05, len(pred)), 0, 1)
    cal = conformal_from_parts([residual_histogram(pred, truth)], len(pred), 1)
    # 5 residuals cannot give a 0.99 quantile alone: the bin borrows its neighbours'
    assert cal.bound_of(np.array([0.32]), 0.99)[0] < 0.7
    none = conformal_from_parts([], 0, 1)
    assert np.all(none.bound_of(np.array([0.1, 0.5]), 0.95) == 1.0)


def test_weights_for_uniform_places_undo_where_the_flight_lingered() -> None:
    # The flight spends most time in the middle of its area, where the model is good; uniform
    # random places see more of the edge, where it is bad. Weighted residuals cover those.
    rng = np.random.default_rng(4)
    mid = rng.normal(500.0, 120.0, (40_000, 2)).clip(0, 1000)
    err_sd = lambda xy: 0.02 + 0.2 * (np.abs(xy - 500).max(axis=1) / 500) ** 2  # noqa: E731
    pred_h = rng.uniform(0.2, 0.5, len(mid))
    truth_h = pred_h + rng.normal(0, err_sd(mid))
    w = uniform_weights(1000.0, 1000.0, mid, mid)
    plain = conformal_from_parts([residual_histogram(pred_h, truth_h)], len(mid), 1)
    weighted = conformal_from_parts([residual_histogram(pred_h, truth_h, w)], len(mid), 1)
    uni = rng.uniform(0, 1000, (40_000, 2))
    pred_u = rng.uniform(0.2, 0.5, len(uni))
    truth_u = pred_u + rng.normal(0, err_sd(uni))
    cov_plain = np.mean(truth_u <= plain.bound(uni, pred_u, 0.9))
    cov_weighted = np.mean(truth_u <= weighted.bound(uni, pred_u, 0.9))
    assert cov_plain < 0.85 and cov_weighted > cov_plain + 0.03


def test_the_model_file_carries_it(tmp_path) -> None:
    from uavfl.common.modelfile import ModelMeta, load_model, save_model
    from uavfl.common.modelspec import ModelSpec

    pytest.importorskip("torch")
    from uavfl.common.model import build_model, get_weights

    rng = np.random.default_rng(5)
    cal = conformal_from_parts([residual_histogram(*_world(rng, 3_000))], 3_000, 4)
    spec = ModelSpec(encoding="none", measurement="rsrp")
    meta = ModelMeta(
        round=4, scenario_name="x", scenario_sha256="0" * 64, spec=spec, calibration=cal
    )
    save_model(tmp_path / "m.safetensors", get_weights(build_model(spec)), meta)
    _, got = load_model(tmp_path / "m.safetensors")
    assert isinstance(got.calibration, ConformalCalibration) and got.spec.measurement == "rsrp"
    p = np.linspace(0, 1, 11)
    assert np.array_equal(got.calibration.bound_of(p, 0.95), cal.bound_of(p, 0.95))


def _noisy_targets(rng: np.random.Generator, n: int, shared_sd: float) -> dict[str, np.ndarray]:
    """A model whose error is 0.01, targets with report noise 0.03 (and its draws), and an
    error of sd shared_sd the model learned with them."""
    truth = rng.uniform(0.1, 0.8, n)
    shared = rng.normal(0.0, shared_sd, n)
    pred = np.clip(truth + shared + rng.normal(0.0, 0.01, n), 0.0, 1.0)
    target = np.clip(truth + shared + rng.normal(0.0, 0.03, n), 0.0, 1.0)
    return {
        "truth": truth,
        "pred": pred,
        "target": target,
        "noise": rng.normal(0.0, 0.03, n),  # a draw of the same law as the target's noise
        "match": np.full(n, shared_sd**2),
    }


@pytest.mark.parametrize("shared_sd", [0.0, 0.015])
def test_the_targets_own_noise_is_taken_out_and_what_the_model_shares_put_back(
    shared_sd: float,
) -> None:
    rng = np.random.default_rng(7)
    parts = []
    for _ in range(3):
        w = _noisy_targets(rng, 40_000, shared_sd)
        parts.append(residual_histogram(w["pred"], w["target"], None, w["noise"], w["match"]))
    cal = conformal_from_parts(parts, 120_000, 5)
    plain = conformal_from_parts([{**p, "noise_sq": 0 * p["noise_sq"]} for p in parts], 1, 5)
    unshared = conformal_from_parts([{**p, "match_var": 0 * p["match_var"]} for p in parts], 1, 5)
    new = _noisy_targets(rng, 60_000, shared_sd)

    def covered(c: ConformalCalibration, conf: float) -> float:
        return float(np.mean(new["truth"] <= c.bound_of(new["pred"], conf)))

    for conf in (0.9, 0.95, 0.99):
        got = covered(cal, conf)
        # near nominal (a bin's 8,500 residuals under noise 3x the error leave it a little on
        # the safe side), where the residuals alone are far too wide
        assert conf - 0.02 <= got <= conf + 0.03, (conf, got)
        assert covered(plain, conf) > got + 0.004, (conf, covered(plain, conf), got)
    if shared_sd > 0:  # the shared error not put back: too narrow
        assert covered(unshared, 0.9) < 0.88, covered(unshared, 0.9)


def test_a_file_without_match_sums_keeps_its_residuals_as_they_are() -> None:
    rng = np.random.default_rng(8)
    w = _noisy_targets(rng, 20_000, 0.0)
    part = residual_histogram(w["pred"], w["target"], None, w["noise"], w["match"])
    cal = conformal_from_parts([part], 20_000, 1)
    tensors = cal.to_tensors()
    old = {k: v for k, v in tensors.items() if "match" not in k}
    old_cal = ConformalCalibration.from_parts(cal.header(), old)
    again = ConformalCalibration.from_parts(cal.header(), tensors)
    assert old_cal.noise_var(tuple(range(20))) == 0.0 < cal.noise_var(tuple(range(20)))
    np.testing.assert_allclose(old_cal.error_histogram((5,)), cal.counts[5])
    np.testing.assert_allclose(again.bound_of(w["pred"], 0.95), cal.bound_of(w["pred"], 0.95))
    assert np.mean(old_cal.bound_of(w["pred"], 0.9)) > np.mean(cal.bound_of(w["pred"], 0.9))


def test_deconvolution_keeps_the_total_and_undoes_a_known_blur() -> None:
    from uavfl.common.deconvolve import deconvolve

    rng = np.random.default_rng(9)
    steps = 1000
    edges = np.linspace(-1.0, 1.0, steps + 1)
    err = rng.laplace(0.0, 0.01, 200_000)  # not Gaussian: the error's own shape comes back
    h, _ = np.histogram(err + rng.normal(0.0, 0.03, err.size), bins=edges)
    x = deconvolve(h.astype(np.float64), 0.03**2)
    assert abs(x.sum() - h.sum()) < 1e-6 * h.sum() and np.all(x >= 0)
    centers = 0.5 * (edges[1:] + edges[:-1])
    # the plain residuals' quantiles are 2-3x too wide; the deconvolved ones within a few
    # steps, the far tail of an error a third of the noise the hardest (0.035 for 0.039)
    for q, tol in ((0.9, 0.003), (0.95, 0.003), (0.99, 0.007)):
        got = centers[np.searchsorted(np.cumsum(x) / x.sum(), q)]
        assert abs(got - np.quantile(err, q)) < tol, (q, got, np.quantile(err, q))
    widened = deconvolve(h.astype(np.float64), -(0.02**2))  # a negative variance adds it
    assert np.sum(widened * centers**2) / widened.sum() > np.sum(h * centers**2) / h.sum()


def _edge_world(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Uniform places over 10 km x 10 km; the map errs 6x more within 250 m of the edge."""
    from uavfl.common.conformal_support import zone_of

    xy = rng.uniform(0.0, 10_000.0, size=(n, 2))
    zone = zone_of(xy, 10_000.0, 10_000.0)
    pred = rng.uniform(0.1, 0.6, n)
    truth = np.clip(pred + rng.normal(0.0, np.where(zone > 0, 0.06, 0.01)), 0.0, 1.0)
    return {"xy": xy, "zone": zone, "pred": pred, "truth": truth}


def test_the_edge_strip_has_its_own_quantile() -> None:
    """Where the map extrapolates (near the world's edge) its error is larger; with bands of
    distance to the edge as Mondrian groups the bound covers there too, and inside it is not
    widened by the edge's residuals. Without zones (an old file) the edge under-covers."""
    rng = np.random.default_rng(11)
    w = _edge_world(rng, 200_000)
    part = residual_histogram(w["pred"], w["truth"], zone=w["zone"])
    cal = conformal_from_parts([part], 200_000, 1, 10_000.0, 10_000.0)
    flat = conformal_from_parts(
        [residual_histogram(w["pred"], w["truth"])], 200_000, 1, 10_000.0, 10_000.0
    )
    assert cal.zones == 4
    new = _edge_world(rng, 100_000)
    edge = new["zone"] > 0
    for c in (0.9, 0.95):
        b = cal.bound(new["xy"], new["pred"], c)
        assert np.mean(new["truth"][edge] <= b[edge]) >= c - 0.015
        assert np.mean(new["truth"][~edge] <= b[~edge]) >= c - 0.01
        f = flat.bound(new["xy"], new["pred"], c)
        assert np.mean(new["truth"][edge] <= f[edge]) < c - 0.1
        assert np.mean(b[~edge]) < np.mean(f[~edge])  # the interior's bound is tighter
    # the model file keeps the zones; one without them (before zones) has one
    again = ConformalCalibration.from_parts(cal.header(), cal.to_tensors())
    np.testing.assert_array_equal(
        again.bound(new["xy"], new["pred"], 0.9), cal.bound(new["xy"], new["pred"], 0.9)
    )
    old_header = {k: v for k, v in flat.header().items() if k != "zones"}
    old = ConformalCalibration.from_parts(old_header, flat.to_tensors())
    assert old.zones == 1
    for z in range(1, 4):  # every band: its own bound, covering
        inz = new["zone"] == z
        b = cal.bound(new["xy"][inz], new["pred"][inz], 0.9)
        assert np.mean(new["truth"][inz] <= b) >= 0.9 - 0.02, z
    # a raster cell (200 m) at the edge spans zones 1-3 and takes the largest of their bounds
    vals = np.full((50, 50), 0.3)
    rb, _ = cal.bound_rasters(vals, vals, 10_000.0, 10_000.0, 0.9)
    top = max(float(cal.bound_of(0.3, 0.9, z)) for z in (1, 2, 3))
    assert rb[0, 25] == top > rb[25, 25] == cal.bound_of(0.3, 0.9, 0)
    assert rb[1, 25] == cal.bound_of(0.3, 0.9, 1)  # 200-400 m from the edge: zones 0 and 1
    assert cal.bound_of(0.3, 0.9, 1) >= cal.bound_of(0.3, 0.9, 0)


def test_an_edge_strip_without_residuals_takes_the_interiors() -> None:
    rng = np.random.default_rng(12)
    w = _edge_world(rng, 50_000)
    inner = w["zone"] == 0
    part = residual_histogram(w["pred"][inner], w["truth"][inner], zone=w["zone"][inner])
    cal = conformal_from_parts([part], int(inner.sum()), 1, 10_000.0, 10_000.0)
    p = np.linspace(0.0, 1.0, 101)
    np.testing.assert_array_equal(cal.bound_of(p, 0.95, 1), cal.bound_of(p, 0.95, 0))
    with pytest.raises(ValueError, match="zone"):
        residual_histogram(w["pred"], w["truth"], zone=np.full(len(w["pred"]), 4))
