"""The `uavfl` command: one entry point, one subcommand per job, heavy imports deferred.

This is the top of the layers: it is the only module that imports every package's CLI.
Every failure reaches the user as one line on stderr (`uavfl CMD: error: ...`) and a
non-zero exit code; `uavfl --debug CMD ...` adds the details and, for an unexpected error,
the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from collections.abc import Sequence
from typing import NoReturn

from uavfl.common.errors import UavflError

# subcommand -> module that defines `add_parser(subparsers, name, help)`; imported only when
# needed so `uavfl --help` and `uavfl plan` stay fast (no torch, no flwr).
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "train": ("uavfl.server.cli_train", "train the global outage model with real Flower processes"),
    "node": ("uavfl.client.cli_node", "run one UAV: its UAV process and its Flower SuperNode"),
    "submit": ("uavfl.server.cli_submit", "submit a training run to a running SuperLink"),
    "serve": (
        "uavfl.planner.cli_serve",
        "serve the planning API (and console) for a trained model",
    ),
    "plan": ("uavfl.planner.cli_plan", "ask a running planning service for a path"),
    "demo": ("uavfl.study.cli_demo", "the main job end to end: train, serve, plan, draw"),
    "reproduce": ("uavfl.study.cli_reproduce", "reproduce the paper's figures and comparisons"),
    "scenarios": ("uavfl.cli_scenarios", "list the embedded worlds (or print one as TOML)"),
}


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error: what was wrong and where the help is."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(only: str | None = None) -> Parser:
    parser = Parser(
        prog="uavfl",
        description="Federated radio mapping and connectivity-aware path planning for "
        "cellular-connected UAVs (Khamidehi & Sousa 2020).",
    )
    parser.add_argument(
        "--debug",
        action="store_true",
        help="on an error, print its details and the traceback as well as the one-line message",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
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
    prog = f"uavfl {args.command}"
    try:
        return int(args.func(args) or 0)
    except UavflError as err:
        if args.debug and err.detail:
            print(err.detail, file=sys.stderr)
        if args.debug:
            traceback.print_exc()
        print(f"{prog}: error: {_one_line(str(err))}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # a bug: still one line, the traceback on request
        if args.debug:
            traceback.print_exc()
        print(
            f"{prog}: internal error: {type(err).__name__}: {_one_line(str(err))} "
            "(run with `uavfl --debug` for the traceback and report it)",
            file=sys.stderr,
        )
        return 1


def _one_line(text: str) -> str:
    return " ".join(text.split())
