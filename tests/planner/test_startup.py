"""Start-up: the warm-up compiles what a mode needs, and a mode still compiling in the background
answers correctly (each check in a fresh interpreter, so nothing is compiled beforehand)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.planner.plannertest_support import REPO, TrainedModels

# A 2 km x 2 km map with a disk obstacle (radius 400 m) in the middle, and helpers to check a
# result against it exactly (shared by both scripts).
MAP = """
import math
import numpy as np
import numba
from uavfl.common.errors import PlanFailure
from uavfl.planner import buckets, certificate, connectivity, geometry, graph_search, rrt, tree
from uavfl.planner.core import Planner
from uavfl.planner.outage_map import build_map
from uavfl.planner.rrt import RRTConfig

def fn(xy):
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return np.where(np.hypot(xy[:, 0] - 1000.0, xy[:, 1] - 1000.0) < 400.0, 0.9, 0.1)

OMAP = build_map(fn, 2000.0, 2000.0, 10.0)
START, GOAL = (200.0, 1000.0), (1800.0, 1000.0)  # the straight segment crosses the obstacle

def check(res):
    wp = res.waypoints
    assert res.iterations > 0, "no search ran"
    assert tuple(wp[0]) == START and tuple(wp[-1]) == GOAL
    assert float(np.hypot(*np.diff(wp, axis=0).T).max()) <= 25.0
    assert float(fn(wp).max()) <= 0.5
    assert res.length_m >= math.dist(START, GOAL)

def overloads():
    found = {}
    for m in (buckets, certificate, connectivity, geometry, graph_search, rrt, tree):
        for name, d in vars(m).items():
            if isinstance(d, numba.core.registry.CPUDispatcher):
                found[f"{m.__name__}.{name}"] = len(d.overloads)
    for mode, d in rrt._GROW.items():
        found[f"grow_{mode}"] = len(d.overloads)
    return found
"""


def _run(code: str, cache: Path) -> str:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))  # empty: everything compiles
    r = subprocess.run(
        [sys.executable, "-c", MAP + code],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=REPO,
        env=env,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def test_default_mode_warm_up_leaves_nothing_for_its_requests(tmp_path: Path) -> None:
    # What the service compiles before it says ready: after it, a fast plan that searches and
    # refines, and a refusal with its least P0, compile no kernel (nor a new specialisation).
    code = """
from uavfl.planner.core import warm_up
from uavfl.planner.model_store import FIRST_MODES
assert FIRST_MODES == ("fast",)
warm_up(FIRST_MODES, hop_search=False)
before = overloads()
pl = Planner(OMAP, 25.0)
for seed in (0, 1):
    check(pl.plan(START, GOAL, 0.5, mode="fast", seed=seed, budget_s=600.0))
try:  # below every cell's outage: refused, with the least P0 (the certificate's search)
    pl.plan(START, GOAL, 0.05, mode="fast")
    raise AssertionError("planned below every outage")
except PlanFailure as err:
    assert err.reason == "start_in_outage" and err.min_feasible_p0 is not None, err
    assert 0.1 <= err.min_feasible_p0 < 0.9, err.min_feasible_p0  # around the obstacle
after = overloads()
assert after == before, {k: (before.get(k), n) for k, n in after.items() if before.get(k) != n}
assert not rrt._GROW["paper"].signatures, "paper mode belongs to the background stage"
print("ok")
"""
    assert _run(code, tmp_path / "numba").strip() == "ok"


def test_model_goes_live_before_the_other_modes_compile_and_they_still_answer(
    trained: TrainedModels, tmp_path: Path
) -> None:
    # The service's warm-up on an empty kernel cache: the model goes live once the default
    # mode's kernels are compiled; a paper-mode plan asked right then waits for its kernels
    # (compiling in the background) and is the same verified path as one asked afterwards.
    code = f"""
import time
from uavfl.planner.model_store import ModelStore

store = ModelStore({str(trained.round1)!r}, raster_m=100.0, step_m=25.0)
store.start(poll_s=3600.0, warm=True)
deadline = time.monotonic() + 600
while store.current() is None:
    assert time.monotonic() < deadline, store.status_message()
    time.sleep(0.05)
assert rrt._GROW["fast"].signatures, "the model went live before the fast kernels were ready"
pl = Planner(OMAP, 25.0, cfg=RRTConfig(paper_max_iterations=20000))
first = pl.plan(START, GOAL, 0.5, mode="paper", seed=3, budget_s=600.0)
check(first)
check(pl.plan(START, GOAL, 0.5, mode="fast", seed=3, budget_s=600.0))
while store.compiling:
    assert time.monotonic() < deadline, "the background compilation did not finish"
    time.sleep(0.1)
assert "compiling" not in store.status_message()
assert rrt._GROW["paper"].signatures and graph_search._astar.signatures
again = pl.plan(START, GOAL, 0.5, mode="paper", seed=3, budget_s=600.0)
assert np.array_equal(again.waypoints, first.waypoints)
store.stop()
print("ok")
"""
    assert _run(code, tmp_path / "numba").strip().endswith("ok")
