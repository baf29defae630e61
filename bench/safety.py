"""Bench: do planned paths keep their promise against the true channel (issue 12)?

Run from the repository root: python -m bench.safety --run OUT [--p0 0.2 0.3 0.4] [--pairs 50]
OUT is a training output folder (its global_model.safetensors, run.json: scenario and seed).
Per P0, pairs feasible in truth with slack (one connected region of the TRUE map at P0 - 0.05,
both ends at true outage <= P0 - 0.05, >= 2 km apart where the region allows), drawn from the
run's seed; each method plans them on the learned model (RRT* fast mode, seeded), and the TRUE
outage of every waypoint is estimated by Monte Carlo (common.channel). Methods: no margin (the
paper), the best fixed margin (picked with the truth on other pairs: an oracle), and the
calibrated bound (the model file's Calibration) at each confidence. PASS/FAIL against the
issue's targets at confidence 0.95.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import time
from pathlib import Path

from uavfl.common.calibration import Calibration
from uavfl.common.errors import UavflError
from uavfl.study.methods import CONFIDENCES, DEFAULT_CONFIDENCE, MARGIN_GRID
from uavfl.study.pairs import SLACK, SLACK_PAIR_M
from uavfl.study.tradeoff import Tradeoff
from uavfl.study.verdicts import TradeoffRow, tradeoff_cells, verdicts


def pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{100 * x:.2f}"


def num(x: float, nd: int = 3) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{nd}f}"


HEADER = (
    "method",
    "pairs",
    "planned %",
    "waypoints",
    "% > P0",
    "% > P0+0.02",
    "% > P0+0.05",
    "paths > P0+0.02 %",
    "median length / no margin",
    "median E[outage time] s",
    "median true outage time s",
    "median planning ms",
    "not planned (reason: n)",
)


def row_cells(r: TradeoffRow) -> list[str]:
    return tradeoff_cells(r, pct, num, planned_share=True, planning_ms=True)


def table(rows: list[list[str]]) -> str:
    """A fixed-width Markdown table."""
    w = [max(len(HEADER[i]), *(len(r[i]) for r in rows)) for i in range(len(HEADER))]
    line = lambda cells: "| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(cells)) + " |"  # noqa: E731
    return "\n".join(
        [line(HEADER), "|" + "|".join("-" * (x + 2) for x in w) + "|", *(line(r) for r in rows)]
    )


def render(res: Tradeoff, confidence: float) -> tuple[str, bool]:
    """The per-P0 tables and the PASS/FAIL lines of the rows at `confidence`; all passed?"""
    out: list[str] = []
    all_ok = True
    for p0 in sorted({r.p0 for r in res.rows}):
        rows = [r for r in res.rows if r.p0 == p0]
        out.append(
            f"\nP0 = {p0:g}: {res.pair_counts[p0]} pairs; fixed margin chosen: "
            f"{res.chosen_margin.get(p0, math.nan):g}"
        )
        out.append(table([row_cells(r) for r in rows]))
        target = [r for r in rows if r.method.confidence == confidence]
        if not target:
            out.append(f"(no calibrated row at confidence {confidence:g}: no PASS/FAIL)")
            all_ok = False
            continue
        for what, (ok, value) in verdicts(target[0]).items():
            all_ok &= ok
            out.append(
                f"{'PASS' if ok else 'FAIL'}  P0 = {p0:g}, c = {confidence:g}: {what}: {value}"
            )
    return "\n".join(out), all_ok


def load_run(run: Path, model_path: Path | None) -> tuple:
    """(scenario, settings, spec, weights, meta) of a training output folder."""
    from uavfl.common.errors import ConfigError
    from uavfl.common.model import get_weights
    from uavfl.common.modelfile import load_model
    from uavfl.common.runconfig import RunSettings
    from uavfl.common.scenario import load_scenario

    try:
        info = json.loads((run / "run.json").read_text())
        # Keys of a newer run config (e.g. a branch's) do not matter here: scenario and seed do.
        known = set(RunSettings().to_run_config())
        rs = RunSettings.from_mapping({k: v for k, v in info["run_config"].items() if k in known})
    except (OSError, ValueError, KeyError) as err:
        raise ConfigError(f"{run}: not a training output folder (run.json: {err})") from None
    scn = load_scenario(rs.scenario or None)
    model, meta = load_model(model_path or run / "global_model.safetensors")
    if meta.scenario_sha256 != scn.sha256 or info.get("scenario_sha256", scn.sha256) != scn.sha256:
        raise ConfigError(f"{run}: the model was trained on another scenario than run.json's")
    return scn, rs, meta.spec, get_weights(model), meta


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--run", type=Path, required=True, help="training output folder")
    ap.add_argument("--model", type=Path, help="model file (default: RUN/global_model.safetensors)")
    ap.add_argument("--p0", type=float, nargs="+", default=[0.2, 0.3, 0.4])
    ap.add_argument("--pairs", type=int, default=50, help="evaluation pairs per P0")
    ap.add_argument("--seed", type=int, help="pair seed (default: the run's seed)")
    ap.add_argument("--tuning-seed", type=int, help="seed of the margin-picking pairs (seed + 1)")
    ap.add_argument("--confidence", type=float, nargs="+", default=list(CONFIDENCES))
    ap.add_argument("--margins", type=float, nargs="+", default=list(MARGIN_GRID))
    ap.add_argument(
        "--calibration",
        choices=("auto", "model", "logs"),
        default="auto",
        help="model: the model file's; logs: the UAVs' evaluate step recomputed on their "
        "held-out logs in RUN; auto: model if it has one, else logs",
    )
    ap.add_argument("--raster", type=float, default=10.0, help="planner raster cell (m)")
    ap.add_argument("--draws", type=int, default=2000, help="Monte Carlo draws per waypoint")
    ap.add_argument("--budget", type=float, default=2.0, help="planning budget per path (s)")
    ap.add_argument("--truth-grid", type=int, default=100, help="truth grid n (n x n)")
    ap.add_argument("--truth-draws", type=int, default=2000)
    ap.add_argument("--max-minutes", type=float, default=120.0, help="stop (partial) after this")
    args = ap.parse_args()
    try:
        return run(args)
    except (UavflError, ValueError) as err:
        print(f"bench.safety: error: {err}", file=sys.stderr)
        return 2


def run(args: argparse.Namespace) -> int:
    from uavfl.common.truth import truth_grid
    from uavfl.study import emulate
    from uavfl.study.methods import build_planner_set
    from uavfl.study.tradeoff import safety_tradeoff

    if args.pairs < 1 or not all(0.05 < p < 1 for p in args.p0):
        raise ValueError("--pairs >= 1 and every --p0 in (0.05, 1)")
    t0 = time.monotonic()
    load0 = os.getloadavg()
    scn, rs, spec, weights, meta = load_run(args.run, args.model)
    cal, source = meta.calibration, "the model file's"
    if args.calibration == "model" and cal is None:
        raise ValueError(f"{args.run}: the model file carries no calibration")
    if args.calibration == "logs" or cal is None:
        dirs = emulate.uav_dirs(args.run, rs.num_uavs)
        cal = emulate.calibrate(scn, rs, spec, weights, dirs, meta.round)
        source = "recomputed from the UAVs' held-out logs (client/holdout.py evaluate step)"
    seed = rs.seed if args.seed is None else args.seed
    tuning = seed + 1 if args.tuning_seed is None else args.tuning_seed
    if tuning == seed:
        raise ValueError("--tuning-seed must differ from the evaluation pair seed")
    print("command: python -m bench.safety " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
    kind = (
        f"bandwidth {cal.bandwidth_m:g} m, anchors {cal.grid.cell_m:g} m"
        if isinstance(cal, Calibration)
        else "conformal (the RSRP mode's, common/conformal.py)"
    )
    print(
        f"run {args.run}: model round {meta.round}, scenario {scn.name}, U = {rs.num_uavs}, "
        f"seed {rs.seed}, measurement {spec.measurement}; calibration {source}: {cal.count} "
        f"held-out measurements, {kind}"
    )
    print(
        f"pairs: seed {seed}, slack {SLACK:g} (true region at P0 - {SLACK:g}), >= "
        f"{SLACK_PAIR_M:.0f} m apart where the region allows; truth grid {args.truth_grid}^2 x "
        f"{args.truth_draws} draws; waypoints {args.draws} draws (x8 near a threshold); raster "
        f"{args.raster:g} m, budget {args.budget:g} s, fast mode",
        flush=True,
    )
    truth = truth_grid(scn, n=args.truth_grid, draws=args.truth_draws)
    ps = build_planner_set(spec, weights, scn, args.raster, cal)
    done = [0]

    def tick(n: int) -> None:
        done[0] += n
        print(f"  ... {done[0]} paths, {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)

    res = safety_tradeoff(
        ps,
        scn,
        truth,
        args.p0,
        args.pairs,
        seed,
        tuning,
        args.confidence,
        args.margins,
        args.draws,
        args.budget,
        tick,
        deadline=t0 + 60 * args.max_minutes,
    )
    print(f"best fixed margin: {res.margin_rule}")
    text, ok = render(res, DEFAULT_CONFIDENCE)
    print(text)
    if res.truncated:
        print(f"\nSTOPPED after --max-minutes {args.max_minutes:g}: the tables are partial")
    load1 = os.getloadavg()
    print(
        f"\n{done[0]} paths planned and checked in {time.monotonic() - t0:.0f} s; load average "
        f"{load0[0]:.1f} at the start, {load1[0]:.1f} at the end, on {os.cpu_count()} cores"
    )
    verdict = "PASS" if ok and not res.truncated else "FAIL"
    print(f"{verdict}  every target at c = {DEFAULT_CONFIDENCE:g}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
