"""The `uavfl` command: one entry point, one subcommand per job, heavy imports deferred."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# subcommand -> module that defines `add_parser(subparsers)`; imported only when needed so
# `uavfl --help` and `uavfl plan` stay fast (no torch, no flwr).
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "train": ("uavfl.server.cli_train", "train the global outage model with real Flower processes"),
    "node": ("uavfl.client.cli_node", "run one UAV: its UAV process and its Flower SuperNode"),
    "submit": ("uavfl.server.cli_submit", "submit a training run to a running SuperLink"),
    "serve": ("uavfl.planner.cli", "serve the planning API (and console) for a trained model"),
    "plan": ("uavfl.planner.cli_plan", "ask a running planning service for a path"),
    "demo": ("uavfl.study.cli_demo", "the main job end to end: train, serve, plan, draw"),
    "reproduce": ("uavfl.study.cli_reproduce", "reproduce the paper's figures and comparisons"),
}


class UserError(Exception):
    """An error the user can fix; printed without a traceback, exit code 2."""


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uavfl",
        description="Federated radio mapping and connectivity-aware path planning for "
        "cellular-connected UAVs (Khamidehi & Sousa 2020).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        if name == only:
            importlib.import_module(module).add_parser(sub, name, help_text)
        else:
            sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    first = next((a for a in args_list if not a.startswith("-")), None)
    only = first if first in SUBCOMMANDS else None
    parser = build_parser(only)
    args = parser.parse_args(args_list)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as err:
        print(f"uavfl {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"uavfl {args.command}: interrupted", file=sys.stderr)
        return 130
