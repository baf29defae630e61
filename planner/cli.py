"""`uavfl serve`: run the planning API (and the console pages) with uvicorn."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(subparsers: Any, name: str, help_text: str) -> None:
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=help_text,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--model",
        default=None,
        help="model file, or training output folder (its global_model.safetensors is served and "
        "followed; the service starts even before the first model exists). Env: UAVFL_MODEL",
    )
    p.add_argument(
        "--host", default=None, help="address to bind (env UAVFL_HOST; 127.0.0.1 if unset)"
    )
    p.add_argument("--port", type=int, default=None, help="port (env UAVFL_PORT; 8000 if unset)")
    p.add_argument(
        "--budget", type=float, default=None, help="default planning time budget in seconds"
    )
    p.add_argument(
        "--max-budget", type=float, default=None, help="largest time budget a request may ask for"
    )
    p.add_argument("--max-batch", type=int, default=None, help="most points per POST /outage")
    p.add_argument(
        "--raster-m", type=float, default=None, help="raster cell size of the search in metres"
    )
    p.add_argument(
        "--poll", type=float, default=None, help="seconds between checks for a newer model file"
    )
    p.add_argument(
        "--scenario", default=None, help="scenario TOML (step bound, speed); default: the paper's"
    )
    p.add_argument(
        "--log-level",
        default="info",
        choices=["debug", "info", "warning", "error"],
        help="uvicorn log level",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from common.cli import UserError
    from common.scenario import ScenarioError

    overrides = {
        k: v
        for k, v in {
            "model": args.model,
            "host": args.host,
            "port": args.port,
            "default_budget_s": args.budget,
            "max_budget_s": args.max_budget,
            "max_batch": args.max_batch,
            "raster_m": args.raster_m,
            "poll_s": args.poll,
            "scenario": args.scenario,
        }.items()
        if v is not None
    }
    from planner.settings import Settings

    try:
        settings = Settings(**overrides)
    except ValidationError as err:
        msgs = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())
        raise UserError(f"bad setting: {msgs}") from None
    import logging

    import uvicorn

    from planner.service import create_app

    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    try:
        app = create_app(settings)
    except ScenarioError as err:
        raise UserError(str(err)) from None
    print(
        f"uavfl serve: model {settings.model} on http://{settings.host}:{settings.port} "
        "(docs at /docs)",
        flush=True,
    )
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level)
    return 0
