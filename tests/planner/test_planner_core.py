"""The planner on synthetic maps with known answers: constraints, optimum, infeasibility, seeds."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from bench.oracles import reference_path
from uavfl.planner.core import PlanFailure, Planner
from uavfl.planner.geometry import path_length
from uavfl.planner.outage_map import OutageMap
from uavfl.planner.rrt import RRTConfig

STEP = 25.0
# Small paper-mode cap so the literal algorithm stays quick in tests (it is slow by design).
PAPER_CFG = RRTConfig(paper_max_iterations=60_000)


def _assert_valid(res, omap: OutageMap, start, goal, p0: float) -> None:  # type: ignore[no-untyped-def]
    wp = res.waypoints
    assert wp[0].tolist() == list(start) and wp[-1].tolist() == list(goal)
    steps = np.hypot(*np.diff(wp, axis=0).T)
    assert steps.max() <= STEP and res.max_step_m == pytest.approx(steps.max())
    # Independent of the planner's own check: evaluate the map's function afresh.
    out = omap.fn(wp)
    assert np.all(out <= p0) and np.allclose(out, res.outage)
    assert res.length_m == pytest.approx(steps.sum())
    assert np.all(omap.contains(wp))


def test_fast_around_a_disk_matches_the_analytic_optimum(obstacle_map: OutageMap) -> None:
    start, goal = (200.0, 1000.0), (1800.0, 1000.0)
    # Tangent - arc - tangent around a disk of radius 400 seen from 800 m on either side.
    r, d = 400.0, 800.0
    analytic = 2 * math.sqrt(d * d - r * r) + r * (math.pi - 2 * math.acos(r / d))
    pl = Planner(obstacle_map, STEP)
    ref = reference_path(obstacle_map.free_mask(0.5), pl.cell, start, goal)
    assert ref is not None
    ref_len = path_length(ref)
    res = pl.plan(start, goal, 0.5, mode="fast", seed=0, budget_s=10.0)
    _assert_valid(res, obstacle_map, start, goal, 0.5)
    # The raster obstacle is up to a cell larger than the disk; waypoint chords may clip it a hair.
    assert analytic * 0.998 <= ref_len <= analytic * 1.02
    assert analytic * 0.998 <= res.length_m <= ref_len * 1.02


def test_fast_is_within_two_percent_of_the_reference_on_the_disk_map(disk_map: OutageMap) -> None:
    pl = Planner(disk_map, STEP)
    start, goal = (150.0, 420.0), (1300.0, 700.0)
    ref = reference_path(disk_map.free_mask(0.5), pl.cell, start, goal)
    assert ref is not None
    for seed in (0, 1):
        res = pl.plan(start, goal, 0.5, mode="fast", seed=seed, budget_s=10.0)
        _assert_valid(res, disk_map, start, goal, 0.5)
        assert res.length_m <= path_length(ref) * 1.02


@pytest.mark.parametrize("mode", ["fast", "paper"])
def test_constraints_hold_on_every_returned_path(disk_map: OutageMap, mode: str) -> None:
    pl = Planner(disk_map, STEP, cfg=PAPER_CFG)
    rng = np.random.default_rng(7)
    free_pts = [
        (x, y)
        for x, y in rng.uniform([0, 0], [2000, 1000], (400, 2))
        if disk_map.fn(np.array([[x, y]]))[0] <= 0.5
    ]
    pairs = [(free_pts[i], free_pts[i + 1]) for i in range(0, 8, 2)]
    done = 0
    for start, goal in pairs:
        try:
            res = pl.plan(start, goal, 0.5, mode=mode, seed=3, budget_s=10.0)
        except PlanFailure as err:
            # Only the island is unreachable on this map, and that is said with its P0.
            assert err.reason == "infeasible" and err.min_feasible_p0 == pytest.approx(0.9)
            continue
        _assert_valid(res, disk_map, start, goal, 0.5)
        done += 1
    assert done >= 2


@pytest.mark.parametrize("mode", ["fast", "paper"])
def test_same_seed_same_path(disk_map: OutageMap, mode: str) -> None:
    pl = Planner(disk_map, STEP, cfg=PAPER_CFG)
    start, goal = (150.0, 500.0), (1250.0, 650.0)
    a = pl.plan(start, goal, 0.5, mode=mode, seed=11, budget_s=30.0)
    b = pl.plan(start, goal, 0.5, mode=mode, seed=11, budget_s=30.0)
    assert np.array_equal(a.waypoints, b.waypoints) and a.iterations == b.iterations
    c = pl.plan(start, goal, 0.5, mode=mode, seed=12, budget_s=30.0)
    _assert_valid(c, disk_map, start, goal, 0.5)
    if mode == "paper":  # the literal tree differs visibly between seeds
        assert not np.array_equal(a.waypoints, c.waypoints)


def test_infeasible_pairs_are_detected_with_their_least_p0(disk_map: OutageMap) -> None:
    pl = Planner(disk_map, STEP)
    with pytest.raises(PlanFailure) as e:
        pl.plan((300.0, 500.0), (1700.0, 500.0), 0.5)  # the island
    assert e.value.reason == "infeasible" and e.value.min_feasible_p0 == pytest.approx(0.9)
    assert "0.9" in e.value.message
    with pytest.raises(PlanFailure) as e:
        pl.plan((300.0, 950.0), (1100.0, 500.0), 0.5)
    assert e.value.reason == "start_in_outage" and e.value.min_feasible_p0 == pytest.approx(0.9)
    with pytest.raises(PlanFailure) as e:
        pl.plan((300.0, 500.0), (1990.0, 10.0), 0.5)
    assert e.value.reason == "goal_in_outage"
    with pytest.raises(PlanFailure) as e:
        pl.plan((300.0, 500.0), (2000.5, 500.0), 0.5)
    assert e.value.reason == "out_of_area" and "goal" in e.value.message
    # At the reported P0 the island pair is plannable, a hair below it is not (exact, no margin).
    res = pl.plan((300.0, 500.0), (1700.0, 500.0), 0.9)
    _assert_valid(res, disk_map, (300.0, 500.0), (1700.0, 500.0), 0.9)
    with pytest.raises(PlanFailure) as e:
        pl.plan((300.0, 500.0), (1700.0, 500.0), 0.9 - 1e-6)
    assert e.value.reason == "infeasible" and e.value.min_feasible_p0 == 0.9


def test_the_certificate_path_answers_where_the_search_finds_none(disk_map: OutageMap) -> None:
    """At exactly the least P0 fast mode returns a path even when its search finds none: the
    certificate (a path at the raster bottleneck, checked through the map's function)."""
    pl = Planner(disk_map, STEP)
    pl._search = lambda *a, **k: (None, 0, False)  # type: ignore[method-assign]
    start, goal = (150.0, 500.0), (1250.0, 650.0)  # through the corridor, not straight
    cert = pl.certificate(start, goal)
    assert cert is not None and cert.p0 == pl.min_feasible_p0(start, goal) < 0.5
    assert float(cert.outage.max()) <= cert.p0
    res = pl.plan(start, goal, cert.p0, seed=0)
    _assert_valid(res, disk_map, start, goal, cert.p0)
    assert "certificate path" in res.notes[-1] and np.array_equal(res.waypoints, cert.waypoints)
    with pytest.raises(PlanFailure) as e:  # and below it, the refusal with the same number
        pl.plan(start, goal, cert.p0 - 1e-6)
    assert e.value.min_feasible_p0 == cert.p0


def _banded_map(wall: slice, wall_outage: float) -> OutageMap:
    """1 km x 500 m, 10 m cells, outage 0.1 except a vertical wall of cells (exact per cell)."""
    ny, nx = 50, 100
    vals = np.full((ny, nx), 0.1)
    vals[:, wall] = wall_outage

    def fn(xy: np.ndarray) -> np.ndarray:
        ix = np.clip((np.asarray(xy)[:, 0] // 10).astype(int), 0, nx - 1)
        return vals[0, ix]

    return OutageMap(1000.0, 500.0, vals, vals, fn)


def test_a_gap_narrower_than_a_step_is_hopped() -> None:
    # One 10 m cell of outage: no straight edge crosses it, but a 20 m hop does.
    omap = _banded_map(slice(50, 51), 0.9)
    pl = Planner(omap, STEP)
    res = pl.plan((100.0, 250.0), (900.0, 250.0), 0.5, seed=0)
    _assert_valid(res, omap, (100.0, 250.0), (900.0, 250.0), 0.5)
    assert res.length_m <= 800.0 * 1.01
    # Three cells (30 m) cannot be hopped: infeasible, feasible from the wall's outage on.
    wide = Planner(_banded_map(slice(50, 53), 0.7), STEP)
    with pytest.raises(PlanFailure) as e:
        wide.plan((100.0, 250.0), (900.0, 250.0), 0.5)
    assert e.value.reason == "infeasible" and e.value.min_feasible_p0 == pytest.approx(0.7)


def test_a_tiny_budget_is_reported_as_exhausted(disk_map: OutageMap) -> None:
    pl = Planner(disk_map, STEP)
    with pytest.raises(PlanFailure) as e:
        pl.plan((150.0, 500.0), (1250.0, 650.0), 0.5, mode="paper", seed=0, budget_s=1e-6)
    assert e.value.reason == "budget_exhausted" and "budget" in e.value.message


def test_paths_pass_the_exact_check_even_where_the_raster_is_wrong() -> None:
    # The raster claims a whole band is connected; the exact function puts thin outage strips in
    # it. Verification must catch every waypoint that lands in a strip and plan around them.
    ny, nx = 40, 100
    vals = np.full((ny, nx), 0.1)

    def fn(xy: np.ndarray) -> np.ndarray:
        x = np.asarray(xy)[:, 0]
        y = np.asarray(xy)[:, 1]
        strip = (np.abs((x % 100.0) - 50.0) < 2.0) & (y < 300.0)
        return np.where(strip, 0.9, 0.1)

    omap = OutageMap(1000.0, 400.0, vals, vals, fn)
    pl = Planner(omap, STEP)
    res = pl.plan((20.0, 100.0), (980.0, 100.0), 0.5, seed=0)
    _assert_valid(res, omap, (20.0, 100.0), (980.0, 100.0), 0.5)


def test_warm_up_compiles_the_service_kernels_and_no_oracle() -> None:
    # In a fresh interpreter (this one has imported bench): what the service runs at start.
    code = (
        "import sys\n"
        "from uavfl.planner import core, rrt\n"
        "core.warm_up()\n"
        "assert all(k.signatures for k in rrt._GROW.values()), 'an RRT* mode was not compiled'\n"
        "from uavfl.planner import geometry\n"
        "assert geometry.shortcut_below.signatures, 'the certificate pull was not compiled'\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('bench', 'tests'))\n"
        "assert not bad, bad\n"
        "import importlib.util\n"
        "assert importlib.util.find_spec('uavfl.planner.reference') is None\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]


def test_the_straight_segment_is_evaluated_only_as_far_as_it_decides(disk_map: OutageMap) -> None:
    """Highest raster cells first, in fixed blocks: a refusal stops after the first block, and
    what it decides (exceeds / reaches / the whole outage) is what the full evaluation says."""
    from uavfl.planner.certificate import STRAIGHT_BLOCKS, STRAIGHT_WHOLE, Straight

    calls: list[int] = []

    def fn(xy: np.ndarray) -> np.ndarray:
        calls.append(len(xy))
        return disk_map.fn(xy)

    counted = OutageMap(disk_map.width_m, disk_map.length_m, disk_map.values, disk_map.upper, fn)
    start, goal = (300.0, 500.0), (1700.0, 500.0)  # across the island's ring of outage
    full = disk_map.exact(Straight(disk_map, start, goal, STEP).wp)
    for level in (0.05, 0.5, float(full.max()), 0.999):
        st = Straight(counted, start, goal, STEP)
        calls.clear()
        assert st.exceeds(level) == bool(np.any(full > level))
        assert st.reaches(level) == bool(np.any(full >= level))
        if level == 0.05:
            assert sum(calls) == STRAIGHT_BLOCKS[0] < len(full)
        np.testing.assert_allclose(st.outage(), full, atol=1e-12)
        assert sum(calls) == len(full)  # every waypoint once
    short = Straight(counted, start, (900.0, 500.0), STEP)  # 600 m: 25 waypoints
    calls.clear()
    short.exceeds(0.0)
    assert calls == [len(short.wp)] and len(short.wp) <= STRAIGHT_WHOLE  # one model call


def test_refusals_name_the_least_of_the_straight_and_the_certificate(disk_map: OutageMap) -> None:
    # The lazily evaluated straight segment and the certificate against the brute force: the
    # whole straight segment's maximum and the certificate's P0, the smaller one.
    pl = Planner(disk_map, STEP)
    rng = np.random.default_rng(5)
    seen = 0
    for a, b in rng.uniform([0, 0], [disk_map.width_m, disk_map.length_m], (30, 2, 2)):
        start, goal = (float(a[0]), float(a[1])), (float(b[0]), float(b[1]))
        mfp = pl.min_feasible_p0(start, goal)
        wp = pl.least_p0.straight(start, goal).wp
        s = float(disk_map.exact(wp).max())
        cert = pl.certificate(start, goal)
        want = min(s, cert.p0) if cert is not None else s
        assert mfp == (pytest.approx(want, abs=1e-12) if want < 1.0 else None)
        if mfp is not None and mfp < s:
            seen += 1
            with pytest.raises(PlanFailure) as e:
                pl.plan(start, goal, mfp - 1e-6)
            assert e.value.min_feasible_p0 == mfp
    assert seen >= 3  # pairs whose least P0 is the certificate's


def test_the_least_p0_stays_exact_where_a_pulled_path_crosses_a_gap_inside_a_cell() -> None:
    """On the bench's union of disks a cell can have its four corners in two disks and the gap
    between them inside: the raster says 0.1, the function 0.9. A certificate pulled across
    such a cell proves far more than the bottleneck, and the search would beat it; the tree
    path's own cells are tried then, so the least P0 reported is still where paths begin."""
    from bench.planner import synthetic

    omap, _ = synthetic(1)
    pl = Planner(omap, STEP)
    a, b = (7506.097010396964, 6651.497350775334), (7907.779894274846, 7618.151559688506)
    mfp = pl.min_feasible_p0(a, b)
    assert mfp is not None and mfp < 0.4
    with pytest.raises(PlanFailure) as e:
        pl.plan(a, b, mfp - 1e-6)
    assert e.value.min_feasible_p0 == mfp
    res = pl.plan(a, b, mfp)
    _assert_valid(res, omap, a, b, mfp)
