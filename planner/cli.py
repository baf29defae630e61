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
    from uavfl.planner.settings import Settings

    fields = Settings.model_fields

    def opt(flag: str, setting: str, kind: type, what: str) -> None:
        # Unset flags stay out of the namespace so UAVFL_* environment variables still apply.
        p.add_argument(
            flag,
            type=kind,
            default=argparse.SUPPRESS,
            dest=setting,
            help=f"{what} (default: {fields[setting].default!r}; env UAVFL_{setting.upper()})",
        )

    opt(
        "--model",
        "model",
        str,
        "model file, or training output folder whose "
        "global_model.safetensors is served and followed (the service starts before it exists)",
    )
    opt("--host", "host", str, "address to bind")
    opt("--port", "port", int, "port")
    opt("--budget", "default_budget_s", float, "default planning time budget in seconds")
    opt("--max-budget", "max_budget_s", float, "largest time budget a request may ask for")
    opt("--max-batch", "max_batch", int, "most points per POST /outage")
    opt("--raster-m", "raster_m", float, "raster cell size of the search in metres")
    opt("--poll", "poll_s", float, "seconds between checks for a newer model file")
    opt(
        "--scenario",
        "scenario",
        str,
        "scenario name or TOML file: the area, step bound and speed ('' = paper-18)",
    )
    p.add_argument(
        "--log-level",
        default="info",
        choices=["debug", "info", "warning", "error"],
        help="uvicorn log level",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import logging
    import socket

    from pydantic import ValidationError

    from uavfl.common.errors import ConfigError
    from uavfl.planner.settings import Settings

    # Flags that were given (unset ones are suppressed, so UAVFL_* variables still apply).
    overrides = {k: v for k, v in vars(args).items() if k in Settings.model_fields}
    try:
        settings = Settings(**overrides)
    except ValidationError as err:
        msgs = "; ".join(
            (f"{'.'.join(map(str, e['loc']))}: " if e["loc"] else "") + e["msg"]
            for e in err.errors()
        )
        raise ConfigError(f"bad setting: {msgs}") from None
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((settings.host, settings.port))
        except OSError as err:
            raise ConfigError(
                f"cannot listen on {settings.host}:{settings.port} ({err.strerror}): "
                "pick another --port"
            ) from None
    import uvicorn

    from uavfl.planner.service import create_app

    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    app = create_app(settings)
    print(
        f"uavfl serve: model {settings.model} on http://{settings.host}:{settings.port} "
        "(docs at /docs)",
        flush=True,
    )
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level)
    return 0
