"""Ground-truth outage maps on a regular grid (Monte Carlo over fading), cached on disk.

On every world (paper, 3GPP UMa-AV, city) the large-scale effects (LoS state, shadowing, antenna
gains) are frozen functions of the scenario and only the fast fading is averaged over, so the
cache key, the scenario's sha256 and the version of the code that builds its world
(largescale.world_key: a cache made before the exact city ray test is not served after
it), pins the whole world.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavfl.common.channel import outage_monte_carlo
from uavfl.common.env import cache_dir
from uavfl.common.files import atomic_write_bytes
from uavfl.common.largescale import world_key
from uavfl.common.scenario import Scenario


@dataclass(frozen=True)
class TruthGrid:
    """Cell-centred grid: xs (nx,), ys (ny,), outage (ny, nx), stderr (ny, nx)."""

    xs: np.ndarray
    ys: np.ndarray
    outage: np.ndarray
    stderr: np.ndarray

    @property
    def points(self) -> np.ndarray:
        gx, gy = np.meshgrid(self.xs, self.ys)
        return np.column_stack([gx.ravel(), gy.ravel()])


def grid_axes(scn: Scenario, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n x n cell centres covering the area."""
    xs = (np.arange(n) + 0.5) * scn.width_m / n
    ys = (np.arange(n) + 0.5) * scn.length_m / n
    return xs, ys


def compute_truth_grid(
    scn: Scenario, n: int = 100, draws: int = 2000, seed: int = 12345
) -> TruthGrid:
    """Monte Carlo outage on the n x n grid (no cache): draws fading draws per point."""
    xs, ys = grid_axes(scn, n)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    out, se = outage_monte_carlo(scn, pts, draws=draws, rng=np.random.default_rng(seed))
    return TruthGrid(xs, ys, out.reshape(n, n), se.reshape(n, n))


def truth_path(scn: Scenario, n: int = 100, draws: int = 2000, seed: int = 12345) -> Path:
    """The cache file of a truth grid: scenario hash, world-code version (from 2 on), grid."""
    key = world_key(scn)  # version 1 files keep their names: they are still right
    return cache_dir() / f"truth-{key[:16]}{key[64:]}-n{n}-d{draws}-s{seed}.npz"


def truth_grid(scn: Scenario, n: int = 100, draws: int = 2000, seed: int = 12345) -> TruthGrid:
    """The ground-truth outage on an n x n grid; deterministic, cached by scenario hash and
    world-code version (truth_path)."""
    path = truth_path(scn, n, draws, seed)
    if path.is_file():
        try:
            with np.load(path) as z:
                return TruthGrid(z["xs"], z["ys"], z["outage"], z["stderr"])
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)  # a damaged cache is recomputed, never trusted
    grid = compute_truth_grid(scn, n, draws, seed)
    buf = io.BytesIO()
    np.savez(buf, xs=grid.xs, ys=grid.ys, outage=grid.outage, stderr=grid.stderr)
    with contextlib.suppress(OSError):  # a read-only cache only costs time
        atomic_write_bytes(path, buf.getvalue())
    return grid


NEAR_GBS_M = 500.0  # "near a GBS": horizontal distance at most this


def near_gbs_mask(
    gbs_xy: np.ndarray, points: np.ndarray, radius_m: float = NEAR_GBS_M
) -> np.ndarray:
    """True for points within radius_m (horizontally) of at least one of the GBSs (J, 2)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    gbs = np.asarray(gbs_xy, dtype=np.float64).reshape(-1, 2)
    d2 = ((pts[:, None, :] - gbs[None, :, :]) ** 2).sum(axis=-1)
    return np.asarray(d2.min(axis=1) <= radius_m**2)


def map_errors(
    pred: np.ndarray, truth: np.ndarray, near: np.ndarray | None = None
) -> dict[str, float]:
    """Accuracy of a predicted outage map against the truth: MAE, max error, Brier, CE.

    With a mask `near` (e.g. near_gbs_mask), also the MAE over those points ("mae_near_gbs").
    """
    p = np.clip(np.asarray(pred, dtype=np.float64).ravel(), 1e-7, 1 - 1e-7)
    t = np.asarray(truth, dtype=np.float64).ravel()
    extra = {}
    if near is not None and np.any(near):
        extra["mae_near_gbs"] = float(np.mean(np.abs(p - t)[np.asarray(near).ravel()]))
    return {
        "mae": float(np.mean(np.abs(p - t))),
        "max_err": float(np.max(np.abs(p - t))),
        **extra,
        # Expected Brier score and cross-entropy of a one-draw label with P(outage) = t.
        "brier": float(np.mean(t * (1 - p) ** 2 + (1 - t) * p**2)),
        "cross_entropy": float(np.mean(-(t * np.log(p) + (1 - t) * np.log(1 - p)))),
    }
