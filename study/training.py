"""Training runs of the study: one curve, the Fig. 3/4 sweeps, and FL vs the two baselines."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.calibration import Calibration
from uavfl.common.conformal import ConformalCalibration
from uavfl.common.model import ModelSpec
from uavfl.common.runconfig import RunSettings
from uavfl.common.scenario import Scenario
from uavfl.common.truth import TruthGrid
from uavfl.study.config import StudyConfig, run_settings
from uavfl.study.progress import StageProgress
from uavfl.study.yardstick import Scores, Yardstick

Weights = dict[str, np.ndarray]
ERR_KEYS = ("mae", "max_err", "brier")


@dataclass
class Curve:
    """One training run's per-round loss, the engine it ran on and (Flower only) its rows."""

    label: str
    losses: list[float]
    engine: str
    rows: list[dict[str, Any]] = field(default_factory=list)
    # the final model's calibrated bound, and where it comes from
    calibration: Calibration | ConformalCalibration | None = None
    calibration_source: str = ""
    # the common yardstick per round (study/yardstick.py) and the run's measured wall time
    score: Scores = field(default_factory=lambda: Scores([], []))
    wall_s: float = 0.0


@dataclass
class ErrRow:
    """One model's errors against the truth: on the whole map and outside each UAV's area."""

    name: str
    whole: dict[str, float]
    outside: dict[str, float]


@dataclass
class Comparison:
    """FL vs centralised vs local-only: the table rows, their compute, the extra loss curves."""

    rows: list[ErrRow]
    central_losses: list[float]
    fl_inprocess_losses: list[float] | None = None
    # per row name: (gradient steps on one model, measured wall time s)
    cost: dict[str, tuple[int, float]] = field(default_factory=dict)
    budget_source: str = ""  # whose measured wall time the equal-time centralised run got


def train_curve(
    scn: Scenario,
    rs: RunSettings,
    engine: str,
    label: str,
    rep: StageProgress,
    yardstick: Yardstick,
    calibrate: bool = False,
) -> tuple[Curve, Weights]:
    """One training (Flower simulation runtime or in-process); returns its curve (training loss,
    the yardstick every round, wall time) and weights, with `calibrate` also the final model's
    Calibration (in the curve)."""
    from uavfl.common.model import get_weights
    from uavfl.common.modelfile import load_model
    from uavfl.server.local_run import train_local
    from uavfl.study import emulate
    from uavfl.study.yardstick import score_round_files

    desc = f"{label}: U={rs.num_uavs} H={rs.local_steps} R={rs.num_server_rounds} ({engine})"
    with rep.task(desc, rs.num_server_rounds) as adv:
        t0 = time.monotonic()
        if engine == "simulation":
            res = train_local(
                rs,
                "simulation",
                on_round=lambda _row: adv(1),
                on_event=lambda m: rep.say(f"  [dim]{m}[/]"),
            )
            wall = time.monotonic() - t0
            model, meta = load_model(Path(rs.out_dir) / "global_model.safetensors")
            curve = Curve(label, [float(r["train_loss"]) for r in res.rows], engine, res.rows)
            curve.wall_s = wall
            curve.score = score_round_files(yardstick, Path(rs.out_dir), rs.num_server_rounds)
            weights = get_weights(model)
            if not calibrate:
                pass
            elif meta.calibration is not None:
                curve.calibration = meta.calibration
                curve.calibration_source = "the federation's (in the model file)"
            else:
                # A model file without one: the same evaluate step, here, on the UAVs' own
                # held-out logs (an error if the run kept none).
                curve.calibration = emulate.calibrate(
                    scn,
                    rs,
                    meta.spec,
                    weights,
                    emulate.uav_dirs(Path(rs.out_dir), rs.num_uavs),
                    meta.round,
                )
                curve.calibration_source = "the UAVs' held-out logs (the model file carries none)"
            return curve, weights
        score = Scores([], [])
        tr = emulate.federated(
            scn,
            rs,
            Path(rs.out_dir),
            on_round=lambda _r: adv(1),
            on_weights=lambda _r, spec, w: score.add(yardstick.score(spec, w)),
        )
        curve = Curve(label, tr.losses, engine, score=score, wall_s=sum(tr.round_s))
        if calibrate:
            curve.calibration, curve.calibration_source = tr.calibration, "in-process"
        return curve, tr.weights


def run_sweeps(
    scn: Scenario, cfg: StudyConfig, main_curve: Curve, rep: StageProgress, yardstick: Yardstick
) -> dict[str, dict[int, Curve]]:
    """Fig. 3 (H varies, U fixed) and Fig. 4 (U varies, H fixed); each (U, H) trains once."""
    sweeps: dict[str, dict[int, Curve]] = {"H": {}, "U": {}}
    for key, values in (("H", cfg.h_values), ("U", cfg.u_values)):
        for v in values:
            u, h = (cfg.num_uavs, v) if key == "H" else (v, cfg.local_steps)
            same_as_main = (
                u == cfg.num_uavs
                and h == cfg.local_steps
                and cfg.sweep_rounds == cfg.rounds
                and cfg.sweep_engine == cfg.fl_engine
            )
            other = sweeps["U" if key == "H" else "H"]
            reuse = next(
                (c for c in other.values() if c.label == f"U={u} H={h}"), None
            )  # the (U, H) shared by both sweeps runs once
            if same_as_main:
                sweeps[key][v] = Curve(
                    f"U={u} H={h}",
                    main_curve.losses,
                    main_curve.engine,
                    score=main_curve.score,
                    wall_s=main_curve.wall_s,
                )
            elif reuse is not None:
                sweeps[key][v] = reuse
            else:
                rs = run_settings(cfg, u, h, cfg.sweep_rounds, cfg.work / f"sweep-U{u}-H{h}")
                c, _w = train_curve(scn, rs, cfg.sweep_engine, f"sweep {key}={v}", rep, yardstick)
                c.label = f"U={u} H={h}"
                sweeps[key][v] = c
    return sweeps


def predict(spec: ModelSpec, weights: Weights, xy: np.ndarray) -> np.ndarray:
    """The outage probability the model with these weights predicts at the points xy."""
    from uavfl.common.model import build_model, predict_outage, set_weights

    model = build_model(spec)
    set_weights(model, weights)
    return predict_outage(model, xy)


def errors_outside(
    pred: np.ndarray, truth: np.ndarray, masks: Sequence[np.ndarray]
) -> dict[str, float]:
    """Mean over UAVs u of the errors over the points outside u's own mission area."""
    from uavfl.common.truth import map_errors

    per = [map_errors(pred[m], truth[m]) for m in masks if m.any()]
    return {k: float(np.mean([e[k] for e in per])) for k in ERR_KEYS}


def compare_training(
    scn: Scenario,
    cfg: StudyConfig,
    rs: RunSettings,
    truth: TruthGrid,
    fl_weights: Weights,
    main_curve: Curve,
    rep: StageProgress,
) -> Comparison:
    """FL vs centralised vs local-only on the same data streams and seeds: centralised at the
    federation's per-model steps (R x H), at its total steps (U x R x H) and at its measured
    wall time; the best local-only UAV picked by its own held-out data and, labelled as an
    oracle, by the truth.
    One function so that the baselines' order (and with it their seeds and data streams) is
    visible in one place."""
    from uavfl.common.flight import mission_areas
    from uavfl.common.truth import map_errors
    from uavfl.study import emulate

    pts = truth.points
    t = truth.outage.ravel()
    areas = mission_areas(scn, rs.num_uavs)
    outside = [~a.contains(pts) for a in areas]
    base = Path(cfg.work) / "baselines"
    U, R, H = rs.num_uavs, rs.num_server_rounds, rs.local_steps
    rows: list[ErrRow] = []
    cost: dict[str, tuple[int, float]] = {}
    spec = emulate.model_spec(scn, rs)

    def single(name: str, w: Weights, steps: int, wall: float) -> None:
        p = predict(spec, w, pts)
        rows.append(ErrRow(name, map_errors(p, t), errors_outside(p, t, outside)))
        cost[name] = (steps, wall)

    fl_engine = main_curve.engine
    engine_name = "Flower simulation runtime" if fl_engine == "simulation" else "in-process"
    single(f"Federated, FedAvg ({engine_name})", fl_weights, U * R * H, main_curve.wall_s)
    fl_inprocess: list[float] | None = None
    if fl_engine == "simulation" and cfg.fl_check:
        with rep.task("federated, in-process (check of the harness)", R) as adv:
            tr = emulate.federated(scn, rs, base / "fl", lambda _r: adv(1))
        single(
            "Federated, FedAvg (in-process, same algorithm)", tr.weights, tr.steps, sum(tr.round_s)
        )
        fl_inprocess = tr.losses
    runs: list[tuple[str, str, dict[str, Any]]] = [
        ("R x H steps", "central", {}),
        ("U x R x H steps: equal gradient steps", "central-steps", {"steps_per_round": U * H}),
        (
            f"equal wall time ({main_curve.wall_s:.0f} s, the {engine_name} run's)",
            "central-time",
            {"seconds_per_round": [main_curve.wall_s / R] * R},
        ),
    ]
    ce: emulate.Trained | None = None
    for what, folder, kw in runs:
        with rep.task(f"centralised (all data pooled, {what})", R) as adv:
            tc = emulate.centralised(scn, rs, base / folder, lambda _r: adv(1), **kw)
        single(f"Centralised, {what}", tc.weights, tc.steps, sum(tc.round_s))
        ce = ce or tc
    assert ce is not None
    with rep.task(f"local-only ({U} UAVs alone)", R) as adv:
        t0 = time.monotonic()
        locs = emulate.local_only(scn, rs, base / "local", lambda _r: adv(1))
        local_wall = (time.monotonic() - t0) / U
    per = []
    for i, lt in enumerate(locs):
        p = predict(spec, lt.weights, pts)
        per.append((map_errors(p, t), map_errors(p[outside[i]], t[outside[i]])))
    dirs = emulate.uav_dirs(base / "local", U)
    own = [emulate.holdout_log_loss(spec, lt.weights, d) for lt, d in zip(locs, dirs, strict=True)]
    steps = locs[0].steps
    if all(np.isfinite(own)):  # no held-out logs (holdout-every 0): only the oracle row
        pick = int(np.argmin(own))
        name = f"Local-only, best UAV by its own held-out loss (UAV {pick})"
        rows.append(ErrRow(name, per[pick][0], per[pick][1]))
        cost[name] = (steps, local_wall)
    best = int(np.argmin([w["mae"] for w, _ in per]))
    name = f"Local-only, best UAV by the truth (oracle: UAV {best})"
    rows.append(ErrRow(name, per[best][0], per[best][1]))
    cost[name] = (steps, local_wall)
    mean_w = {k: float(np.mean([w[k] for w, _ in per])) for k in ERR_KEYS}
    mean_o = {k: float(np.mean([o[k] for _, o in per])) for k in ERR_KEYS}
    name = f"Local-only, mean over {U} UAVs"
    rows.append(ErrRow(name, mean_w, mean_o))
    cost[name] = (steps, local_wall)
    src = f"the {engine_name} run's measured {main_curve.wall_s:.1f} s, {R} equal shares"
    return Comparison(rows, ce.losses, fl_inprocess, cost, src)
