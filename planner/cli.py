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
    opt("--host", "host", str, "address to bind (anything but loopback: set an API key and TLS)")
    opt("--port", "port", int, "port")
    opt(
        "--workers",
        "workers",
        int,
        "server processes (each follows the model and swaps it itself; ~1 per core)",
    )
    opt(
        "--api-key-file",
        "api_key_file",
        str,
        "file whose first line is the bearer API key (or the key itself in env UAVFL_API_KEY)",
    )
    opt("--ssl-certfile", "ssl_certfile", str, "PEM certificate: serve HTTPS (with --ssl-keyfile)")
    opt("--ssl-keyfile", "ssl_keyfile", str, "PEM private key of --ssl-certfile")
    opt("--max-body-bytes", "max_body_bytes", int, "largest request body (413 above)")
    opt("--cache", "cache", str, "cache folder for compiled kernels and model rasters")
    opt("--budget", "default_budget_s", float, "default planning time budget in seconds")
    opt("--max-budget", "max_budget_s", float, "largest time budget a request may ask for")
    opt("--max-batch", "max_batch", int, "most points per POST /outage")
    opt("--raster-m", "raster_m", float, "raster cell size of the search in metres")
    opt("--poll", "poll_s", float, "seconds between checks for a newer model file")
    opt(
        "--torch-threads",
        "torch_threads",
        int,
        "torch threads per server process for requests (1 is best under load; a model's "
        "raster has its own: --raster-threads)",
    )
    opt(
        "--raster-threads",
        "raster_threads",
        int,
        "torch threads for a model's raster (0 = the cores other processes leave idle, "
        "re-decided every 0.25 s; the default)",
    )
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
    import os
    import socket
    from pathlib import Path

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
    from uavfl.common.scenario import load_scenario
    from uavfl.planner.model_store import check_source

    load_scenario(settings.scenario or None)  # a bad scenario fails here, not in every worker

    waiting = check_source(settings.model)  # ConfigError when no model can appear there
    from uavfl.planner.rastercache import default_cache_dir

    # numba's compiled kernels go to the cache folder too (a non-root container can write it),
    # unless NUMBA_CACHE_DIR says otherwise; set before any kernel module is imported.
    cache = Path(settings.cache) if settings.cache else default_cache_dir()
    os.environ.setdefault("NUMBA_CACHE_DIR", str(cache / "numba"))
    os.environ["UAVFL_CACHE"] = str(cache)
    import uvicorn

    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    scheme = "https" if settings.ssl_certfile else "http"
    auth = "API key required" if settings.resolved_api_key() else "no API key"
    print(
        f"uavfl serve: model {settings.model} on {scheme}://{settings.host}:{settings.port} "
        f"({settings.workers} worker{'s' if settings.workers > 1 else ''}, {auth}; "
        "docs at /docs)",
        flush=True,
    )
    if not settings.loopback and not settings.resolved_api_key():
        print(
            f"uavfl serve: WARNING: listening on {settings.host} without an API key: anyone who "
            "can reach it may use it (set --api-key-file or UAVFL_API_KEY, and TLS)",
            flush=True,
        )
    if waiting:
        print(f"uavfl serve: {waiting}", flush=True)
    tls: dict[str, Any] = {}
    if settings.ssl_certfile:
        tls = {"ssl_certfile": settings.ssl_certfile, "ssl_keyfile": settings.ssl_keyfile}
    if settings.workers > 1:
        # Every worker builds its own app from the environment: hand the flags over as UAVFL_*.
        for k, v in overrides.items():
            os.environ[f"UAVFL_{k.upper()}"] = str(v)
        os.environ["UAVFL_LOG_LEVEL"] = args.log_level
        uvicorn.run(
            "uavfl.planner.service:app_from_env",
            factory=True,
            host=settings.host,
            port=settings.port,
            workers=settings.workers,
            log_level=args.log_level,
            **tls,
        )
        return 0
    from uavfl.planner.service import create_app

    app = create_app(settings)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level, **tls)
    return 0
