"""`uavfl reproduce`: command-line flags for the study in server/reproduce.py."""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

# flag -> (StudyConfig field, kind, help); defaults are the full study's, --quick has its own.
FLAGS: dict[str, tuple[str, str, str]] = {
    "--seed": ("seed", "int", "seed of model init, flights, fading and pair draws"),
    "--scenario": ("scenario", "str", "scenario TOML file (empty: the embedded paper layout)"),
    "--uavs": ("num_uavs", "int", "U of the main federation"),
    "--rounds": ("rounds", "int", "R of the main federation (and of the baselines)"),
    "--local-steps": ("local_steps", "int", "H of the main federation (and Fig. 4)"),
    "--measurements": ("measurements", "int", "new measurements per UAV per round"),
    "--optimizer": ("optimizer", "str", "local optimizer: sgd (the paper's) | momentum | adam"),
    "--lr": ("learning_rate", "float", "learning rate"),
    "--fl-engine": ("fl_engine", "str", "main federation: simulation (Flower) | inprocess"),
    "--sweep-engine": ("sweep_engine", "str", "Fig. 3/4 sweeps: simulation | inprocess"),
    "--sweep-rounds": ("sweep_rounds", "int", "rounds of each sweep run"),
    "--h-values": ("h_values", "ints", "comma-separated H values of Fig. 3"),
    "--u-values": ("u_values", "ints", "comma-separated U values of Fig. 4"),
    "--truth-grid": ("truth_n", "int", "ground-truth grid n (n x n points)"),
    "--truth-draws": ("truth_draws", "int", "Monte Carlo draws per ground-truth point"),
    "--eval-grid": ("eval_grid", "int", "the federation's own per-round evaluation grid"),
    "--raster": ("raster_m", "float", "planner raster cell size (m)"),
    "--pairs": ("pairs", "int", "random truth-feasible start/goal pairs per P0"),
    "--p0s": ("p0s", "floats", "comma-separated P0 values of the path-safety study"),
    "--margins": ("margins", "floats", "comma-separated safety margins (plan at P0 - margin)"),
    "--waypoint-draws": ("waypoint_draws", "int", "Monte Carlo draws per waypoint check"),
    "--min-pair-distance": ("min_pair_m", "float", "least start-goal distance (m)"),
    "--plan-budget": ("plan_budget_s", "float", "planning time budget per path (s)"),
}


def _parse(kind: str, text: str) -> Any:
    if kind == "int":
        return int(text)
    if kind == "float":
        return float(text)
    if kind == "ints":
        return tuple(int(t) for t in text.split(",") if t.strip())
    if kind == "floats":
        return tuple(float(t) for t in text.split(",") if t.strip())
    return text


def add_parser(sub: Any, name: str, help_text: str) -> None:
    from uavfl.study.reproduce import StudyConfig

    full = StudyConfig(out=Path("."), work=Path("."))
    quick = StudyConfig.quick_defaults(Path("."), Path("."))
    p = sub.add_parser(
        name,
        help=help_text,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Reproduce the paper's figures (2a, 2b, 3, 4, 5) against a Monte Carlo "
        "ground truth, compare federated with centralised and local-only training, and "
        "measure how safe the planned paths are in truth. Writes PNGs and report.md to --out.",
    )
    # SUPPRESS: flags whose defaults depend on --quick say so in their help text instead of
    # the formatter's "(default: None)".
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        default=argparse.SUPPRESS,
        help="folder for the figures + report.md",
    )
    p.add_argument(
        "--work",
        type=Path,
        default=argparse.SUPPRESS,
        help="folder for the training runs (default: OUT/runs; must not hold runs yet)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="reduced sizes (a few minutes): every figure and table, small numbers",
    )
    p.add_argument(
        "--no-fl-check",
        dest="fl_check",
        action="store_false",
        default=argparse.SUPPRESS,
        help="skip re-running the federation in-process to check the baseline harness",
    )
    for flag, (fname, _kind, text) in FLAGS.items():
        d_full, d_quick = getattr(full, fname), getattr(quick, fname)
        show = lambda v: ",".join(map(str, v)) if isinstance(v, tuple) else repr(v)  # noqa: E731
        p.add_argument(
            flag,
            dest=fname,
            default=argparse.SUPPRESS,
            help=f"{text} (default: {show(d_full)}; with --quick: {show(d_quick)})",
        )
    p.set_defaults(func=run)


def config_from_args(args: argparse.Namespace) -> Any:
    from uavfl.cli import UserError
    from uavfl.study.reproduce import StudyConfig

    out = Path(args.out).resolve()
    work = Path(args.work).resolve() if getattr(args, "work", None) else out / "runs"
    if work.exists() and any(work.iterdir()):
        raise UserError(f"{work} already holds training runs; choose a new --out (or --work)")
    base = StudyConfig.quick_defaults(out, work) if args.quick else StudyConfig(out, work)
    over: dict[str, Any] = {}
    known = {f.name for f in fields(StudyConfig)}
    for flag, (fname, kind, _text) in FLAGS.items():
        raw = getattr(args, fname, None)
        if raw is None:
            continue
        assert fname in known
        try:
            over[fname] = _parse(kind, raw)
        except ValueError:
            raise UserError(f"{flag}: cannot read {raw!r} as {kind}") from None
    if not getattr(args, "fl_check", True):
        over["fl_check"] = False
    cmd = "uavfl " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    try:
        return replace(base, **over, command=cmd)
    except ValueError as err:
        raise UserError(str(err)) from None


def run(args: argparse.Namespace) -> int:
    from uavfl.cli import UserError
    from uavfl.server.launcher import LaunchError
    from uavfl.study.reproduce import run_study

    cfg = config_from_args(args)
    try:
        report = run_study(cfg)
    except LaunchError as err:
        raise UserError(f"a training run failed: {err}") from None
    print(report)
    return 0
