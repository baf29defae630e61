"""Planner fixtures: small trained models (fitted centrally), synthetic maps with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from bench.oracles import disks_outage_fn, train_model
from tests.planner.plannertest_support import TrainedModels, calibrate_model, derive_model
from uavfl.planner.outage_map import OutageMap, build_map


@pytest.fixture(scope="session")
def trained(tmp_path_factory: pytest.TempPathFactory) -> TrainedModels:
    d = tmp_path_factory.mktemp("trained")
    r1, r2 = d / "round-0001.safetensors", d / "round-0002.safetensors"
    bare = d / "uncalibrated" / "round-0001.safetensors"
    bare.parent.mkdir()
    train_model(bare, round_=1, steps=150, seed=0)
    calibrate_model(bare, r1)
    derive_model(r1, r2, round_=2, outage_logit_shift=0.4)
    return TrainedModels(r1, r2, bare)


@pytest.fixture(scope="session")
def disk_map() -> OutageMap:
    """2 km x 1 km: two disks joined by a corridor, a separate island, outage elsewhere."""
    disks = [(300.0, 500.0, 250.0), (1100.0, 500.0, 300.0), (1700.0, 500.0, 120.0)]
    fn = disks_outage_fn(disks)
    corridor_fn = _with_corridor(fn, y0=470.0, y1=530.0, x0=300.0, x1=1100.0)
    return build_map(corridor_fn, 2000.0, 1000.0, 10.0)


def _with_corridor(fn, y0: float, y1: float, x0: float, x1: float):  # type: ignore[no-untyped-def]
    def g(xy: np.ndarray) -> np.ndarray:
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        out = fn(pts)
        inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
        return np.where(inside, 0.1, out)

    return g


@pytest.fixture(scope="session")
def obstacle_map() -> OutageMap:
    """2 km x 2 km, connected everywhere except one disk obstacle of radius 400 m at the centre."""
    return build_map(
        disks_outage_fn([(1000.0, 1000.0, 400.0)], inside=0.9, outside=0.1), 2000.0, 2000.0, 10.0
    )
