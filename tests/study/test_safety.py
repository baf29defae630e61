"""The safety trade-off (study/safety.py, bench/safety.py): slack pairs, the table, calibration."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from uavfl.common.calibration import AnchorGrid, calibration_from_sums, residual_sums
from uavfl.common.channel import sample_labels
from uavfl.common.scenario import load_scenario
from uavfl.common.truth import truth_grid
from uavfl.planner.core import Planner
from uavfl.planner.outage_map import build_map
from uavfl.study import emulate
from uavfl.study.methods import CONFIDENCES, PlannerSet
from uavfl.study.pairs import SLACK, slack_pairs, truth_components
from uavfl.study.tradeoff import safety_tradeoff

REPO = Path(__file__).resolve().parents[2]
BIAS = 0.1  # the test model is this much too optimistic everywhere (more than the slack)
P0S = (0.35, 0.4)


@pytest.fixture(scope="module")
def world():  # type: ignore[no-untyped-def]
    scn = load_scenario(None)
    truth = truth_grid(scn, n=40, draws=400)
    return scn, truth


@pytest.fixture(scope="module")
def biased(world):  # type: ignore[no-untyped-def]
    """A 'learned' map = truth - BIAS (too optimistic), its calibration from held-out draws of
    the real channel at 200,000 random positions, and the planners of both."""
    scn, truth = world
    interp = RegularGridInterpolator(
        (truth.ys, truth.xs), truth.outage, bounds_error=False, fill_value=None
    )

    def fn(xy: np.ndarray) -> np.ndarray:
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.clip(interp(pts[:, ::-1]) - BIAS, 0.0, 1.0)

    rng = np.random.default_rng(7)
    xy = rng.uniform(0, [scn.width_m, scn.length_m], size=(200_000, 2))
    outage = 1 - sample_labels(scn, xy, rng)
    grid = AnchorGrid(scn.width_m, scn.length_m, 200.0)
    cal = calibration_from_sums(
        residual_sums(xy, outage, fn(xy), grid, 500.0), grid, 500.0, len(xy), 1
    )
    omap = build_map(fn, scn.width_m, scn.length_m, 100.0)
    return PlannerSet(Planner(omap, scn.step_m), cal, scn.step_m)


def test_slack_pairs_are_feasible_in_truth_with_slack(world) -> None:  # type: ignore[no-untyped-def]
    scn, truth = world
    for p0 in P0S:
        pairs = slack_pairs(truth, p0, 40, np.random.default_rng(1))
        assert len(pairs) == 40
        lab, _ = truth_components(truth, p0 - SLACK)
        far = 0
        for a, b in pairs:
            ia = (int(np.searchsorted(truth.ys, a[1])), int(np.searchsorted(truth.xs, a[0])))
            ib = (int(np.searchsorted(truth.ys, b[1])), int(np.searchsorted(truth.xs, b[0])))
            assert truth.outage[ia] <= p0 - SLACK and truth.outage[ib] <= p0 - SLACK
            assert lab[ia] == lab[ib] != 0, (a, b)
            # >= 2 km apart where the region allows, else at least half the region's diameter
            iy, ix = np.nonzero(lab == lab[ia])
            pts = np.column_stack([truth.xs[ix], truth.ys[iy]])
            diameter = max(float(np.max(np.hypot(*(pts - q).T))) for q in pts)
            d = math.dist(a, b)
            assert d >= 2000.0 or (diameter < 2000.0 and d >= 0.5 * diameter), (p0, a, b)
            far += d >= 2000.0
        assert far > 0, f"P0 = {p0}: no pair 2 km apart"
    # The same seed gives the same pairs; another seed others.
    one = slack_pairs(truth, 0.4, 10, np.random.default_rng(3))
    assert one == slack_pairs(truth, 0.4, 10, np.random.default_rng(3))
    assert one != slack_pairs(truth, 0.4, 10, np.random.default_rng(4))
    assert slack_pairs(truth, 0.01, 5, np.random.default_rng(0)) == []  # nothing below 0


def test_tradeoff_table_is_consistent_and_the_bound_is_safer(world, biased) -> None:  # type: ignore[no-untyped-def]
    scn, truth = world
    res = safety_tradeoff(
        biased, scn, truth, P0S, 8, 0, 1, CONFIDENCES, (0.05, 0.1, 0.15), draws=300, budget_s=2.0
    )
    assert not res.truncated
    labels = [r.method.label for r in res.rows if r.p0 == P0S[0]]
    assert labels[0] == "no margin (paper)" and labels[1].startswith("fixed margin")
    assert labels[2:] == [f"bound c = {c:g}" for c in CONFIDENCES]
    assert set(res.chosen_margin) == set(P0S)
    for r in res.rows:
        assert r.pairs == res.pair_counts[r.p0] == 8
        assert 0 <= r.planned <= r.pairs
        assert sum(r.failures.values()) == r.pairs - r.planned
        assert r.common <= r.planned
        if r.planned:
            f0, f2, f5 = r.frac_over
            assert 0.0 <= f5 <= f2 <= f0 <= 1.0
            assert 0.0 <= r.paths_over_002 <= 1.0
            assert r.waypoints >= 2 * r.planned
            assert r.expected_outage_s >= 0 and r.true_outage_s >= 0
        if r.common:
            assert 0.9 < r.length_ratio < 3.0
    hurt = 0
    for p0 in P0S:
        rows = {r.method.label: r for r in res.rows if r.p0 == p0}
        base = rows["no margin (paper)"]
        assert base.planned > 0
        hurt += base.frac_over[0] > 0.02  # the optimistic map cuts through true outage
        exact = ("start_in_outage", "goal_in_outage", "infeasible")
        refused = [
            sum(rows[f"bound c = {c:g}"].failures.get(k, 0) for k in exact) for c in CONFIDENCES
        ]
        assert refused == sorted(refused), refused  # a higher confidence refuses a superset
        for c in CONFIDENCES:
            b = rows[f"bound c = {c:g}"]
            if b.planned:  # never less safe than no margin on the same pairs
                assert b.frac_over[0] <= base.frac_over[0], (p0, c)
                assert b.frac_over[1] <= base.frac_over[1], (p0, c)
        # the bias is constant here, as the calibration assumes: at 0.95 it keeps the promise
        assert rows["bound c = 0.95"].planned > 0
        assert rows["bound c = 0.95"].frac_over[0] <= 0.05, p0
    assert hurt >= 1


def test_emulated_calibration_is_the_uavs_evaluate_step(tmp_path: Path) -> None:
    """In-process FL keeps the same held-out logs as the federation's UAVs and calibrates from
    them; a run without held-out data is an error that names the run-config key."""
    from dataclasses import replace

    from uavfl.client.holdout import committed_holdout
    from uavfl.common.errors import DataLogError
    from uavfl.common.runconfig import RunSettings

    scn = load_scenario(None)
    rs = RunSettings(num_uavs=2, num_server_rounds=2, local_steps=2, measurements_per_round=300)
    tr = emulate.federated(scn, rs, tmp_path / "on")
    dirs = emulate.uav_dirs(tmp_path / "on", 2)
    held = [committed_holdout(d, None)[0] for d in dirs]
    assert [len(h) for h in held] == [2 * 300 // rs.holdout_every] * 2
    assert tr.calibration is not None and tr.calibration.count == sum(len(h) for h in held)
    again = emulate.calibrate(scn, rs, tr.spec, tr.weights, dirs, 2)
    # the default held-out report is RSRP: the conformal bound's residual counts
    np.testing.assert_allclose(
        again.to_tensors()["calibration.residual_counts"],
        tr.calibration.to_tensors()["calibration.residual_counts"],
    )
    kernel = replace(rs, holdout_report="link")  # bits only: the kernel bound's sums
    tk = emulate.federated(scn, kernel, tmp_path / "kernel")
    again_k = emulate.calibrate(
        scn, kernel, tk.spec, tk.weights, emulate.uav_dirs(tmp_path / "kernel", 2), 2
    )
    np.testing.assert_allclose(again_k.sums["weight"], tk.calibration.sums["weight"])
    off = replace(rs, holdout_every=0)
    tr_off = emulate.federated(scn, off, tmp_path / "off")
    assert tr_off.calibration is None
    with pytest.raises(DataLogError, match="holdout-every"):
        emulate.calibrate(
            scn, off, tr_off.spec, tr_off.weights, emulate.uav_dirs(tmp_path / "off", 2), 2
        )


def _tiny_run(root: Path) -> Path:
    """A tiny federation (in-process), written as a training output folder."""
    from uavfl.common.modelfile import ModelMeta, save_model
    from uavfl.common.runconfig import RunSettings

    rs = RunSettings(
        num_uavs=2,
        num_server_rounds=3,
        local_steps=5,
        measurements_per_round=400,
        out_dir=str(root),
        eval_grid=10,
        eval_draws=50,
    )
    scn = load_scenario(None)
    tr = emulate.federated(scn, rs, root)
    assert tr.calibration is not None
    # every 5th of the 2 x 3 x 400 flown positions is held out
    assert tr.calibration.count == 2 * (3 * 400 // rs.holdout_every)
    save_model(
        root / "global_model.safetensors",
        tr.weights,
        ModelMeta(rs.num_server_rounds, scn.name, scn.sha256, tr.spec),
    )
    (root / "run.json").write_text(
        json.dumps(
            {
                "run_config": rs.to_run_config(),
                "scenario": scn.to_dict(),
                "scenario_sha256": scn.sha256,
            }
        )
    )
    return root


def test_bench_prints_the_table_and_verdicts(tmp_path: Path) -> None:
    run = _tiny_run(tmp_path / "run")
    cmd = [
        sys.executable,
        "-m",
        "bench.safety",
        "--run",
        str(run),
        "--p0",
        "0.4",
        "--pairs",
        "3",
        "--margins",
        "0.05",
        "--raster",
        "100",
        "--draws",
        "200",
        "--truth-grid",
        "40",
        "--truth-draws",
        "300",
        "--max-minutes",
        "8",
    ]
    res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert res.returncode in (0, 1), res.stderr[-3000:]
    out = res.stdout
    assert "calibration recomputed from the UAVs' held-out logs" in out  # the file has none
    for col in (
        "planned %",
        "% > P0",
        "% > P0+0.02",
        "median length / no margin",
        "median E[outage time] s",
    ):
        assert col in out
    for label in (
        "no margin (paper)",
        "fixed margin",
        "bound c = 0.9 ",
        "bound c = 0.95",
        "bound c = 0.99",
    ):
        assert label in out
    verdict_lines = [ln for ln in out.splitlines() if ln.startswith(("PASS", "FAIL"))]
    assert len(verdict_lines) == 5  # 4 targets at P0 = 0.4, and the overall line
    assert ("PASS  every target" in out) == (res.returncode == 0)
    assert "load average" in out
    bad = subprocess.run(
        [*cmd[:4], str(tmp_path / "nothing")], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert bad.returncode == 2 and "bench.safety: error:" in bad.stderr
