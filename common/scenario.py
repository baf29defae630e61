"""Scenario: the area, the UAV kinematics, the channel constants and the GBS layout."""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.errors import ScenarioError

DEFAULT_SCENARIO_NAME = "paper-18"


@dataclass(frozen=True)
class GBS:
    """One ground base station."""

    x_m: float
    y_m: float
    height_m: float = 0.0
    power_w: float = 0.2


@dataclass(frozen=True)
class Scenario:
    """Everything that defines the simulated world (SI units, linear scales)."""

    name: str
    gbs: tuple[GBS, ...]
    width_m: float = 10_000.0
    length_m: float = 10_000.0
    altitude_m: float = 100.0
    v_max_mps: float = 5.0
    delta_s: float = 5.0
    gamma_th: float = 0.65
    noise_w: float = 1e-14
    carrier_hz: float = 2e9
    eta_los: float = 1.0
    eta_nlos: float = 20.0
    los_model: str = "los"
    los_a: float = 5.0
    los_b: float = 0.5
    source: str = field(default="<embedded>", compare=False)

    @property
    def step_m(self) -> float:
        """Longest distance between two consecutive waypoints/measurements."""
        return self.v_max_mps * self.delta_s

    @property
    def gbs_xy(self) -> np.ndarray:
        """GBS positions, shape (J, 2)."""
        return np.array([[g.x_m, g.y_m] for g in self.gbs], dtype=np.float64)

    @property
    def gbs_height(self) -> np.ndarray:
        return np.array([g.height_m for g in self.gbs], dtype=np.float64)

    @property
    def gbs_power(self) -> np.ndarray:
        return np.array([g.power_w for g in self.gbs], dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        """Canonical, source-free dictionary (the sha256 is taken over it)."""
        d = asdict(self)
        d.pop("source")
        d["gbs"] = [asdict(g) for g in self.gbs]
        return d

    @property
    def sha256(self) -> str:
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Boolean mask of points inside the area (closed rectangle)."""
        xy = np.asarray(xy, dtype=np.float64)
        return (
            np.isfinite(xy).all(axis=-1)
            & (xy[..., 0] >= 0.0)
            & (xy[..., 0] <= self.width_m)
            & (xy[..., 1] >= 0.0)
            & (xy[..., 1] <= self.length_m)
        )


# Allowed keys per table, with the Scenario field each one maps to.
_TABLES: dict[str, dict[str, str]] = {
    "area": {"width_m": "width_m", "length_m": "length_m"},
    "uav": {"altitude_m": "altitude_m", "v_max_mps": "v_max_mps", "delta_s": "delta_s"},
    "channel": {
        "gamma_th": "gamma_th",
        "noise_w": "noise_w",
        "carrier_hz": "carrier_hz",
        "eta_los": "eta_los",
        "eta_nlos": "eta_nlos",
        "los_model": "los_model",
        "los_a": "los_a",
        "los_b": "los_b",
    },
}
_POSITIVE = {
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
_GBS_KEYS = {"x_m", "y_m", "height_m", "power_w"}


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{where}: expected a number, got {type(value).__name__} {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ScenarioError(f"{where}: must be finite, got {value!r}")
    return out


def scenario_from_dict(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a parsed TOML document and build a Scenario; errors name the key."""
    kwargs: dict[str, Any] = {}
    unknown = set(data) - set(_TABLES) - {"name", "gbs"}
    if unknown:
        raise ScenarioError(
            f"{source}: unknown top-level key(s) {sorted(unknown)}; "
            f"allowed: name, gbs, {', '.join(sorted(_TABLES))}"
        )
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError(f"{source}: key 'name' must be a non-empty string")
    kwargs["name"] = name
    for table, keys in _TABLES.items():
        section = data.get(table, {})
        if not isinstance(section, dict):
            raise ScenarioError(f"{source}: [{table}] must be a table")
        bad = set(section) - set(keys)
        if bad:
            raise ScenarioError(
                f"{source}: unknown key(s) {sorted(bad)} in [{table}]; allowed: {sorted(keys)}"
            )
        for key, attr in keys.items():
            if key not in section:
                continue
            where = f"{source}: {table}.{key}"
            if attr == "los_model":
                if section[key] not in ("los", "elevation"):
                    raise ScenarioError(f"{where}: must be 'los' or 'elevation'")
                kwargs[attr] = section[key]
                continue
            val = _number(section[key], where)
            if attr in _POSITIVE and val <= 0:
                raise ScenarioError(f"{where}: must be > 0, got {val}")
            kwargs[attr] = val
    gbs_list = data.get("gbs")
    if not isinstance(gbs_list, list) or not gbs_list:
        raise ScenarioError(f"{source}: needs at least one [[gbs]] entry with x_m and y_m")
    width = kwargs.get("width_m", 10_000.0)
    length = kwargs.get("length_m", 10_000.0)
    stations = []
    for i, entry in enumerate(gbs_list):
        where = f"{source}: gbs[{i}]"
        if not isinstance(entry, dict):
            raise ScenarioError(f"{where}: must be a table")
        bad = set(entry) - _GBS_KEYS
        if bad:
            raise ScenarioError(
                f"{where}: unknown key(s) {sorted(bad)}; allowed {sorted(_GBS_KEYS)}"
            )
        for req in ("x_m", "y_m"):
            if req not in entry:
                raise ScenarioError(f"{where}: missing key '{req}'")
        g = GBS(**{k: _number(v, f"{where}.{k}") for k, v in entry.items()})
        if not (0 <= g.x_m <= width and 0 <= g.y_m <= length):
            raise ScenarioError(
                f"{where}: position ({g.x_m}, {g.y_m}) is outside the {width} x {length} m area"
            )
        if g.power_w <= 0:
            raise ScenarioError(f"{where}.power_w: must be > 0, got {g.power_w}")
        if g.height_m < 0:
            raise ScenarioError(f"{where}.height_m: must be >= 0, got {g.height_m}")
        stations.append(g)
    kwargs["gbs"] = tuple(stations)
    scn = Scenario(source=source, **kwargs)
    if np.any(scn.gbs_height >= scn.altitude_m):
        raise ScenarioError(f"{source}: every gbs.height_m must be below uav.altitude_m")
    return scn


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load a scenario TOML file; None or "" gives the embedded paper layout."""
    if path is None or str(path) == "":
        text = resources.files("uavfl.common").joinpath("scenarios/paper18.toml").read_text()
        return scenario_from_dict(tomllib.loads(text), source="<embedded paper-18>")
    p = Path(path)
    if not p.is_file():
        raise ScenarioError(f"scenario file {p} does not exist (omit --scenario for the default)")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{p}: not valid TOML: {err}") from err
    return scenario_from_dict(data, source=str(p))
