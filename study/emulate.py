"""Algorithm 1 and its baselines in one process (FL, centralised, local-only); calibration."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from uavfl.client.trainer import Trainer
from uavfl.client.uav import UAV
from uavfl.common.calibration import AnchorGrid, Calibration, add_sums, calibration_from_sums
from uavfl.common.conformal import ConformalCalibration
from uavfl.common.model import ModelSpec, build_model, get_weights
from uavfl.common.runconfig import RoundConfig, RunSettings
from uavfl.common.scenario import Scenario

Weights = dict[str, np.ndarray]


@dataclass
class Trained:
    """Final weights, the per-round (example-weighted) training loss and wall time."""

    spec: ModelSpec
    weights: Weights
    losses: list[float]
    calibration: Calibration | ConformalCalibration | None = None
    round_s: list[float] = field(default_factory=list)  # measured wall time of each round
    steps: int = 0  # gradient steps (of batch `batch_size`) on one model, in all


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


@dataclass
class ServerStep:
    """Flower 1.42's FedAdam / FedYogi server step on the round's m_u-weighted mean, with its
    defaults (beta_1 0.9, beta_2 0.99, tau 1e-3; FedAdam's learning rate bias-corrected)
    (flwr.serverapp.strategy.FedAdam / FedYogi; tests/bench/test_demo_defaults.py checks FedAdam
    against Flower's own class). The run's `strategy` and `server-lr`, as the ServerApp's."""

    strategy: str
    eta: float
    beta_1: float = 0.9
    beta_2: float = 0.99
    tau: float = 1e-3
    m: Weights = field(default_factory=dict)
    v: Weights = field(default_factory=dict)

    def __call__(self, server_round: int, current: Weights, mean: Weights) -> Weights:
        delta = {k: mean[k] - current[k] for k in current}
        if not self.m:
            self.m = {k: np.zeros_like(d) for k, d in delta.items()}
            self.v = {k: np.zeros_like(d) for k, d in delta.items()}
        self.m = {k: self.beta_1 * self.m[k] + (1 - self.beta_1) * delta[k] for k in delta}
        if self.strategy == "fedyogi":
            self.v = {
                k: self.v[k]
                - (1 - self.beta_2) * delta[k] ** 2 * np.sign(self.v[k] - delta[k] ** 2)
                for k in delta
            }
        else:
            self.v = {k: self.beta_2 * self.v[k] + (1 - self.beta_2) * delta[k] ** 2 for k in delta}
        # FedAdam corrects its moments' bias in the learning rate; FedYogi does not
        eta_norm = (
            self.eta
            * np.sqrt(1 - np.power(self.beta_2, server_round + 1.0))
            / (1 - np.power(self.beta_1, server_round + 1.0))
            if self.strategy == "fedadam"
            else self.eta
        )
        return {
            k: (current[k] + eta_norm * self.m[k] / (np.sqrt(self.v[k]) + self.tau)).astype(
                np.float32
            )
            for k in current
        }


def server_step(rs: RunSettings) -> ServerStep | None:
    """The run's server optimiser, or None for FedAvg (the global model is the mean)."""
    return None if rs.strategy == "fedavg" else ServerStep(rs.strategy, rs.server_lr)


def federated(
    scn: Scenario,
    rs: RunSettings,
    root: Path,
    on_round: Callable[[int], None] | None = None,
    on_weights: Callable[[int, ModelSpec, Weights], None] | None = None,
) -> Trained:
    """The rounds exactly as the ServerApp aggregates them (the m_u / M-weighted mean, then the
    run's strategy: FedAvg, or Flower's FedAdam / FedYogi step), without Flower; `on_weights`
    sees each round's global model (outside the timed round)."""
    trainer = Trainer()
    uavs = _uavs(scn, rs, root, trainer)
    rc, w = initial_model(scn, rs)
    step = server_step(rs)
    losses: list[float] = []
    round_s: list[float] = []
    for r in range(1, rs.num_server_rounds + 1):
        t0 = time.monotonic()
        rc = RoundConfig.build(rs, scn.width_m, scn.length_m, r)
        res = [
            u.train_round(rc.spec, w, rc.train, rc.measurements_per_round, r, rs.holdout_every)
            for u in uavs
        ]
        m = np.array([x.num_examples for x in res], dtype=np.float64)
        frac = m / m.sum()
        mean = {
            k: np.sum([f * x.weights[k] for f, x in zip(frac, res, strict=True)], axis=0).astype(
                np.float32
            )
            for k in w
        }
        w = mean if step is None else step(r, w, mean)
        losses.append(float(np.dot(frac, [x.train_loss for x in res])))
        round_s.append(time.monotonic() - t0)
        if on_weights:
            on_weights(r, rc.spec, w)
        if on_round:
            on_round(r)
    cal = None
    if rs.holdout_every > 0:
        dirs = [u.log.folder for u in uavs]
        cal = calibrate(scn, rs, rc.spec, w, dirs, rs.num_server_rounds, trainer)
    steps = rs.num_uavs * rs.num_server_rounds * rs.local_steps
    return Trained(rc.spec, w, losses, cal, round_s, steps)


def centralised(
    scn: Scenario,
    rs: RunSettings,
    root: Path,
    on_round: Callable[[int], None] | None = None,
    steps_per_round: int | None = None,
    seconds_per_round: Sequence[float] | None = None,
) -> Trained:
    """All UAVs' data pooled at one place, on the same arrival schedule as the federation.

    Per round: H steps on the pool (default), `steps_per_round` steps, or as many steps as fit
    in the wall-time budget `seconds_per_round` (measuring included), the step count estimated
    from the rate measured so far, so the optimizer runs one call per round as the UAVs' does.
    """
    trainer = Trainer()
    uavs = _uavs(scn, rs, root, trainer)
    rc, w = initial_model(scn, rs)
    rng = np.random.default_rng([rs.seed, 0xCE17])
    losses: list[float] = []
    round_s: list[float] = []
    total = 0
    step_s: float | None = None  # measured seconds per step on the pool
    for r in range(1, rs.num_server_rounds + 1):
        t0 = time.monotonic()
        rc = RoundConfig.build(rs, scn.width_m, scn.length_m, r)
        for u in uavs:
            u.measure(rc.measurements_per_round)
        xy = np.concatenate([u.log.xy for u in uavs])
        labels = np.concatenate([u.log.labels for u in uavs])
        n = steps_per_round or rs.local_steps
        if seconds_per_round is not None:
            # the budget is cumulative: time a round did not use (round 1 has no rate yet)
            # carries over, so the run's total wall time matches the budget's
            left = sum(seconds_per_round[:r]) - sum(round_s) - (time.monotonic() - t0)
            n = max(1, int(left / step_s)) if step_s else rs.local_steps
        t1 = time.monotonic()
        w, loss = trainer.train(rc.spec, w, xy, labels, replace(rc.train, local_steps=n), rng)
        step_s = (time.monotonic() - t1) / n
        total += n
        losses.append(loss)
        round_s.append(time.monotonic() - t0)
        if on_round:
            on_round(r)
    return Trained(rc.spec, w, losses, round_s=round_s, steps=total)


def local_only(
    scn: Scenario,
    rs: RunSettings,
    root: Path,
    on_round: Callable[[int], None] | None = None,
) -> list[Trained]:
    """Each UAV alone on its own data, the same R x H steps, no averaging; one model per UAV.
    The UAVs keep their held-out logs (holdout-every) so a best UAV can be picked without the
    truth (`holdout_log_loss`)."""
    trainer = Trainer()
    uavs = _uavs(scn, rs, root, trainer)
    rc, w0 = initial_model(scn, rs)
    ws = [w0 for _ in uavs]
    losses: list[list[float]] = [[] for _ in uavs]
    for r in range(1, rs.num_server_rounds + 1):
        rc = RoundConfig.build(rs, scn.width_m, scn.length_m, r)
        for i, u in enumerate(uavs):
            res = u.train_round(
                rc.spec, ws[i], rc.train, rc.measurements_per_round, r, rs.holdout_every
            )
            ws[i] = res.weights
            losses[i].append(res.train_loss)
        if on_round:
            on_round(r)
    steps = rs.num_server_rounds * rs.local_steps
    return [Trained(rc.spec, w, ls, steps=steps) for w, ls in zip(ws, losses, strict=True)]


def holdout_log_loss(spec: ModelSpec, weights: Weights, data_dir: Path) -> float:
    """A model's log loss on one UAV's own held-out measurements (its own area only): what the
    UAV can know about its model without the truth; NaN with no held-out rows."""
    from uavfl.client.holdout import committed_holdout
    from uavfl.common.model import predict_outage, set_weights

    xy, labels = committed_holdout(data_dir, None)
    if not len(xy):
        return float("nan")
    model = build_model(spec)
    set_weights(model, weights)
    p = np.clip(predict_outage(model, xy), 1e-7, 1 - 1e-7)
    o = 1.0 - labels.astype(np.float64)  # label 1 = connected
    return float(np.mean(-(o * np.log(p) + (1 - o) * np.log(1 - p))))


def calibrate(
    scn: Scenario,
    rs: RunSettings,
    spec: ModelSpec,
    weights: Weights,
    data_dirs: list[Path],
    model_round: int,
    trainer: Trainer | None = None,
) -> Calibration | ConformalCalibration:
    """The global model's Calibration as the federation computes it: every UAV's evaluate step
    (client/holdout.py, on its own held-out log up to `model_round`), the sums added over UAVs."""
    from uavfl.client.holdout import evaluate_holdout
    from uavfl.common.conformal import conformal_from_parts
    from uavfl.common.errors import DataLogError

    trainer = trainer or Trainer()
    grid = AnchorGrid(scn.width_m, scn.length_m, rs.calibration_cell)
    parts, conf_parts, count = [], [], 0
    for d in data_dirs:
        header, sums = evaluate_holdout(
            trainer, spec, weights, d, model_round, grid, rs.calibration_bandwidth
        )
        parts.append(sums["calibration"])
        if "conformal" in sums:  # the RSRP mode (client/holdout.py)
            conf_parts.append(sums["conformal"])
        count += int(header["count"])
    if count == 0:
        raise DataLogError(
            f"no held-out measurements in {data_dirs[0].parent if data_dirs else 'the run'}: "
            "train with the run-config holdout-every > 0"
        )
    if conf_parts:
        return conformal_from_parts(conf_parts, count, model_round, scn.width_m, scn.length_m)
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
