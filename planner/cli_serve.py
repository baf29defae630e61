"""`uavfl serve`: run the planning API (and the console pages) with uvicorn.

Its flags are made from the service's Settings (planner/settings.py), one per field, so a
setting is defined once for the flag, its help and its UAVFL_* variable. Before uvicorn starts,
what can be checked is checked, each failure one line and a non-zero exit: the settings, the
port, the scenario, the model path, and whether the model there can be served on the scenario.
"""

from __future__ import annotations

import argparse
import typing
from typing import TYPE_CHECKING, Any

from pydantic.fields import FieldInfo

from uavfl.common.env import CACHE, SETTINGS_PREFIX

if TYPE_CHECKING:
    from uavfl.planner.settings import Settings


def add_parser(subparsers: Any, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=help_text)
    from uavfl.planner.settings import Settings

    for field, info in Settings.model_fields.items():
        add_setting_flag(p, field, info)
    p.set_defaults(func=run)


def add_setting_flag(p: argparse.ArgumentParser, field: str, info: FieldInfo) -> None:
    """The flag of one Settings field (see planner/settings.py: name, help, type, default). Unset
    flags stay out of the namespace (SUPPRESS), so UAVFL_* environment variables still apply."""
    extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
    flag = extra.get("flag", "--" + field.replace("_", "-"))
    if flag is None:
        return
    env = SETTINGS_PREFIX + field.upper()
    what = f"{info.description} (default: {info.default!r}; env {env})"
    kind: Any = info.annotation
    metavars: dict[Any, str] = {str: "TEXT", int: "N", float: "X"}
    if kind is bool:
        p.add_argument(
            str(flag),
            action=argparse.BooleanOptionalAction,
            default=argparse.SUPPRESS,
            dest=field,
            help=what,
        )
    elif typing.get_origin(kind) is typing.Literal:
        choices = typing.get_args(kind)
        p.add_argument(str(flag), choices=choices, default=argparse.SUPPRESS, dest=field, help=what)
    elif kind in metavars:
        metavar = extra.get("metavar") or metavars[kind]
        p.add_argument(
            str(flag),
            type=kind,
            default=argparse.SUPPRESS,
            dest=field,
            metavar=str(metavar),
            help=what,
        )
    else:  # a new kind of setting needs its flag spelled out here
        raise TypeError(f"Settings.{field}: no flag for type {kind!r}")


def run(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from uavfl.planner.model_store import check_source
    from uavfl.planner.rastercache import default_cache_dir

    settings, overrides = checked_settings(args)
    waiting = check_source(settings.model)  # ConfigError when no model can appear there
    scenario, note = pin_scenario(settings)
    # Every process plans over the scenario decided here, whatever the model file is by then.
    settings = settings.model_copy(update={"scenario": scenario})
    overrides["scenario"] = scenario
    # numba's compiled kernels go to the cache folder too (a non-root container can write it),
    # unless NUMBA_CACHE_DIR says otherwise; set before any kernel module is imported.
    cache = Path(settings.cache) if settings.cache else default_cache_dir()
    os.environ.setdefault("NUMBA_CACHE_DIR", str(cache / "numba"))
    os.environ[CACHE] = str(cache)
    announce(settings, note, waiting)
    serve(settings, overrides)
    return 0


def checked_settings(args: argparse.Namespace) -> tuple[Settings, dict[str, Any]]:
    """The Settings of these flags over the UAVFL_* environment, and the flags given; a
    ConfigError for a bad setting or a port that is taken."""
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
    return settings, overrides


def announce(settings: Settings, *lines: str | None) -> None:
    """The start-up lines: where the service listens, a warning without a key off loopback,
    then `lines` (the scenario, the model being waited for)."""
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
    for line in lines:
        if line is not None:
            print(f"uavfl serve: {line}", flush=True)


def serve(settings: Settings, overrides: dict[str, Any]) -> None:
    """uvicorn on the app: built here for one process; with --workers N each worker builds its
    own from the environment, so the flags given are handed over as UAVFL_* variables."""
    import logging
    import os

    import uvicorn

    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    tls: dict[str, Any] = {}
    if settings.ssl_certfile:
        tls = {"ssl_certfile": settings.ssl_certfile, "ssl_keyfile": settings.ssl_keyfile}
    if settings.workers > 1:
        for k, v in overrides.items():
            os.environ[SETTINGS_PREFIX + k.upper()] = str(v)
        uvicorn.run(
            "uavfl.planner.service:app_from_env",
            factory=True,
            host=settings.host,
            port=settings.port,
            workers=settings.workers,
            log_level=settings.log_level,
            **tls,
        )
        return
    from uavfl.planner.service import create_app

    app = create_app(settings)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=settings.log_level, **tls)


def pin_scenario(settings: Settings) -> tuple[str, str]:
    """The scenario to serve (its name, or the TOML file given) and the line that says so.

    Without --scenario it is the model file's own when that is an embedded scenario. A model
    file whose scenario cannot be found is a ConfigError (the service would only refuse it), as
    is a bad --scenario (ScenarioError, here and not in every worker); a model of another
    scenario than the --scenario given is said at once (it is refused until one of that
    scenario replaces it)."""
    from uavfl.common.errors import ConfigError
    from uavfl.common.scenario import EMBEDDED
    from uavfl.planner.model_scenario import model_scenario, service_scenario
    from uavfl.planner.model_store import resolve_target

    scn = service_scenario(settings.scenario, settings.model)
    named = model_scenario(settings.model)
    if named is not None and named[1] != scn.sha256:
        trained = (
            f"the model at {resolve_target(settings.model)} was trained on scenario "
            f"{named[0]} ({named[1][:12]})"
        )
        if not settings.scenario:
            raise ConfigError(
                f"{trained}, which is none of the embedded scenarios ({', '.join(EMBEDDED)}) "
                "as they are now: give its TOML file with --scenario"
            )
        return settings.scenario, (
            f"WARNING: {trained}, not on {scn.name} ({scn.sha256[:12]}): it is refused until "
            f"a model of {scn.name} replaces it"
        )
    if settings.scenario:
        return settings.scenario, f"planning over scenario {scn.name}"
    if named is not None:
        return scn.name, f"planning over scenario {scn.name} (the model's own)"
    return scn.name, (
        f"planning over scenario {scn.name} (no --scenario given and no readable model there "
        "yet: a model of another scenario will be refused)"
    )
