"""`uavfl plan`: ask a running planning service for a path and print it as a table (or JSON)."""

from __future__ import annotations

import argparse
import json
from typing import Any


def add_parser(subparsers: Any, name: str, help_text: str) -> None:
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=help_text,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--url", default="http://127.0.0.1:8000", help="base URL of `uavfl serve`")
    p.add_argument(
        "--start", nargs=2, type=float, required=True, metavar=("X", "Y"), help="start in metres"
    )
    p.add_argument(
        "--goal", nargs=2, type=float, required=True, metavar=("X", "Y"), help="goal in metres"
    )
    p.add_argument("--p0", type=float, required=True, help="outage threshold P0 in (0, 1)")
    p.add_argument(
        "--confidence",
        type=confidence_arg,
        default=0.95,
        metavar="C|off",
        help="plan on the calibrated upper bound at confidence C in (0.5, 1); 'off': on the "
        "predicted outage alone (the paper's planner)",
    )
    p.add_argument("--mode", choices=["fast", "paper"], default="fast", help="RRT* variant")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same path)")
    p.add_argument(
        "--budget",
        type=float,
        default=None,
        help="time budget in seconds (service default if unset)",
    )
    p.add_argument("--timeout", type=float, default=60.0, help="HTTP timeout in seconds")
    p.add_argument(
        "--api-key-file",
        default=None,
        help="file whose first line is the service's API key (else env UAVFL_API_KEY, if set)",
    )
    p.add_argument(
        "--cafile", default=None, help="CA certificate to verify an https:// service with"
    )
    p.add_argument(
        "--json", action="store_true", help="print the service's JSON answer instead of a table"
    )
    p.set_defaults(func=run)


def confidence_arg(raw: str) -> float | None:
    """--confidence: a number in (0.5, 1), or off/none/null."""
    if raw.strip().lower() in ("off", "none", "null"):
        return None
    try:
        c = float(raw)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{raw!r} is not a number in (0.5, 1) or 'off'") from None
    if not 0.5 < c < 1.0:
        raise argparse.ArgumentTypeError(f"{raw} is outside (0.5, 1) (or use 'off')")
    return c


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from uavfl.common.errors import PlanFailure
    from uavfl.planner.remote import plan_table, request_plan, waypoint_table

    body: dict[str, Any] = {
        "start": args.start,
        "goal": args.goal,
        "p0": args.p0,
        "mode": args.mode,
        "seed": args.seed,
        "confidence": args.confidence,
    }
    if args.budget is not None:
        body["time_budget_s"] = args.budget
    from pathlib import Path

    from uavfl.common import env
    from uavfl.common.errors import ConfigError

    key = env.api_key()
    if args.api_key_file:
        try:
            key = Path(args.api_key_file).read_text().splitlines()[0].strip()
        except (OSError, IndexError):
            raise ConfigError(f"--api-key-file {args.api_key_file}: no key there") from None
    try:
        data = request_plan(args.url, body, args.timeout, api_key=key, verify=args.cafile or True)
    except PlanFailure as err:
        if args.json:
            print(err.detail)
        raise
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    conf = "off" if args.confidence is None else f"{args.confidence:g}"
    title = f"path {tuple(args.start)} -> {tuple(args.goal)} at p0 = {args.p0:g}, confidence {conf}"
    console = Console()
    console.print(plan_table(data, title))
    console.print(waypoint_table(data))
    return 0
