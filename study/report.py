"""The study's report.md: one function per section, all fed from one `StudyResults`."""

from __future__ import annotations

import math
import platform
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from uavfl.study.markdown import fmt, md_table
from uavfl.study.report_safety import margin_section, safety_section, tradeoff_section
from uavfl.study.results import StudyResults
from uavfl.study.training import ERR_KEYS


def final_loss(losses: Sequence[float], k: int = 3) -> float:
    """Mean of the last k rounds' training loss (one round is noisy)."""
    return float(np.mean(losses[-k:]))


def header_section(res: StudyResults) -> list[str]:
    """Title, command, date and the sizes of every part of the study."""
    cfg, scn = res.cfg, res.scn
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    L = [f"# uavfl reproduce{' (--quick)' if cfg.quick else ''}", ""]
    L.append(f"Command: `{cfg.command or 'uavfl reproduce'}`  ")
    L.append(f"Date: {now}; wall time {res.elapsed_s / 60:.1f} min on {platform.node()}.")
    L.append("")
    L.append(
        f"Scenario {scn.name} ({len(scn.gbs)} GBSs, sha256 {scn.sha256[:12]}). Main federation: "
        f"U = {cfg.num_uavs}, R = {cfg.rounds}, H = {cfg.local_steps}, "
        f"{cfg.measurements} new measurements per UAV per round, optimizer {cfg.optimizer} "
        f"(lr {cfg.learning_rate:g}), seed {cfg.seed}, engine "
        f"{cfg.fl_engine}. Sweeps: R = {cfg.sweep_rounds}, engine {cfg.sweep_engine}. Ground "
        f"truth: {cfg.truth_n} x {cfg.truth_n} grid, {cfg.truth_draws} Monte Carlo draws per "
        f"point. Planner raster {cfg.raster_m:g} m; waypoints checked with "
        f"{cfg.waypoint_draws} draws each."
    )
    L.append("")
    L.append(
        f"Fig. 3 sweeps H over {', '.join(map(str, cfg.h_values))} (U = {cfg.num_uavs}); "
        f"Fig. 4 sweeps U over {', '.join(map(str, cfg.u_values))} (H = {cfg.local_steps})."
        + (
            f" The sweeps run R = {cfg.sweep_rounds} rounds, fewer than the main federation's "
            f"{cfg.rounds}: the U sweep to {max(cfg.u_values)} is {sum(cfg.u_values)} UAVs "
            "trained one after another in this process, and the run had to fit the time it "
            "was given on this shared machine."
            if cfg.sweep_rounds < cfg.rounds
            else ""
        )
    )
    if cfg.quick:
        L.append("")
        L.append(
            "**--quick**: reduced sizes for CI; the numbers below show the pipeline works, "
            "not the paper's results."
        )
    L.append("")
    return L


def fig2_section(res: StudyResults) -> list[str]:
    """Fig. 2a/2b and the federation's own last evaluation."""
    L = ["## Fig. 2", "", f"![Fig. 2a]({res.figs['fig2a']})", ""]
    L += [f"![Fig. 2b]({res.figs['fig2b']})", ""]
    last = res.main_curve.rows[-1] if res.main_curve.rows else None
    if last:
        L.append(
            f"The federation's own evaluation after round {last['round']} "
            f"({res.cfg.eval_grid} x {res.cfg.eval_grid} grid): "
            + ", ".join(f"{k} {fmt(float(last[k]))}" for k in ("mae", "max_err", "brier"))
            + "."
        )
        L.append("")
    return L


def claim_verdict(vals: Sequence[float], keys: Sequence[int], key: str, what: str) -> str:
    """One plain sentence: does `what` fall as `key` grows, from these per-value finals?"""
    chain = " -> ".join(f"{fmt(v)} ({key} = {k})" for k, v in zip(keys, vals, strict=True))
    mono = all(b <= a for a, b in zip(vals, vals[1:], strict=False))
    if mono:
        verdict = "yes, at every step"
    elif vals[-1] < vals[0]:
        verdict = "only overall, not at every step"
    else:
        verdict = "no"
    return f"{what} falls as {key} grows: {verdict}: {chain}."


def loss_section(res: StudyResults) -> list[str]:
    """Fig. 3/4 on the common yardstick (and the training loss), the table and the verdicts."""
    cfg, sweeps = res.cfg, res.sweeps
    L = ["## Fig. 3 and Fig. 4: a common yardstick, and the training loss", ""]
    L += [f"![Fig. 3]({res.figs['fig3']})", "", f"![Fig. 4]({res.figs['fig4']})", ""]
    k = min(3, cfg.sweep_rounds)
    floor = res.yardstick_floor
    L.append(
        "Every run's global model is scored after every round on the same held-out set: the "
        f"{cfg.truth_n} x {cfg.truth_n} ground-truth grid (not measurements, so no run trained "
        "on it), cross-entropy of the predicted outage against the TRUE outage probability "
        f"(floor: the truth's own entropy, {fmt(floor)}) and MAE against the truth. The "
        "training loss is each run's mean loss on its own mini-batches, so runs with "
        "other U or H see other data (other areas per UAV, other label noise) and their "
        "training losses are not comparable. Finals are the mean of the last "
        f"{k} rounds of R = {cfg.sweep_rounds}; every UAV flies its own mission area "
        "(the map split in U parts)."
    )
    L.append("")
    rows = []
    for key in ("H", "U"):
        for v, c in sweeps[key].items():
            rows.append(
                [
                    key,
                    str(v),
                    c.label,
                    c.engine,
                    fmt(final_loss(c.score.ce, k)),
                    fmt(final_loss(c.score.mae, k)),
                    fmt(final_loss(c.losses, k)),
                    fmt(c.wall_s, 1),
                ]
            )
    hdr = [
        "sweep",
        "value",
        "run",
        "engine",
        "cross-entropy vs truth",
        "MAE vs truth",
        "final loss",
        "wall s",
    ]
    L += [md_table(hdr, rows), ""]
    L.append("The paper's two claims, on the yardstick:")
    L.append("")
    for key in ("H", "U"):
        keys = sorted(sweeps[key])
        if len(keys) < 2:
            continue
        for what, get in (
            ("Cross-entropy vs truth", lambda c: c.score.ce),
            ("MAE vs truth", lambda c: c.score.mae),
            ("Training loss (not comparable across runs)", lambda c: c.losses),
        ):
            vals = [final_loss(get(sweeps[key][v]), k) for v in keys]
            L.append(f"- {claim_verdict(vals, keys, key, what)}")
    inproc = res.comparison.fl_inprocess_losses
    if inproc is not None and res.main_curve.losses:
        a = np.asarray(res.main_curve.losses)
        b = np.asarray(inproc)
        L.append(
            f"- The in-process FedAvg (used for the baselines) against the Flower run, same "
            f"seeds: largest per-round loss difference {fmt(float(np.max(np.abs(a - b))))}."
        )
    L.append("")
    return L


def comparison_section(res: StudyResults) -> list[str]:
    """Federated vs centralised vs local-only, against the ground truth, at stated compute."""
    cfg, cmp = res.cfg, res.comparison
    U, R, H = cfg.num_uavs, cfg.rounds, cfg.local_steps
    L = ["## Federated vs centralised vs local-only (against the ground truth)", ""]
    L.append(
        f"Same data streams and seeds; steps are {cfg.optimizer} steps of batch 500 on one "
        f"model. The federation takes U x R x H = {U * R * H} steps in all ({R * H} per UAV, "
        "then averaged). Centralised pools all UAVs' data as it arrives and trains one "
        f"model: R x H = {R * H} steps (the federation's time if its {U} UAVs train in "
        f"parallel, one device each), U x R x H = {U * R * H} steps (equal gradient steps), "
        f"and for the federation's measured wall time ({cmp.budget_source}; its steps as "
        "many as fit, measured). Wall times are measured on this shared machine (load "
        f"{res.load}). 'Outside own area' is the mean over the {res.n_areas} UAVs of the "
        "error over the part of the map that UAV never visited (its mission area removed); for "
        "a local-only model that is exactly where it has no data. The best local-only UAV is "
        "picked by its own held-out log loss (what it can know), and, as an oracle, by its "
        "MAE against the truth."
    )
    L.append("")
    hdr = [
        "model",
        "MAE",
        "max error",
        "Brier",
        "MAE outside own area",
        "max error outside",
        "Brier outside",
        "gradient steps",
        "wall s",
    ]
    rows = []
    for r in cmp.rows:
        steps, wall = cmp.cost.get(r.name, (0, float("nan")))
        rows.append(
            [r.name]
            + [fmt(r.whole[k]) for k in ERR_KEYS]
            + [fmt(r.outside[k]) for k in ERR_KEYS]
            + [str(steps), fmt(wall, 1)]
        )
    L += [md_table(hdr, rows), ""]
    L.append(
        "Brier is the expected Brier score of a one-draw connectivity label, "
        "E[(P - l)^2] with l ~ Bernoulli(true outage); it is bounded below by the label "
        "noise, not by 0."
    )
    L.append("")
    fed = cmp.rows[0]
    central = [r for r in cmp.rows if r.name.startswith("Centralised")]
    if central:
        L.append(
            f"- {fed.name}: MAE {fmt(fed.whole['mae'])}; "
            + "; ".join(
                f"{r.name}: {fmt(r.whole['mae'])} "
                f"({'better' if r.whole['mae'] < fed.whole['mae'] else 'worse'} than federated)"
                for r in central
            )
            + "."
        )
        L.append("")
    return L


def fig5_section(res: StudyResults) -> list[str]:
    """Fig. 5 at each P0, with what the shown path measured in truth."""
    v_max = res.scn.v_max_mps
    L = ["## Fig. 5: paths on the learned map", ""]
    for f in res.fig5:
        po = f.chosen
        L += [f"![Fig. 5, P0 = {f.p0:g}]({f.fig})", ""]
        if po is not None and po.true_outage is not None and po.waypoints is not None:
            L.append(
                f"- P0 = {f.p0:g}: start ({po.start[0]:.0f}, {po.start[1]:.0f}) m, goal "
                f"({po.goal[0]:.0f}, {po.goal[1]:.0f}) m, feasible in truth; path "
                f"{po.length_m:.0f} m ({po.length_m / v_max:.0f} s, straight line "
                f"{math.dist(po.start, po.goal):.0f} m), {len(po.waypoints)} waypoints, max TRUE "
                f"outage {fmt(float(po.true_outage.max()))}, "
                f"{int(np.sum(po.true_outage > f.p0))} waypoint(s) above P0 in truth."
            )
            if f.tried > 1:
                L.append(
                    f"  The learned map disagrees with the truth on the {f.tried - 1} "
                    f"farther pair(s) tried first."
                )
        elif f.fail is not None:
            o = f.fail
            L.append(
                f"- P0 = {f.p0:g}: the learned map disagrees with the truth: none of the "
                f"{f.tried} truth-feasible pairs tried is feasible on it (first: "
                f"{o.failure}, start ({o.start[0]:.0f}, {o.start[1]:.0f}), goal "
                f"({o.goal[0]:.0f}, {o.goal[1]:.0f}))."
            )
        else:
            L.append(f"- P0 = {f.p0:g}: no connected cell in the truth grid.")
        L.append("")
    return L


def footer_section(res: StudyResults) -> list[str]:
    """Where the report comes from."""
    return [
        f"Generated by `uavfl reproduce` (Python {platform.python_version()}); every number "
        "above is computed by the run."
    ]


SECTIONS = (
    header_section,
    fig2_section,
    loss_section,
    comparison_section,
    fig5_section,
    safety_section,
    margin_section,
    tradeoff_section,
    footer_section,
)


def render_report(res: StudyResults) -> str:
    """The whole report as Markdown text."""
    return "\n".join(line for section in SECTIONS for line in section(res)) + "\n"


def write_report(res: StudyResults) -> Path:
    """Write report.md into the study's output folder; returns its path."""
    path = res.cfg.out / "report.md"
    path.write_text(render_report(res))
    return path
