"""Training runs of the study: one curve, the Fig. 3/4 sweeps, and FL vs the two baselines."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.calibration import Calibration
from uavfl.common.model import ModelSpec
from uavfl.common.runconfig import RunSettings
from uavfl.common.scenario import Scenario
from uavfl.common.truth import TruthGrid
from uavfl.study.config import StudyConfig, run_settings
from uavfl.study.progress import StageProgress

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
    calibration: Calibration | None = None
    calibration_source: str = ""


@dataclass
class ErrRow:
    """One model's errors against the truth: on the whole map and outside each UAV's area."""

    name: str
    whole: dict[str, float]
    outside: dict[str, float]


@dataclass
class Comparison:
    """FL vs centralised vs local-only: the table rows and the extra loss curves."""

    rows: list[ErrRow]
    central_losses: list[float]
    fl_inprocess_losses: list[float] | None = None


def train_curve(
    scn: Scenario,
    rs: RunSettings,
    engine: str,
    label: str,
    rep: StageProgress,
    calibrate: bool = False,
) -> tuple[Curve, Weights]:
    """One training (Flower simulation runtime or in-process); returns its curve and weights,
    with `calibrate` also the final model's Calibration (in the curve)."""
    from uavfl.common.model import get_weights
    from uavfl.common.modelfile import load_model
    from uavfl.server.launcher import train_local
    from uavfl.study import emulate

    desc = f"{label}: U={rs.num_uavs} H={rs.local_steps} R={rs.num_server_rounds} ({engine})"
    with rep.task(desc, rs.num_server_rounds) as adv:
        if engine == "simulation":
            res = train_local(
                rs,
                "simulation",
                on_round=lambda _row: adv(1),
                on_event=lambda m: rep.say(f"  [dim]{m}[/]"),
            )
            model, meta = load_model(Path(rs.out_dir) / "global_model.safetensors")
            curve = Curve(label, [float(r["train_loss"]) for r in res.rows], engine, res.rows)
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
        tr = emulate.federated(scn, rs, Path(rs.out_dir), on_round=lambda _r: adv(1))
        curve = Curve(label, tr.losses, engine)
        if calibrate:
            curve.calibration, curve.calibration_source = tr.calibration, "in-process"
        return curve, tr.weights


def run_sweeps(
    scn: Scenario, cfg: StudyConfig, main_curve: Curve, rep: StageProgress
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
                sweeps[key][v] = Curve(f"U={u} H={h}", main_curve.losses, main_curve.engine)
            elif reuse is not None:
                sweeps[key][v] = reuse
            else:
                rs = run_settings(cfg, u, h, cfg.sweep_rounds, cfg.work / f"sweep-U{u}-H{h}")
                c, _w = train_curve(scn, rs, cfg.sweep_engine, f"sweep {key}={v}", rep)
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
    fl_engine: str,
    rep: StageProgress,
) -> Comparison:
    """FL vs centralised vs local-only (same data streams, seeds and SGD step counts)."""
    from uavfl.common.flight import mission_areas
    from uavfl.common.truth import map_errors
    from uavfl.study import emulate

    pts = truth.points
    t = truth.outage.ravel()
    areas = mission_areas(scn, rs.num_uavs)
    outside = [~a.contains(pts) for a in areas]
    base = Path(cfg.work) / "baselines"
    R = rs.num_server_rounds
    rows: list[ErrRow] = []
    spec = emulate.model_spec(scn, rs)

    def single(name: str, w: Weights) -> ErrRow:
        p = predict(spec, w, pts)
        return ErrRow(name, map_errors(p, t), errors_outside(p, t, outside))

    engine_name = "Flower simulation runtime" if fl_engine == "simulation" else "in-process"
    rows.append(single(f"Federated, FedAvg ({engine_name})", fl_weights))
    fl_inprocess: list[float] | None = None
    if fl_engine == "simulation" and cfg.fl_check:
        with rep.task("federated, in-process (check of the harness)", R) as adv:
            tr = emulate.federated(scn, rs, base / "fl", lambda _r: adv(1))
        rows.append(single("Federated, FedAvg (in-process, same algorithm)", tr.weights))
        fl_inprocess = tr.losses
    with rep.task("centralised (all data pooled, same steps)", R) as adv:
        ce = emulate.centralised(scn, rs, base / "central", lambda _r: adv(1))
    rows.append(single("Centralised (all data pooled, R x H steps)", ce.weights))
    with rep.task(f"local-only ({rs.num_uavs} UAVs alone)", R) as adv:
        locs = emulate.local_only(scn, rs, base / "local", lambda _r: adv(1))
    per = []
    for i, lt in enumerate(locs):
        p = predict(spec, lt.weights, pts)
        per.append((map_errors(p, t), map_errors(p[outside[i]], t[outside[i]])))
    best = int(np.argmin([w["mae"] for w, _ in per]))
    rows.append(ErrRow(f"Local-only, best UAV (UAV {best})", per[best][0], per[best][1]))
    mean_w = {k: float(np.mean([w[k] for w, _ in per])) for k in ERR_KEYS}
    mean_o = {k: float(np.mean([o[k] for _, o in per])) for k in ERR_KEYS}
    rows.append(ErrRow(f"Local-only, mean over {rs.num_uavs} UAVs", mean_w, mean_o))
    return Comparison(rows, ce.losses, fl_inprocess)
