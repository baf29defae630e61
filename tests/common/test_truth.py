"""Accuracy metrics against the ground truth: near-GBS mask and the errors it feeds."""

from __future__ import annotations

import numpy as np

from uavfl.common.scenario import load_scenario
from uavfl.common.truth import map_errors, near_gbs_mask


def test_near_gbs_mask_is_500_m_around_any_gbs() -> None:
    scn = load_scenario(None)
    x, y = scn.gbs_xy[0]
    pts = np.array([[x, y], [x + 499.0, y], [x + 501.0, y], [x + 300.0, y + 300.0]])
    # the other GBSs are > 1 km away from GBS 0, so only GBS 0 decides
    assert np.min(np.linalg.norm(scn.gbs_xy[1:] - [x, y], axis=1)) > 1000
    assert near_gbs_mask(scn.gbs_xy, pts).tolist() == [True, True, False, True]


def test_map_errors_reports_the_mae_on_the_masked_points() -> None:
    truth = np.array([0.0, 0.0, 1.0, 1.0])
    pred = np.array([0.1, 0.3, 1.0, 0.5])
    err = map_errors(pred, truth, near=np.array([True, True, False, False]))
    assert np.isclose(err["mae"], 0.9 / 4) and np.isclose(err["max_err"], 0.5)
    assert np.isclose(err["mae_near_gbs"], 0.2)
    assert "mae_near_gbs" not in map_errors(pred, truth)
