"""Flights: speed bound, mission areas, determinism, pause/resume."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uavfl.common.flight import Flight, mission_areas
from uavfl.common.scenario import load_scenario


@pytest.mark.parametrize("num_uavs", [1, 2, 3, 7, 10, 20])
def test_mission_areas_tile_the_area(num_uavs: int) -> None:
    scn = load_scenario()
    cells = mission_areas(scn, num_uavs)
    assert len(cells) == num_uavs
    total = sum((c.x1 - c.x0) * (c.y1 - c.y0) for c in cells)
    assert total == pytest.approx(scn.width_m * scn.length_m)
    pts = np.random.default_rng(0).uniform(0, 10_000, size=(2000, 2))
    owners = np.sum([c.contains(pts, tol=0) for c in cells], axis=0)
    assert np.all(owners >= 1)


def test_flight_respects_speed_and_stays_in_its_area() -> None:
    scn = load_scenario()
    for uav in range(10):
        f = Flight.start(scn, uav, 10, seed=3)
        xy = f.fly(3000)
        steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        assert steps.max() <= scn.v_max_mps * scn.delta_s + 1e-9
        assert np.all(f.area.contains(xy))
        assert steps.mean() > 0.9 * scn.step_m  # it flies, mostly at full speed


def test_flight_is_deterministic_and_resumable() -> None:
    scn = load_scenario()
    a = Flight.start(scn, 2, 10, seed=5).fly(400)
    b = Flight.start(scn, 2, 10, seed=5)
    first = b.fly(150)
    state = json.loads(json.dumps(b.state()))
    rest = Flight.from_state(scn, state).fly(250)
    assert np.array_equal(a, np.vstack([first, rest]))
    assert not np.array_equal(a, Flight.start(scn, 2, 10, seed=6).fly(400))


def test_bad_uav_id() -> None:
    with pytest.raises(ValueError):
        Flight.start(load_scenario(), 10, 10, seed=0)


def _reference_fly(f: Flight, n: int) -> np.ndarray:
    """The flight as a plain Python loop (what the compiled kernel replaced)."""
    step = f.scn.step_m
    out = np.empty((n, 2))
    for i in range(n):
        out[i] = f.pos
        d = f.target - f.pos
        dist = float(np.hypot(d[0], d[1]))
        if dist <= step:
            f.pos = f.target
            f.target = f._random_point()
        else:
            f.pos = f.pos + d * (step / dist)
    f.count += n
    return out


@pytest.mark.parametrize("scenario", [None, "city-18"])
def test_the_compiled_flight_is_the_python_loop_bit_for_bit(scenario: str | None) -> None:
    scn = load_scenario(scenario)
    for uav in (0, 7):
        fast, slow = Flight.start(scn, uav, 10, 3), Flight.start(scn, uav, 10, 3)
        for n in (1, 2, 499, 8000, 5):  # legs cut at every kind of boundary
            assert np.array_equal(fast.fly(n), _reference_fly(slow, n))
        assert json.dumps(fast.state()) == json.dumps(slow.state())
