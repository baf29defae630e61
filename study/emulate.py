"""Algorithm 1 and its baselines in one process: FL, centralised (pooled), local-only."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavfl.client.trainer import Trainer
from uavfl.client.uav import UAV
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
        res = [u.train_round(rc.spec, w, rc.train, rc.measurements_per_round) for u in uavs]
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
    return Trained(rc.spec, w, losses)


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
