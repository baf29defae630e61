"""The calibration math: kernel sums, their additivity across UAVs, the bound and its coverage."""

from __future__ import annotations

import numpy as np
import pytest

from uavfl.common.calibration import (
    UNKNOWN_MARGIN,
    AnchorGrid,
    Calibration,
    add_sums,
    calibration_from_sums,
    reliability_sums,
    residual_sums,
    z_value,
)
from uavfl.common.errors import ModelFileError

GRID = AnchorGrid(2000.0, 2000.0, 50.0)
H = 250.0


def _world(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Uniform held-out points; the model predicts p, the truth is p + 0.06 for x < 1000 m."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0.0, 2000.0, size=(n, 2))
    pred = 0.2 + 0.1 * np.sin(xy[:, 1] / 400.0)
    bias = np.where(xy[:, 0] < 1000.0, 0.06, 0.0)
    outage = (rng.random(n) < pred + bias).astype(np.float64)
    return xy, outage, pred, bias


def _calibration(n: int = 200_000, seed: int = 1) -> Calibration:
    xy, y, p, _ = _world(n, seed)
    return calibration_from_sums(residual_sums(xy, y, p, GRID, H), GRID, H, n, 7)


def test_bias_estimate_and_its_standard_error_match_the_truth() -> None:
    cal = _calibration()
    xs, ys = GRID.xs, GRID.ys
    inner_y = (ys > 3 * H) & (ys < 2000 - 3 * H)
    left = cal.bias[np.ix_(inner_y, xs < 1000 - 3 * H)]
    right = cal.bias[np.ix_(inner_y, xs > 1000 + 3 * H)]
    se = float(np.median(cal.std_error[inner_y]))
    # 50,000 points/km^2, ~2 pi h^2 = 0.39 km^2 under each kernel: se ~ sqrt(0.2 / 20,000)
    assert 0.001 < se < 0.01
    # neighbouring anchors share their samples: the regional mean errs by ~se, not less
    assert abs(float(np.mean(left)) - 0.06) < 3 * se and abs(float(np.mean(right))) < 3 * se
    assert np.all(np.abs(left - 0.06) < 4 * se) and np.all(np.abs(right) < 4 * se)


@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
def test_bound_covers_the_true_outage_at_the_stated_rate(confidence: float) -> None:
    """Over independent repetitions, P(true outage <= bound) at a fixed point ~ confidence.

    The points are >= 2.8 h from the bias step at x = 1000 m: the estimate is of the bias
    smoothed over h (the module's assumption is that the bias is ~constant over h)."""
    pts = np.array([[300.0, 1000.0], [300.0, 400.0], [200.0, 1500.0]])  # biased side
    pred = 0.2 + 0.1 * np.sin(pts[:, 1] / 400.0)
    truth = pred + np.where(pts[:, 0] < 1000.0, 0.06, 0.0)
    hits, reps, excess = 0, 300, []
    for rep in range(reps):
        cal = _calibration(20_000, 100 + rep)
        bound = cal.bound(pts, pred, confidence)
        hits += int(np.sum(truth <= bound + 1e-12))
        excess.append(bound - truth)
    rate = hits / (reps * len(pts))
    sd = np.sqrt(confidence * (1 - confidence) / (reps * len(pts)))
    assert abs(rate - confidence) < 3.5 * sd  # calibrated: neither too wide nor too narrow
    # ... and informative: at c = 0.99 a bound of 1 everywhere would pass the rate check above
    # (|1 - 0.99| < 3.5 sd), so the bound must stay well below 1, a few standard errors above
    # the truth (se ~ 0.01 here; measured: mean excess 0.010-0.019, max 0.031-0.040)
    gap = np.array(excess)
    assert float(np.max(truth + gap)) < 0.5 and float(np.max(gap)) < 0.1
    assert float(np.mean(gap)) < 0.04


def test_sums_are_additive_across_uavs() -> None:
    xy, y, p, _ = _world(30_000, 3)
    whole = residual_sums(xy, y, p, GRID, H)
    parts = [residual_sums(xy[i::3], y[i::3], p[i::3], GRID, H) for i in range(3)]
    total = add_sums(parts)
    for k in whole:
        np.testing.assert_allclose(total[k], whole[k], rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError):
        add_sums([whole, {k: v[:-1] for k, v in whole.items()}])


def test_no_data_means_unknown_and_grid_matches_points() -> None:
    xy, y, p, _ = _world(50_000, 4)
    keep = xy[:, 0] < 1000.0  # nobody flew the east half
    cal = calibration_from_sums(residual_sums(xy[keep], y[keep], p[keep], GRID, H), GRID, H, 1, 1)
    east = cal.margin(np.array([[1900.0, 1000.0]]), 0.95)
    assert east[0] == pytest.approx(UNKNOWN_MARGIN)
    rng = np.random.default_rng(5)
    xs, ys = np.sort(rng.uniform(0, 2000, 17)), np.sort(rng.uniform(0, 2000, 13))
    g = cal.margin_grid(xs, ys, 0.95)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    np.testing.assert_allclose(g.ravel(), cal.margin(pts, 0.95), atol=1e-12)
    assert np.all(cal.bound(pts, np.full(len(pts), 0.5), 0.95) <= 1.0)


def test_round_trip_and_corrupt_block() -> None:
    cal = _calibration(20_000, 6)
    back = Calibration.from_parts(cal.header(), cal.to_tensors())
    np.testing.assert_array_equal(back.anchor_margin(0.95), cal.anchor_margin(0.95))
    assert back.round == 7 and back.count == 20_000
    bad = cal.to_tensors()
    bad["calibration.weight"] = bad["calibration.weight"][:-1]
    with pytest.raises(ModelFileError):
        Calibration.from_parts(cal.header(), bad)
    with pytest.raises(ModelFileError):
        Calibration.from_parts({**cal.header(), "cell_m": "x"}, cal.to_tensors())


def test_reliability_histogram_and_z() -> None:
    r = reliability_sums(np.array([1, 0, 1, 1]), np.array([0.01, 0.5, 0.97, 1.0]), bins=10)
    assert r["count"].tolist() == [1, 0, 0, 0, 0, 1, 0, 0, 0, 2]
    assert r["outage_sum"][9] == 2 and r["pred_sum"][9] == pytest.approx(1.97)
    assert z_value(0.95) == pytest.approx(1.6448536, rel=1e-6)
    for bad in (0.5, 1.0, float("nan"), 2.0):
        with pytest.raises(ValueError):
            z_value(bad)
