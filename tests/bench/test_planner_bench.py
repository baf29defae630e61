"""bench.planner counts violations by a check of its own, and refuses on fresh certificates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.oracles import train_model
from bench.planner import infeasible_latency, violations
from bench.planner_maps import STEP, Checker, Query, trained
from uavfl.common.model import predict_outage
from uavfl.common.modelfile import load_model
from uavfl.planner.core import Planner
from uavfl.planner.geometry import resample


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("bench") / "m.safetensors"
    train_model(path, round_=1, steps=20, seed=0)
    return path


def test_the_checker_is_the_model_file_and_the_calibration(model_file: Path) -> None:
    tm = trained(str(model_file), raster_m=250.0)
    pts = np.random.default_rng(0).uniform(0, [tm.omap.width_m, tm.omap.length_m], (50, 2))
    model, _ = load_model(model_file)
    pred = predict_outage(model, pts)
    np.testing.assert_array_equal(tm.checker().outage(pts), pred)
    bound = tm.checker(0.95).outage(pts)
    np.testing.assert_array_equal(bound, tm.calibration.bound(pts, pred, 0.95))  # type: ignore[attr-defined]
    assert np.all(bound >= pred) and np.any(bound > pred)


def test_violations_come_from_the_checker_not_from_the_planners_map(model_file: Path) -> None:
    tm = trained(str(model_file), raster_m=250.0)
    a, b = (1000.0, 1000.0), (3000.0, 2500.0)
    wp = resample(np.array([a, b]), STEP)
    out = tm.checker().outage(wp)
    p0 = float(np.median(out))
    q = Query(a, b, p0)
    assert violations(tm.checker(), q, wp) == int(np.sum(out > p0)) > 0
    # the same path judged by an outage the planner's map never saw: every waypoint counts
    always_out = Checker(lambda xy: np.ones(len(xy)), tm.omap.width_m, tm.omap.length_m, "1")
    assert violations(always_out, q, wp) == len(wp)
    # long steps, a point outside the area and a wrong end are counted too
    never_out = Checker(lambda xy: np.zeros(len(xy)), tm.omap.width_m, tm.omap.length_m, "0")
    assert violations(never_out, q, np.array([a, b])) == 1
    outside = np.array([a, (-1.0, 1000.0), a])
    assert violations(never_out, Query(a, a, p0), outside) == 1 + 2  # outside; 2 long steps
    assert violations(never_out, q, wp[:-1]) == 1


def test_refusals_are_planned_on_planners_that_never_saw_the_pair(model_file: Path) -> None:
    tm = trained(str(model_file), raster_m=250.0)
    pl = Planner(tm.omap, STEP)
    wall, cpu, reasons = infeasible_latency(pl, 6, np.random.default_rng(0))
    assert len(wall) == len(cpu) == sum(reasons.values()) > 0
    assert len(pl.least_p0._cache) == 0  # neither the picking nor the refusals used its cache
