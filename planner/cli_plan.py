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
        "--json", action="store_true", help="print the service's JSON answer instead of a table"
    )
    p.set_defaults(func=run)


def _explain_422(detail: Any) -> str:
    if isinstance(detail, dict):
        out = f"{detail.get('reason')}: {detail.get('message')}"
        if detail.get("min_feasible_p0") is not None:
            out += f" (least feasible p0: {detail['min_feasible_p0']})"
        return out
    if isinstance(detail, list):
        return "invalid request: " + "; ".join(
            f"{d.get('field') or d.get('loc')}: {d.get('msg')}" for d in detail
        )
    return str(detail)


def run(args: argparse.Namespace) -> int:
    import httpx
    from rich.console import Console
    from rich.table import Table

    from uavfl.cli import UserError

    body: dict[str, Any] = {
        "start": args.start,
        "goal": args.goal,
        "p0": args.p0,
        "mode": args.mode,
        "seed": args.seed,
    }
    if args.budget is not None:
        body["time_budget_s"] = args.budget
    url = args.url.rstrip("/") + "/plan"
    try:
        r = httpx.post(url, json=body, timeout=args.timeout)
    except httpx.ConnectError:
        raise UserError(
            f"cannot reach the planning service at {args.url}: is `uavfl serve` running there?"
        ) from None
    except httpx.TimeoutException:
        raise UserError(
            f"the planning service at {args.url} did not answer within {args.timeout:g} s"
        ) from None
    except httpx.HTTPError as err:
        raise UserError(f"request to {url} failed: {err}") from None
    try:
        data = r.json()
    except ValueError:
        raise UserError(
            f"{url} answered {r.status_code} with non-JSON content: is this a uavfl service?"
        ) from None
    if r.status_code == 422:
        if args.json:
            print(json.dumps(data, indent=2))
        raise UserError(_explain_422(data.get("detail")))
    if r.status_code == 503:
        raise UserError(
            f"the service has no model yet: {data.get('detail', {}).get('message', data)}"
        )
    if r.status_code != 200:
        raise UserError(f"{url} answered {r.status_code}: {data}")
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    console = Console()
    t = Table(title=f"path {tuple(args.start)} -> {tuple(args.goal)} at p0 = {args.p0:g}")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    wp = data["waypoints"]
    rows = [
        ("waypoints", str(len(wp))),
        ("length", f"{data['length_m']:.1f} m"),
        ("flight time", f"{data['flight_time_s']:.1f} s"),
        ("max outage", f"{data['max_outage']:.4f}"),
        ("max step", f"{data['max_step_m']:.2f} m"),
        ("mode", data["mode"]),
        ("iterations", str(data["iterations"])),
        ("planning time", f"{data['planning_ms']:.1f} ms"),
        ("model", f"{data['model']['version']} (round {data['model']['round']})"),
        ("first waypoints", ", ".join(f"({x:.0f}, {y:.0f})" for x, y in wp[:3])),
        ("last waypoints", ", ".join(f"({x:.0f}, {y:.0f})" for x, y in wp[-3:])),
    ]
    for k, v in rows:
        t.add_row(k, v)
    console.print(t)
    return 0
