"""Scenario.sha256 holds every input the world is built from (and the embedded hashes stay)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from uavfl.common import largescale
from uavfl.common.channel import k_factor, mean_rx_power
from uavfl.common.scenario import Scenario, Shadowing, load_scenario

# Committed docs, figures, model files and caches name these: they must not move.
EMBEDDED_SHA = {
    "paper-18": "f7323f1c8ddf39ae44739a33a2d8a4ad4d8e32a9fe22eda7ed6102b821df8603",
    "uma-av-18": "7ec48ae4461d9fed36cd621c5c0b982555b0ac69b15a5cdb5eaf344999f6dd31",
    "city-18": "e0dfb88b9e29e892a09a95c8439e7fc2a1986c2c2cecf5328104ed2e92e7fd0e",
}
PTS = np.random.default_rng(4).uniform(0, 10_000, size=(200, 2))


@pytest.mark.parametrize("name", sorted(EMBEDDED_SHA))
def test_embedded_hashes_are_unchanged(name: str) -> None:
    assert load_scenario(name).sha256 == EMBEDDED_SHA[name]


def test_uma_av_without_shadowing_hashes_its_los_state_seed_and_distance() -> None:
    base = load_scenario("uma-av-18")
    one = replace(base, shadowing=Shadowing(enabled=False, seed=1))
    two = replace(base, shadowing=Shadowing(enabled=False, seed=2))
    far = replace(base, shadowing=Shadowing(enabled=False, seed=1, los_state_decorrelation_m=80))
    assert len({one.sha256, two.sha256, far.sha256}) == 3
    # one process, no cache clearing: each gets its own LoS-state map
    states = [largescale.los_state(s, PTS) for s in (one, two, far)]
    assert not np.array_equal(states[0], states[1])
    assert not np.array_equal(states[0], states[2])
    # and the same inputs still give the same hash and map
    again = replace(base, shadowing=Shadowing(enabled=False, seed=1))
    assert again.sha256 == one.sha256
    assert np.array_equal(largescale.los_state(again, PTS), states[0])


def _world(scn: Scenario) -> tuple[np.ndarray, np.ndarray]:
    largescale._WORLDS.clear()  # rebuilt from the scenario, not looked up by its hash
    return mean_rx_power(scn, PTS), k_factor(scn, PTS)


def _variants(base: Scenario) -> list[Scenario]:
    out = []
    for enabled in (True, False):
        for sh in (
            Shadowing(enabled=enabled),
            Shadowing(enabled=enabled, seed=3),
            Shadowing(enabled=enabled, los_decorrelation_m=20.0),
            Shadowing(enabled=enabled, nlos_decorrelation_m=90.0),
            Shadowing(enabled=enabled, los_state_decorrelation_m=80.0),
        ):
            for fading in ({}, {"fading": "rician"}, {"fading": "rician", "rician_k_db": 15.0}):
                out.append(replace(base, shadowing=sh, **fading))  # type: ignore[arg-type]
    out.append(replace(base, fading="rician", rician_k_sigma_db=0.0))
    out.append(replace(base, rician_k_db=15.0))  # unused with Rayleigh
    return out


@pytest.mark.parametrize(("name", "hashes"), [("paper-18", 4), ("uma-av-18", 26), ("city-18", 20)])
def test_equal_hash_means_equal_world(name: str, hashes: int) -> None:
    """Over a sweep of the world's options (shadowing on and off, its seed and distances, the
    fading and K): scenarios that share a hash have one world (mean powers and K factors)."""
    seen: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for scn in _variants(load_scenario(name)):
        got = _world(scn)
        want = seen.setdefault(scn.sha256, got)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]), scn
    assert len(seen) == hashes  # the sweep is not degenerate: its options do reach the hash
    largescale._WORLDS.clear()
