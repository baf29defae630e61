"""Algorithm 1 and its baselines in one process (FL, centralised, local-only); calibration."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavfl.client.trainer import Trainer
from uavfl.client.uav import UAV
from uavfl.common.calibration import (
    DEFAULT_BANDWIDTH_M,
    AnchorGrid,
    Calibration,
    add_sums,
    calibration_from_sums,
    residual_sums,
)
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
    cal = calibrate(scn, rc.spec, w, [u.log.xy for u in uavs], rs.seed, rs.num_server_rounds)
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


# The federation's held-out rule (client/holdout.py on the `calib` branch, run config
# `holdout-every`): at every k-th position of the flight (flight indices k-1, 2k-1, ...) the
# UAV reports its link a second time, an independent fading draw from its own stream
# (seed, uav_id, 0xCA1); those labels never enter training, and only the kernel sums of
# (label - prediction) leave the UAV. Kept identical here until the UAV's held-out log lands.
HOLDOUT_EVERY = 5
HOLDOUT_STREAM = 0xCA1


def holdout_draws(
    scn: Scenario, uav_id: int, seed: int, flown: np.ndarray, every: int = HOLDOUT_EVERY
) -> tuple[np.ndarray, np.ndarray]:
    """One UAV's held-out measurements over its whole flight: (positions, outage 0/1).

    `flown` is every position the UAV flew, in order (its data log). The draws come from their
    own stream, in flight order, so they neither disturb nor depend on the training labels.
    """
    from uavfl.common.channel import sample_labels

    if every < 1:
        raise ValueError("the held-out rule needs every >= 1")
    xy = np.asarray(flown, dtype=np.float64).reshape(-1, 2)[every - 1 :: every]
    rng = np.random.default_rng([seed, uav_id, HOLDOUT_STREAM])
    connected = sample_labels(scn, xy, rng) if len(xy) else np.empty(0, dtype=np.int64)
    return xy, 1 - connected


def calibrate(
    scn: Scenario,
    spec: ModelSpec,
    weights: Weights,
    flown: list[np.ndarray],
    seed: int,
    model_round: int,
    every: int = HOLDOUT_EVERY,
    grid: AnchorGrid | None = None,
    bandwidth_m: float = DEFAULT_BANDWIDTH_M,
) -> Calibration:
    """The global model's Calibration as the federation computes it: per UAV u (flown[u] its
    positions) the kernel sums of its held-out residuals under this model, added over UAVs."""
    from uavfl.common.model import predict_outage, set_weights

    model = build_model(spec)
    set_weights(model, weights)
    grid = grid or AnchorGrid(scn.width_m, scn.length_m)
    parts, count = [], 0
    for uav_id, xy_flown in enumerate(flown):
        xy, outage = holdout_draws(scn, uav_id, seed, xy_flown, every)
        parts.append(residual_sums(xy, outage, predict_outage(model, xy), grid, bandwidth_m))
        count += len(xy)
    return calibration_from_sums(add_sums(parts), grid, bandwidth_m, count, model_round)


def flown_positions(run_dir: Path, num_uavs: int) -> list[np.ndarray]:
    """Every UAV's flown positions, read from its data log in a training folder (the Flower
    runs' OUT/uavs/uav-XX, or this module's OUT/uav-XX)."""
    import json

    from uavfl.client.dataset import DataLog
    from uavfl.common.errors import DataLogError

    out: list[np.ndarray] = []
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
        try:
            identity = json.loads((folder / "state.json").read_text())["identity"]
        except (OSError, ValueError, KeyError) as err:
            raise DataLogError(f"{folder}/state.json: unreadable ({err})") from None
        out.append(np.array(DataLog(folder, identity).xy, dtype=np.float64))
    return out
