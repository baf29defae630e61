"""One mechanism from command-line flags and TOML keys to a frozen config dataclass.

A config is a frozen dataclass whose fields are the TOML keys with underscores. A table of
`Option`s says which keys a command exposes as flags and how each is explained. Values merge
as defaults < `--config FILE` < flags; every error names the key (or flag) and what to do.
`uavfl train`, `submit`, `demo` (RunSettings) and `reproduce` (StudyConfig) all use it;
`serve` keeps pydantic-settings (environment variables as well as flags).
"""

from __future__ import annotations

import argparse
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, TypeVar

from uavfl.common.errors import ConfigError

T = TypeVar("T")


@dataclass(frozen=True)
class Option:
    """A config key exposed as a flag: `--flag VALUE` sets `key` (dashed TOML name)."""

    key: str
    flag: str
    help: str
    metavar: str | None = None

    @property
    def field(self) -> str:
        return self.key.replace("-", "_")


def coerce(key: str, value: Any, default: Any) -> Any:
    """`value` (from TOML or a flag's text) as the type of `default`, or a ConfigError."""
    try:
        if isinstance(default, bool):
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "false"):
                return value.lower() == "true"
        elif isinstance(default, int):
            if isinstance(value, int) and not isinstance(value, bool):
                return value
            if isinstance(value, str):
                return int(value)
        elif isinstance(default, float):
            if isinstance(value, int | float | str) and not isinstance(value, bool):
                out = float(value)
                if not math.isfinite(out):
                    raise ConfigError(f"{key} must be a finite number, got {value!r}")
                return out
        elif isinstance(default, str):
            if isinstance(value, str):
                return value
        elif isinstance(default, Path):
            if isinstance(value, str | Path):
                return Path(value)
        elif isinstance(default, tuple):
            item = type(default[0]) if default else float
            if isinstance(value, str):
                value = [v for v in value.split(",") if v.strip()]
            if isinstance(value, list | tuple) and value:
                return tuple(coerce(key, v, item(0)) for v in value)
        else:
            return value
    except ConfigError:
        raise
    except ValueError:
        pass
    want = _kind(default)
    raise ConfigError(f"{key} must be {want}, got {value!r}")


def _kind(default: Any) -> str:
    if isinstance(default, bool):
        return "true or false"
    if isinstance(default, int):
        return "an integer"
    if isinstance(default, float):
        return "a number"
    if isinstance(default, tuple):
        return "a comma-separated list" + (f" of {_kind(default[0])}s" if default else "")
    return "a string"


def add_config_flag(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help=f"TOML file with {what}; flags override it",
    )


def add_options(
    parser: argparse.ArgumentParser,
    options: Sequence[Option],
    defaults: Any,
    alt: Any = None,
    alt_label: str = "",
) -> None:
    """One flag per option; unset flags stay None so they do not override the file.

    `alt` is a second set of defaults shown in the help (e.g. those of `--quick`).
    """

    def show(v: Any) -> str:
        return ",".join(map(str, v)) if isinstance(v, tuple) else repr(v)

    for opt in options:
        shown = show(getattr(defaults, opt.field))
        if alt is not None:
            shown += f"; {alt_label}: {show(getattr(alt, opt.field))}"
        parser.add_argument(
            opt.flag,
            dest=opt.field,
            default=None,
            metavar=opt.metavar or opt.field.upper(),
            help=f"{opt.help} (key {opt.key}; default: {shown})",
        )


def read_table(path: Path, table: Sequence[str] = ()) -> dict[str, Any]:
    """The keys of a TOML file: its `table` (e.g. tool.flwr.app.config) if present, else the top."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"--config {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"--config {path}: cannot read it ({err})") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"--config {path}: not valid TOML ({err})") from None
    sub: Any = data
    for name in table:
        if not isinstance(sub, dict) or name not in sub:
            return data
        sub = sub[name]
    return dict(sub)


def merged(
    current: Any, options: Sequence[Option], args: argparse.Namespace, table: Sequence[str] = ()
) -> dict[str, Any]:
    """The fields to change on `current`: the `--config` file's keys, then the flags given."""
    known = {f.name for f in fields(current)}
    values: dict[str, Any] = {}
    path = getattr(args, "config", None)
    if path is not None:
        for key, value in read_table(path, table).items():
            name = key.replace("-", "_")
            if name not in known or isinstance(value, dict):
                raise ConfigError(f"--config {path}: unknown key {key!r}")
            values[name] = coerce(key, value, getattr(current, name))
    for opt in options:
        text = getattr(args, opt.field, None)
        if text is not None:
            values[opt.field] = coerce(opt.flag, text, getattr(current, opt.field))
    return values


def build(current: T, values: Mapping[str, Any]) -> T:
    """`current` with `values` replaced; a validation failure is a ConfigError."""
    try:
        return replace(current, **values)  # type: ignore[type-var]
    except ConfigError:
        raise
    except (ValueError, TypeError) as err:
        raise ConfigError(f"bad settings: {err}") from None


def resolve(
    cls: type[T],
    options: Sequence[Option],
    args: argparse.Namespace,
    base: T | None = None,
    table: Sequence[str] = (),
) -> T:
    """defaults (or `base`) < the `--config` file's keys < the flags that were given."""
    current = base if base is not None else cls()
    return build(current, merged(current, options, args, table))
