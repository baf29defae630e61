"""`uavfl scenarios`: list the embedded worlds (name, model, sites and cells, file, sha256), or
print one of them as TOML, the starting point for a scenario file of one's own."""

from __future__ import annotations

import argparse
import json
from importlib import resources
from pathlib import Path
from typing import Any

from uavfl.common.errors import ConfigError
from uavfl.common.scenario import DEFAULT_SCENARIO_NAME, EMBEDDED, Scenario, load_scenario


def add_parser(subparsers: Any, name: str, help_text: str) -> None:
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=f"{help_text}. Any command's --scenario takes one of these names or a TOML "
        "file; `uavfl scenarios NAME > my.toml` gives a file to start from.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "name", nargs="?", default=None, help="print this embedded scenario's TOML file instead"
    )
    p.add_argument("--json", action="store_true", help="one JSON object per world, as a list")
    p.set_defaults(func=run)


def _file(name: str) -> Path:
    return Path(str(resources.files("uavfl.common").joinpath("scenarios", EMBEDDED[name])))


def describe(path: Path) -> str:
    """The file's first comment line (its own summary), up to a colon."""
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            text = line.lstrip("#").strip()
            return text.split(": ")[0].rstrip(".")
        if line.strip():
            break
    return ""


def summary(name: str, scn: Scenario) -> dict[str, Any]:
    path = _file(name)
    return {
        "name": name,
        "model": scn.model,
        "fading": scn.fading,
        "sites": len(scn.gbs),
        "cells": scn.n_cells,
        "area_m": [scn.width_m, scn.length_m],
        "altitude_m": scn.altitude_m,
        "file": str(path),
        "sha256": scn.sha256,
        "default": name == DEFAULT_SCENARIO_NAME,
        "description": describe(path),
    }


def run(args: argparse.Namespace) -> int:
    if args.name is not None:
        if args.name not in EMBEDDED:
            raise ConfigError(
                f"no embedded scenario '{args.name}'; the embedded ones are "
                f"{', '.join(EMBEDDED)} (`uavfl scenarios` lists them)"
            )
        print(_file(args.name).read_text(encoding="utf-8"), end="")
        return 0
    rows = [summary(name, load_scenario(name)) for name in EMBEDDED]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    head = ("name", "model", "fading", "sites", "cells", "file", "sha256", "description")
    table = [
        (
            r["name"] + (" *" if r["default"] else ""),
            r["model"],
            r["fading"],
            str(r["sites"]),
            str(r["cells"]),
            Path(r["file"]).name,
            r["sha256"][:12],
            r["description"],
        )
        for r in rows
    ]
    widths = [max(len(h), *(len(t[i]) for t in table)) for i, h in enumerate(head)]
    for line in (head, *table):
        print("  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip())
    print(f"\n* the default (no --scenario). Files in {_file(DEFAULT_SCENARIO_NAME).parent}")
    return 0
