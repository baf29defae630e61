"""Writing a scenario back to TOML, with a city's buildings beside it (the same world on reload)."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import tomli_w

from uavfl.common.city import write_buildings_csv
from uavfl.common.scenario import _TABLES, Scenario, city_buildings


def scenario_to_toml(scn: Scenario, buildings_file: str = "") -> dict[str, Any]:
    """The TOML document of a scenario (every value explicit), as load_scenario reads it."""
    doc: dict[str, Any] = {
        "name": scn.name,
        "area": {"width_m": scn.width_m, "length_m": scn.length_m},
        "uav": {"altitude_m": scn.altitude_m, "v_max_mps": scn.v_max_mps, "delta_s": scn.delta_s},
        "channel": {k: getattr(scn, a) for k, a in _TABLES["channel"].items()},
        "antenna": {**asdict(scn.antenna), "boresight_deg": list(scn.antenna.boresight_deg)},
        "shadowing": asdict(scn.shadowing),
    }
    if scn.city is not None:
        c = asdict(scn.city)
        for k in ("buildings_path", "buildings_sha256"):
            c.pop(k)
        c["buildings_file"] = buildings_file
        doc["city"] = c
    doc["gbs"] = [asdict(g) for g in scn.gbs]
    return doc


def save_scenario(scn: Scenario, path: str | Path) -> Path:
    """Write scn as TOML; a city's buildings go beside it (<stem>-buildings.csv, referenced
    relatively), so load_scenario(path) gives the same world: same sha256, same labels."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    rel = ""
    if scn.city is not None:
        rel = f"{p.stem}-buildings.csv"
        write_buildings_csv(p.parent / rel, city_buildings(scn))
    p.write_text(tomli_w.dumps(scenario_to_toml(scn, rel)), encoding="utf-8")
    return p
