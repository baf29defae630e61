"""`uavfl reproduce`: run the whole study (train, compare, plan, draw) and write its report."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

from uavfl.study.config import StudyConfig

if TYPE_CHECKING:
    from uavfl.study.progress import StageProgress

__all__ = ["StudyConfig", "run_study"]


def run_study(cfg: StudyConfig) -> Path:
    """Train, compare, plan, draw; returns the report path. Every number is computed here.
    One function on purpose (~115 lines): the study's script, each stage feeding the next in
    the order written, so the report's numbers can be traced here top to bottom."""
    import numpy as np

    from uavfl.common.flight import mission_areas
    from uavfl.common.scenario import load_scenario
    from uavfl.common.truth import truth_grid
    from uavfl.study import figures
    from uavfl.study.config import run_settings
    from uavfl.study.emulate import model_spec
    from uavfl.study.methods import PlannerSet, build_planner
    from uavfl.study.progress import StageProgress
    from uavfl.study.report import write_report
    from uavfl.study.results import StudyResults
    from uavfl.study.safety import fig5_paths, safety_study
    from uavfl.study.tradeoff import safety_tradeoff
    from uavfl.study.training import compare_training, predict, run_sweeps, train_curve
    from uavfl.study.yardstick import Yardstick

    rep = StageProgress()
    t_start = time.monotonic()
    cfg.out.mkdir(parents=True, exist_ok=True)
    cfg.work.mkdir(parents=True, exist_ok=True)
    scn = load_scenario(cfg.scenario or None)
    with rep.task(f"ground truth {cfg.truth_n}x{cfg.truth_n}, {cfg.truth_draws} draws", 1) as adv:
        truth = truth_grid(scn, n=cfg.truth_n, draws=cfg.truth_draws)
        adv(1)
    yardstick = Yardstick.from_truth(truth)  # one held-out grid and truth for every run
    figs: dict[str, str] = {}
    figs["fig2a"] = figures.save_layout(cfg.out / "fig2a_layout.png", scn).name

    # --- the main federation (Fig. 2b, the comparison table, the planner's model)
    rs_main = run_settings(cfg, cfg.num_uavs, cfg.local_steps, cfg.rounds, cfg.work / "fl-main")
    main_curve, fl_w = train_curve(
        scn, rs_main, cfg.fl_engine, "main federation", rep, yardstick, calibrate=True
    )
    spec = model_spec(scn, rs_main)
    learned = predict(spec, fl_w, truth.points).reshape(truth.outage.shape)
    figs["fig2b"] = figures.save_learned_vs_truth(
        cfg.out / "fig2b_learned_vs_truth.png", scn, learned, truth.outage
    ).name

    # --- sweeps (Fig. 3: H, Fig. 4: U)
    sweeps = run_sweeps(scn, cfg, main_curve, rep, yardstick)
    for fig, key, name, title in (
        ("fig3", "H", "fig3_loss_vs_H.png", f"Fig. 3: vs round, U = {cfg.num_uavs}"),
        ("fig4", "U", "fig4_loss_vs_U.png", f"Fig. 4: vs round, H = {cfg.local_steps}"),
    ):
        figs[fig] = figures.save_yardstick_curves(
            cfg.out / name,
            {f"{key} = {v}": (c.score.ce, c.score.mae, c.losses) for v, c in sweeps[key].items()},
            title,
            yardstick.entropy,
        ).name

    # --- FL vs centralised vs local-only
    comparison = compare_training(scn, cfg, rs_main, truth, fl_w, main_curve, rep)

    # --- planner on the learned model; Fig. 5, then path safety (one rng, in that order)
    with rep.task(f"planner raster {cfg.raster_m:g} m on the learned model", 1) as adv:
        planner = build_planner(spec, fl_w, scn, cfg.raster_m)
        adv(1)
    rng = np.random.default_rng([cfg.seed, 0x9A1F])
    fig5 = fig5_paths(planner, scn, truth, learned, cfg, rng)
    figs.update({f"fig5_{f.p0:.2f}": f.fig for f in fig5})
    safety = safety_study(planner, scn, truth, cfg, rng, rep)
    # --- the trade-off: no margin, the best fixed margin, the calibrated bound (issue 12)
    ps = PlannerSet(planner, main_curve.calibration, scn.step_m)
    # at most: the margin scan on the tuning pairs (no margin + each margin), then the methods
    most = len(cfg.p0s) * cfg.pairs * (1 + len(cfg.margin_grid) + 2 + len(cfg.confidences))
    with rep.task("safety trade-off (slack pairs; margins vs calibrated bound)", most) as adv:
        tradeoff = safety_tradeoff(
            ps,
            scn,
            truth,
            cfg.p0s,
            cfg.pairs,
            cfg.seed,
            cfg.seed + 1,
            cfg.confidences,
            cfg.margin_grid,
            cfg.waypoint_draws,
            cfg.plan_budget_s,
            adv,
        )
    figs["tradeoff"] = figures.save_safety_tradeoff(
        cfg.out / "safety_tradeoff.png",
        [
            (r.p0, r.method.label, r.frac_over[0], r.frac_over[1], r.planned_frac)
            for r in tradeoff.rows
            if r.planned  # a method that planned nothing has no safety to draw
        ],
    ).name

    report = write_report(
        StudyResults(
            cfg=cfg,
            scn=scn,
            main_curve=main_curve,
            sweeps=sweeps,
            comparison=comparison,
            fig5=fig5,
            safety=safety,
            tradeoff=tradeoff,
            calibration_source=main_curve.calibration_source,
            figs=figs,
            elapsed_s=time.monotonic() - t_start,
            n_areas=len(mission_areas(scn, cfg.num_uavs)),
            yardstick_floor=yardstick.entropy,
            load=", ".join(f"{x:.1f}" for x in os.getloadavg()),
        )
    )
    if cfg.skies:
        _skies(cfg, report, rep)
    rep.say(f"report written: {report}")
    return report


def _skies(cfg: StudyConfig, report: Path, rep: StageProgress) -> None:
    """Both measurement modes on the three shipped worlds at the study's budget: skies.md, the
    city figure, and a section of the report that points to them."""
    from uavfl.study import skies
    from uavfl.study.config import run_settings

    base = run_settings(cfg, cfg.num_uavs, cfg.local_steps, cfg.rounds, cfg.work / "skies")
    n = len(skies.WORLDS) * len(skies.MODES)
    with rep.task("skies: link and RSRP modes on three worlds", n) as adv:
        runs = skies.run_skies(
            base,
            cfg.work / "skies",
            points=cfg.sky_points,
            pairs=cfg.sky_pairs,
            raster_m=cfg.raster_m,
            budget_s=cfg.plan_budget_s,
            say=lambda _line: adv(1),
        )
    table = skies.markdown(runs)
    (cfg.out / "skies.md").write_text(table + "\n")
    fig = skies.save_city_figure(cfg.out / "skies_city.png", runs)
    section = [
        "",
        "## Realistic skies: both measurement modes on the three worlds",
        "",
        f"U = {cfg.num_uavs}, R = {cfg.rounds}, H = {cfg.local_steps}, {cfg.measurements} "
        "measurements per UAV and round, in-process (study/skies.py); truth: the exact Rayleigh "
        f"outage; coverage at {cfg.sky_points} uniformly random points.",
        "",
        table,
    ]
    if fig is not None:
        section += ["", f"![city learned both ways]({fig.name})"]
    with report.open("a") as fh:
        fh.write("\n".join(section) + "\n")
