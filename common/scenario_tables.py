"""Checking a scenario file's tables: types, ranges, and the key named in every message."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from uavfl.common.antenna import Antenna
from uavfl.common.city import CitySpec
from uavfl.common.errors import ScenarioError

POSITIVE_KEYS = {
    "width_m",
    "length_m",
    "altitude_m",
    "v_max_mps",
    "delta_s",
    "gamma_th",
    "noise_w",
    "carrier_hz",
    "eta_los",
    "eta_nlos",
}
GBS_KEYS = {"x_m", "y_m", "height_m", "power_w"}
# Sub-tables that build a dataclass: key -> kind ("int", "bool", "pos" = number > 0, "num",
# "str", "angles" = list of numbers).
SUBTABLES: dict[str, dict[str, str]] = {
    "shadowing": {
        "enabled": "bool",
        "seed": "int",
        "los_decorrelation_m": "pos",
        "nlos_decorrelation_m": "pos",
        "los_state_decorrelation_m": "pos",
    },
    "antenna": {
        "sectors": "int",
        "boresight_deg": "angles",
        "elements": "int",
        "spacing_wavelengths": "pos",
        "downtilt_deg": "num",
    },
    "city": {
        "alpha": "pos",
        "beta_per_km2": "pos",
        "gamma_m": "pos",
        "seed": "int",
        "max_height_m": "pos",
        "resolution_m": "pos",
        "buildings_file": "str",
        "clip_tall_buildings": "bool",
    },
}


def number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{where}: expected a number, got {type(value).__name__} {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ScenarioError(f"{where}: must be finite, got {value!r}")
    return out


def typed(kind: str, value: Any, where: str) -> Any:
    if kind == "bool":
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: expected true or false, got {value!r}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where}: expected an integer, got {value!r}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: expected a string, got {value!r}")
        return value
    if kind == "angles":
        if not isinstance(value, list) or not value:
            raise ScenarioError(f"{where}: expected a list of angles in degrees")
        return tuple(number(v, f"{where}[{i}]") for i, v in enumerate(value))
    val = number(value, where)
    if kind == "pos" and val <= 0:
        raise ScenarioError(f"{where}: must be > 0, got {val}")
    return val


def subtable(data: dict[str, Any], table: str, source: str) -> dict[str, Any]:
    section = data.get(table, {})
    if not isinstance(section, dict):
        raise ScenarioError(f"{source}: [{table}] must be a table")
    keys = SUBTABLES[table]
    bad = set(section) - set(keys)
    if bad:
        raise ScenarioError(
            f"{source}: unknown key(s) {sorted(bad)} in [{table}]; allowed: {sorted(keys)}"
        )
    return {k: typed(keys[k], v, f"{source}: {table}.{k}") for k, v in section.items()}


def antenna_from(data: dict[str, Any], source: str) -> Antenna:
    ant = Antenna(**subtable(data, "antenna", source))
    where = f"{source}: antenna"
    if ant.sectors < 1 or (ant.sectors > 1 and ant.sectors > len(ant.boresight_deg)):
        raise ScenarioError(
            f"{where}.sectors: must be 1 or at most len(boresight_deg), got {ant.sectors}"
        )
    if ant.elements < 1:
        raise ScenarioError(f"{where}.elements: must be >= 1, got {ant.elements}")
    if not -90.0 < ant.downtilt_deg < 90.0:
        raise ScenarioError(f"{where}.downtilt_deg: must be in (-90, 90), got {ant.downtilt_deg}")
    return ant


def city_from(data: dict[str, Any], source: str, base: Path | None) -> CitySpec:
    kw = subtable(data, "city", source)
    where = f"{source}: city"
    if not 0.0 < kw.get("alpha", 0.3) < 1.0:
        raise ScenarioError(f"{where}.alpha: must be in (0, 1), got {kw['alpha']}")
    path = ""
    if kw.get("buildings_file"):
        p = Path(kw["buildings_file"])
        if not p.is_absolute():
            if base is None:
                raise ScenarioError(
                    f"{where}.buildings_file: a relative path needs a scenario file"
                )
            p = base / p
        if not p.is_file():
            raise ScenarioError(f"{where}.buildings_file: {p} does not exist")
        path = str(p)
    return CitySpec(buildings_path=path, **kw)
