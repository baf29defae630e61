"""Scenario: the area, the UAV kinematics, the channel model and constants, the GBS layout.

`[channel] model` chooses the large-scale world: "paper" (the default: free space times the LoS/NLoS
excess loss, Khamidehi & Sousa 2020), "uma-av" (3GPP TR 36.777 aerial UMa with frozen LoS state and
shadowing) or "city" (TR 36.777 path loss, LoS by ray against ITU-R P.1410 buildings). `[antenna]`
makes each site 3 sectors (cells); `[shadowing]` and `[city]` hold the seeds of the frozen world.
`[channel] fading` is "rayleigh" (the default, every embedded world) or "rician" on LoS links, with
K ~ rician_k_db + rician_k_sigma_db N(0, 1) dB (TR 38.901 Table 7.5-6 UMa LoS: 9 and 3.5 dB).
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.antenna import Antenna
from uavfl.common.area import inside_area
from uavfl.common.city import CitySpec, build_city
from uavfl.common.errors import ScenarioError
from uavfl.common.scenario_tables import (
    GBS_KEYS,
    POSITIVE_KEYS,
    SUBTABLES,
    antenna_from,
    city_from,
    number,
    subtable,
)
from uavfl.common.uma_av import (
    H_MAX_M,
    H_MIN_M,
    LOS_STATE_DECORRELATION_M,
    SF_DECORRELATION_LOS_M,
    SF_DECORRELATION_NLOS_M,
)

DEFAULT_SCENARIO_NAME = "paper-18"
# Embedded scenarios by name (package data in uavfl/common/scenarios/).
EMBEDDED = {"paper-18": "paper18.toml", "uma-av-18": "uma_av18.toml", "city-18": "city18.toml"}
CHANNEL_MODELS = ("paper", "uma-av", "city")
FADING_MODELS = ("rayleigh", "rician")
# Rician K factor of a LoS link: TR 38.901 V16.1.0 Table 7.5-6 Part-1, UMa LOS, K-factor
# mu_K = 9 dB, sigma_K = 3.5 dB (log-normal in dB; its decorrelation distance is in uma_av).
RICIAN_K_DB = 9.0
RICIAN_K_SIGMA_DB = 3.5


@dataclass(frozen=True)
class Shadowing:
    """Frozen log-normal shadowing and LoS-state maps (one per site), seeded.

    Decorrelation distances: TR 38.901 Table 7.5-6 (UMa SF: 37 m LoS, 50 m NLoS) and
    Table 7.6.3.1-2 (UMa LoS state: 50 m). Sigmas are TR 36.777's (see uavfl.common.uma_av).
    """

    enabled: bool = True
    seed: int = 0
    los_decorrelation_m: float = SF_DECORRELATION_LOS_M
    nlos_decorrelation_m: float = SF_DECORRELATION_NLOS_M
    los_state_decorrelation_m: float = LOS_STATE_DECORRELATION_M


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
    model: str = "paper"
    fading: str = "rayleigh"
    rician_k_db: float = RICIAN_K_DB
    rician_k_sigma_db: float = RICIAN_K_SIGMA_DB
    antenna: Antenna = Antenna()
    shadowing: Shadowing = Shadowing()
    city: CitySpec | None = None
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

    @property
    def sectors(self) -> int:
        """Cells per site (1: the paper's isotropic GBS)."""
        return self.antenna.sectors

    @property
    def n_cells(self) -> int:
        return len(self.gbs) * self.sectors

    @property
    def cell_site(self) -> np.ndarray:
        """Site index of every cell (site-major: cell = site * sectors + sector)."""
        return np.repeat(np.arange(len(self.gbs)), self.sectors)

    @property
    def cell_xy(self) -> np.ndarray:
        """Cell positions (their site's), shape (J * sectors, 2)."""
        return self.gbs_xy[self.cell_site]

    @property
    def cell_power(self) -> np.ndarray:
        """Transmit power of every cell: each sector sends its site's power_w."""
        return self.gbs_power[self.cell_site]

    def to_dict(self) -> dict[str, Any]:
        """Canonical, source-free dictionary (the sha256 is taken over it).

        The world options (model, antenna, shadowing, city, fading) enter only when they differ
        from the paper's defaults, so the paper scenarios keep their hash (and their cached
        truth/models); every input the world is built from is in it (tests/common/test_hash.py).
        """
        d = asdict(self)
        d.pop("source")
        d["gbs"] = [asdict(g) for g in self.gbs]
        if self.model == "paper":
            d.pop("model")
        if self.antenna == Antenna():
            d.pop("antenna")
        if self.model == "paper":
            d.pop("shadowing")
        elif not self.shadowing.enabled:
            # Without shadowing the uma-av world still draws its frozen LoS-state maps, from the
            # seed and their decorrelation distance; the city's state comes from its buildings.
            d.pop("shadowing")
            if self.model == "uma-av":
                sh = self.shadowing
                d["shadowing"] = {
                    "enabled": False,
                    "seed": sh.seed,
                    "los_state_decorrelation_m": sh.los_state_decorrelation_m,
                }
        if self.fading == "rayleigh":  # the K factor is unused then
            for key in ("fading", "rician_k_db", "rician_k_sigma_db"):
                d.pop(key)
        d.pop("city")
        if self.city is not None:
            d["city"] = self.city.world_key()
        return d

    @property
    def sha256(self) -> str:
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Boolean mask of points inside the area (closed rectangle; common/area.py)."""
        return inside_area(xy, self.width_m, self.length_m)


# Allowed keys per table, with the Scenario field each one maps to.
_TABLES: dict[str, dict[str, str]] = {
    "area": {"width_m": "width_m", "length_m": "length_m"},
    "uav": {"altitude_m": "altitude_m", "v_max_mps": "v_max_mps", "delta_s": "delta_s"},
    "channel": {
        "model": "model",
        "gamma_th": "gamma_th",
        "noise_w": "noise_w",
        "carrier_hz": "carrier_hz",
        "eta_los": "eta_los",
        "eta_nlos": "eta_nlos",
        "los_model": "los_model",
        "los_a": "los_a",
        "los_b": "los_b",
        "fading": "fading",
        "rician_k_db": "rician_k_db",
        "rician_k_sigma_db": "rician_k_sigma_db",
    },
}


def scenario_from_dict(
    data: dict[str, Any], source: str = "<dict>", base_dir: str | Path | None = None
) -> Scenario:
    """Validate a parsed TOML document and build a Scenario; errors name the key.

    base_dir: the folder relative paths (city.buildings_file) are read from.

    One function on purpose: one pass over the document, table by table, so that every error
    names its key and the collected keywords never cross a function boundary.
    """
    kwargs: dict[str, Any] = {}
    unknown = set(data) - set(_TABLES) - set(SUBTABLES) - {"name", "gbs"}
    if unknown:
        raise ScenarioError(
            f"{source}: unknown top-level key(s) {sorted(unknown)}; "
            f"allowed: name, gbs, {', '.join(sorted([*_TABLES, *SUBTABLES]))}"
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
            if attr == "model":
                if section[key] not in CHANNEL_MODELS:
                    raise ScenarioError(f"{where}: must be one of {', '.join(CHANNEL_MODELS)}")
                kwargs[attr] = section[key]
                continue
            if attr == "fading":
                if section[key] not in FADING_MODELS:
                    raise ScenarioError(f"{where}: must be one of {', '.join(FADING_MODELS)}")
                kwargs[attr] = section[key]
                continue
            val = number(section[key], where)
            if attr in POSITIVE_KEYS and val <= 0:
                raise ScenarioError(f"{where}: must be > 0, got {val}")
            if attr == "rician_k_sigma_db" and val < 0:
                raise ScenarioError(f"{where}: must be >= 0, got {val}")
            kwargs[attr] = val
    kwargs["antenna"] = antenna_from(data, source)
    kwargs["shadowing"] = Shadowing(**subtable(data, "shadowing", source))
    model = kwargs.get("model", "paper")
    if (
        kwargs.get("fading") == "rician"
        and model == "paper"
        and kwargs.get("los_model", "los") != "los"
    ):
        raise ScenarioError(
            f"{source}: channel.fading = 'rician' with the paper's los_model = 'elevation': that "
            "model averages LoS and NLoS into the path loss, so no link has a LoS state to make "
            "Rician; use los_model = 'los' (every link LoS) or model = 'uma-av' or 'city'"
        )
    if "city" in data and model != "city":
        raise ScenarioError(f"{source}: [city] needs channel.model = 'city'")
    if model == "city":
        kwargs["city"] = city_from(data, source, Path(base_dir) if base_dir is not None else None)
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
        bad = set(entry) - GBS_KEYS
        if bad:
            raise ScenarioError(
                f"{where}: unknown key(s) {sorted(bad)}; allowed {sorted(GBS_KEYS)}"
            )
        for req in ("x_m", "y_m"):
            if req not in entry:
                raise ScenarioError(f"{where}: missing key '{req}'")
        g = GBS(**{k: number(v, f"{where}.{k}") for k, v in entry.items()})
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
    if model != "paper" and not H_MIN_M < scn.altitude_m <= H_MAX_M:
        raise ScenarioError(
            f"{source}: uav.altitude_m: channel.model = '{model}' (TR 36.777 aerial formulas) "
            f"needs {H_MIN_M} < altitude <= {H_MAX_M} m, got {scn.altitude_m}"
        )
    if scn.city is not None:
        scn = _with_buildings(scn, source)
    return scn


def _with_buildings(scn: Scenario, source: str) -> Scenario:
    """Check the city against the UAV and the sites, and pin its buildings' hash."""
    assert scn.city is not None
    if scn.city.max_height_m >= scn.altitude_m:
        raise ScenarioError(
            f"{source}: city.max_height_m ({scn.city.max_height_m}) must be below "
            f"uav.altitude_m ({scn.altitude_m}): the UAV must fly above every building"
        )
    arr, sha = build_city(scn.city, scn.width_m, scn.length_m, scn.gbs_xy)
    for i, g in enumerate(scn.gbs):
        inside = (arr[:, 0] <= g.x_m) & (g.x_m <= arr[:, 2]) & (arr[:, 1] <= g.y_m)
        inside &= (g.y_m <= arr[:, 3]) & (arr[:, 4] > g.height_m)
        if np.any(inside):
            raise ScenarioError(
                f"{source}: gbs[{i}] at ({g.x_m}, {g.y_m}) is inside a building taller than its "
                f"height_m ({g.height_m}); move it or raise it above the roof"
            )
    return replace(scn, city=replace(scn.city, buildings_sha256=sha))


def city_buildings(scn: Scenario) -> np.ndarray:
    """The (clipped, read-only) buildings of a city scenario, rows x0, y0, x1, y1, height_m."""
    if scn.city is None:
        raise ScenarioError(f"{scn.source}: scenario '{scn.name}' has no [city]")
    return build_city(scn.city, scn.width_m, scn.length_m, scn.gbs_xy)[0]


def _read_toml(p: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{p}: not valid TOML: {err}") from err


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load a scenario: an embedded name (EMBEDDED: "paper-18", "uma-av-18", "city-18"), or a
    TOML file; None or "" gives the embedded paper layout."""
    key = DEFAULT_SCENARIO_NAME if path is None or str(path) == "" else str(path)
    if key in EMBEDDED:
        res = resources.files("uavfl.common").joinpath("scenarios", EMBEDDED[key])
        text = res.read_text(encoding="utf-8")
        base = Path(str(res)).parent
        return scenario_from_dict(tomllib.loads(text), source=f"<embedded {key}>", base_dir=base)
    p = Path(path)  # type: ignore[arg-type]
    if not p.is_file():
        raise ScenarioError(
            f"scenario file {p} does not exist (omit --scenario for the default, or use one of "
            f"the embedded names {', '.join(EMBEDDED)})"
        )
    return scenario_from_dict(_read_toml(p), source=str(p), base_dir=p.parent)
