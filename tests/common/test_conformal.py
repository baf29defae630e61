"""The RSRP mode's conformal bound (common/conformal.py) on residuals with a known law."""

from __future__ import annotations

import numpy as np
import pytest

from uavfl.common.conformal import (
    ConformalCalibration,
    conformal_from_parts,
    residual_histogram,
    uniform_weights,
)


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
