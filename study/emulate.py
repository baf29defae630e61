"""Algorithm 1 and its baselines in one process (FL, centralised, local-only); calibration."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavfl.client.trainer import Trainer
from uavfl.client.uav import UAV
from uavfl.common.calibration import AnchorGrid, Calibration, add_sums, calibration_from_sums
from uavfl.common.model import ModelSpec, build_model, get_weights
from uavfl.common.runconfig import RoundConfig, RunSettings
from uavfl.common.scenario import Scenario

Weights = dict[str, np.ndarray]


@dataclass
class Trained:
    """Final weights and the per-round (example-weighted) training loss."""

    spec: ModelSpec
    weights: Weights
    losses: list[float]
    calibration: Calibration | None = None


def _uavs(scn: Scenario, rs: RunSettings, root: Path, trainer: Trainer) -> list[UAV]:
    """The federation's UAVs, rebuilt in this process."""
    # Same (seed, uav_id, num_uavs) as the federation's UAVs: the same flights, fading draws
    # and mini-batch streams.
    return [
        UAV(scn, i, rs.num_uavs, root / f"uav-{i:02d}", rs.seed, trainer)
        for i in range(rs.num_uavs)
    ]


def model_spec(scn: Scenario, rs: RunSettings) -> ModelSpec:
    """The model architecture (and input encoding) every run with these settings trains."""
    return RoundConfig.build(rs, scn.width_m, scn.length_m, 1).spec


def initial_model(scn: Scenario, rs: RunSettings) -> tuple[RoundConfig, Weights]:
    """Round 1's config and the initial weights, seeded as the ServerApp seeds them."""
    rc = RoundConfig.build(rs, scn.width_m, scn.length_m, 1)
    return rc, get_weights(build_model(rc.spec, init_seed=rs.seed))


def federated(
    scn: Scenario,
    rs: RunSettings,
    root: Path,
    on_round: Callable[[int], None] | None = None,
) -> Trained:
    """FedAvg exactly as the ServerApp does it (m_u / M weights), without Flower."""
    trainer = Trainer()
    uavs = _uavs(scn, rs, root, trainer)
    rc, w = initial_model(scn, rs)
    losses: list[float] = []
    for r in range(1, rs.num_server_rounds + 1):
        rc = RoundConfig.build(rs, scn.width_m, scn.length_m, r)
        res = [
            u.train_round(rc.spec, w, rc.train, rc.measurements_per_round, r, rs.holdout_every)
            for u in uavs
        ]
        m = np.array([x.num_examples for x in res], dtype=np.float64)
        frac = m / m.sum()
        w = {
            k: np.sum([f * x.weights[k] for f, x in zip(frac, res, strict=True)], axis=0).astype(
                np.float32
            )
            for k in w
        }
        losses.append(float(np.dot(frac, [x.train_loss for x in res])))
        if on_round:
            on_round(r)
    cal = None
    if rs.holdout_every > 0:
        dirs = [u.log.folder for u in uavs]
        cal = calibrate(scn, rs, rc.spec, w, dirs, rs.num_server_rounds, trainer)
    return Trained(rc.spec, w, losses, cal)


def centralised(
    scn: Scenario,
    rs: RunSettings,
    root: Path,
    on_round: Callable[[int], None] | None = None,
) -> Trained:
    """All UAVs' data pooled at one place, H steps per round on the pool (R x H steps in all)."""
    trainer = Trainer()
    uavs = _uavs(scn, rs, root, trainer)
    rc, w = initial_model(scn, rs)
    rng = np.random.default_rng([rs.seed, 0xCE17])
    losses: list[float] = []
    for r in range(1, rs.num_server_rounds + 1):
        rc = RoundConfig.build(rs, scn.width_m, scn.length_m, r)
        for u in uavs:
            u.measure(rc.measurements_per_round)
        xy = np.concatenate([u.log.xy for u in uavs])
        labels = np.concatenate([u.log.labels for u in uavs])
        w, loss = trainer.train(rc.spec, w, xy, labels, rc.train, rng)
        losses.append(loss)
        if on_round:
            on_round(r)
    return Trained(rc.spec, w, losses)


def local_only(
    scn: Scenario,
    rs: RunSettings,
    root: Path,
    on_round: Callable[[int], None] | None = None,
) -> list[Trained]:
    """Each UAV alone on its own data, the same R x H steps, no averaging; one model per UAV."""
    trainer = Trainer()
    uavs = _uavs(scn, rs, root, trainer)
    rc, w0 = initial_model(scn, rs)
    ws = [w0 for _ in uavs]
    losses: list[list[float]] = [[] for _ in uavs]
    for r in range(1, rs.num_server_rounds + 1):
        rc = RoundConfig.build(rs, scn.width_m, scn.length_m, r)
        for i, u in enumerate(uavs):
            res = u.train_round(rc.spec, ws[i], rc.train, rc.measurements_per_round)
            ws[i] = res.weights
            losses[i].append(res.train_loss)
        if on_round:
            on_round(r)
    return [Trained(rc.spec, w, ls) for w, ls in zip(ws, losses, strict=True)]


def calibrate(
    scn: Scenario,
    rs: RunSettings,
    spec: ModelSpec,
    weights: Weights,
    data_dirs: list[Path],
    model_round: int,
    trainer: Trainer | None = None,
) -> Calibration:
    """The global model's Calibration as the federation computes it: every UAV's evaluate step
    (client/holdout.py, on its own held-out log up to `model_round`), the sums added over UAVs."""
    from uavfl.client.holdout import evaluate_holdout
    from uavfl.common.errors import DataLogError

    trainer = trainer or Trainer()
    grid = AnchorGrid(scn.width_m, scn.length_m, rs.calibration_cell)
    parts, count = [], 0
    for d in data_dirs:
        header, sums = evaluate_holdout(
            trainer, spec, weights, d, model_round, grid, rs.calibration_bandwidth
        )
        parts.append(sums["calibration"])
        count += int(header["count"])
    if count == 0:
        raise DataLogError(
            f"no held-out measurements in {data_dirs[0].parent if data_dirs else 'the run'}: "
            "train with the run-config holdout-every > 0"
        )
    return calibration_from_sums(
        add_sums(parts), grid, rs.calibration_bandwidth, count, model_round
    )


def uav_dirs(run_dir: Path, num_uavs: int) -> list[Path]:
    """Every UAV's data folder in a training folder (the Flower runs' OUT/uavs/uav-XX, or this
    module's OUT/uav-XX)."""
    from uavfl.common.errors import DataLogError

    out: list[Path] = []
    for i in range(num_uavs):
        folder = next(
            (
                d
                for d in (run_dir / "uavs" / f"uav-{i:02d}", run_dir / f"uav-{i:02d}")
                if d.is_dir()
            ),
            None,
        )
        if folder is None:
            raise DataLogError(f"{run_dir}: no data log of UAV {i} (uavs/uav-{i:02d})")
        out.append(folder)
    return out
