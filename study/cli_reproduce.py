"""`uavfl reproduce`: command-line flags for the study in study/reproduce.py."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from uavfl.common.options import Option, add_config_flag, add_options, build, merged

# The study's keys exposed as flags (a --config TOML file takes the same keys); defaults are the
# full study's, --quick has its own.
STUDY_OPTIONS: tuple[Option, ...] = (
    Option("seed", "--seed", "seed of model init, flights, fading and pair draws", "N"),
    Option("scenario", "--scenario", "embedded scenario name or TOML file ('' = paper-18)"),
    Option("num-uavs", "--uavs", "U of the main federation", "U"),
    Option("rounds", "--rounds", "R of the main federation (and of the baselines)", "R"),
    Option("local-steps", "--local-steps", "H of the main federation (and Fig. 4)", "H"),
    Option("measurements", "--measurements", "new measurements per UAV per round", "N"),
    Option("optimizer", "--optimizer", "local optimizer: sgd (the paper's) | momentum | adam"),
    Option("learning-rate", "--lr", "learning rate", "LR"),
    Option("fl-engine", "--fl-engine", "main federation: simulation (Flower) | inprocess"),
    Option("sweep-engine", "--sweep-engine", "Fig. 3/4 sweeps: simulation | inprocess"),
    Option(
        "ray-address",
        "--ray-address",
        "the simulation engine's Ray cluster: HOST:PORT of an existing head or 'auto' "
        "('' = each run's own Ray; see uavfl train --help)",
        "ADDR",
    ),
    Option("sweep-rounds", "--sweep-rounds", "rounds of each sweep run", "R"),
    Option("h-values", "--h-values", "comma-separated H values of Fig. 3", "H,H,..."),
    Option("u-values", "--u-values", "comma-separated U values of Fig. 4", "U,U,..."),
    Option("truth-n", "--truth-grid", "ground-truth grid n (n x n points)", "N"),
    Option("truth-draws", "--truth-draws", "Monte Carlo draws per ground-truth point", "N"),
    Option("eval-grid", "--eval-grid", "the federation's own per-round evaluation grid", "N"),
    Option("raster-m", "--raster", "planner raster cell size (m)", "M"),
    Option("pairs", "--pairs", "random truth-feasible start/goal pairs per P0", "N"),
    Option("p0s", "--p0s", "comma-separated P0 values of the path-safety study", "P,P,..."),
    Option("margins", "--margins", "comma-separated safety margins (plan at P0 - m)", "M,M,..."),
    Option(
        "confidences",
        "--confidences",
        "comma-separated confidences of the calibrated bound in the safety trade-off",
        "C,C,...",
    ),
    Option(
        "margin-grid",
        "--margin-grid",
        "fixed margins the trade-off's best margin is picked from (on other pairs)",
        "M,M,...",
    ),
    Option("waypoint-draws", "--waypoint-draws", "Monte Carlo draws per waypoint check", "N"),
    Option("min-pair-m", "--min-pair-distance", "least start-goal distance (m)", "M"),
    Option("plan-budget-s", "--plan-budget", "planning time budget per path (s)", "S"),
)


def add_parser(sub: Any, name: str, help_text: str) -> None:
    from uavfl.study.config import StudyConfig

    full = StudyConfig(out=Path("."), work=Path("."))
    quick = StudyConfig.quick_defaults(Path("."), Path("."))
    p = sub.add_parser(
        name,
        help=help_text,
        description="Reproduce the paper's figures (2a, 2b, 3, 4, 5) against a Monte Carlo "
        "ground truth, compare federated with centralised and local-only training, and "
        "measure how safe the planned paths are in truth. Writes PNGs and report.md to --out.",
    )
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
    p.add_argument(
        "--no-skies",
        dest="skies",
        action="store_false",
        default=argparse.SUPPRESS,
        help="skip the skies table (link and RSRP modes on paper-18, uma-av-18 and city-18)",
    )
    add_config_flag(p, "study keys (the flag names' keys below)")
    add_options(p, STUDY_OPTIONS, full, alt=quick, alt_label="with --quick")
    p.set_defaults(func=run)


def config_from_args(args: argparse.Namespace) -> Any:
    from uavfl.common.errors import ConfigError
    from uavfl.study.config import StudyConfig

    out = Path(args.out).resolve()
    work = Path(args.work).resolve() if getattr(args, "work", None) else out / "runs"
    if work.exists() and any(work.iterdir()):
        raise ConfigError(f"{work} already holds training runs; choose a new --out (or --work)")
    base = StudyConfig.quick_defaults(out, work) if args.quick else StudyConfig(out, work)
    values = merged(base, STUDY_OPTIONS, args)
    if not getattr(args, "fl_check", True):
        values["fl_check"] = False
    if not getattr(args, "skies", True):
        values["skies"] = False
    for key in ("out", "work", "command"):
        if key in values:
            raise ConfigError(f"--config: {key!r} is set by the command line only")
    values["command"] = "uavfl " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    return build(base, values)


def run(args: argparse.Namespace) -> int:
    from uavfl.study.reproduce import run_study

    print(run_study(config_from_args(args)))
    return 0
