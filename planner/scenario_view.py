"""The body of GET /scenario (planner/routes/scenario.py): a served model's scenario and buildings.

The body is built once per scenario (a city's ~30,000 footprints are ~1 MB of JSON, ~60 KB
gzipped) and sent gzipped to clients that accept it, so the console's one fetch per scenario
stays small.
"""

from __future__ import annotations

import gzip
import json
import threading
from typing import Any

import numpy as np

from uavfl.common.scenario import Scenario, city_buildings
from uavfl.planner.model_scenario import embedded_scenario
from uavfl.planner.model_store import Served
from uavfl.planner.schemas import MAX_BUILDINGS


def buildings_columns(scn: Scenario | None) -> dict[str, Any]:
    """The `buildings` object of ScenarioResponse: the tallest MAX_BUILDINGS, in table order."""
    b = np.zeros((0, 5)) if scn is None or scn.city is None else city_buildings(scn)
    count = int(b.shape[0])
    if count > MAX_BUILDINGS:
        keep = np.sort(np.argsort(-b[:, 4], kind="stable")[:MAX_BUILDINGS])
        b = b[keep]
    cols = np.round(np.asarray(b, dtype=np.float64), 1)
    return {
        "count": count,
        "sent": int(cols.shape[0]),
        "max_height_m": float(cols[:, 4].max()) if cols.shape[0] else 0.0,
        **{k: cols[:, i].tolist() for i, k in enumerate(("x0", "y0", "x1", "y1", "height_m"))},
    }


def accepts_gzip(accept_encoding: str) -> bool:
    """Whether an Accept-Encoding header allows gzip (named or *, with q > 0)."""
    ok = {}
    for part in accept_encoding.lower().split(","):
        name, _, params = part.strip().partition(";")
        q = 1.0
        for p in params.split(";"):
            k, _, v = p.strip().partition("=")
            if k == "q":
                try:
                    q = float(v)
                except ValueError:
                    q = 0.0
        ok[name.strip()] = q > 0
    return ok.get("gzip", ok.get("*", False))


class ScenarioView:
    """The scenario of a served model (the service's own, or an embedded one with that sha256),
    and its encoded body, built once per scenario sha256."""

    def __init__(self, service_scenario: Scenario) -> None:
        self.scn = service_scenario
        self._bodies: dict[str, tuple[bytes, bytes]] = {}
        self._lock = threading.Lock()

    def resolve(self, name: str, sha256: str) -> Scenario | None:
        if sha256 == self.scn.sha256:
            return self.scn
        return embedded_scenario(name, sha256)

    def body(self, cur: Served) -> tuple[bytes, bytes]:
        """(JSON, gzipped JSON) of the served model's ScenarioResponse."""
        sha = cur.meta.scenario_sha256
        with self._lock:
            got = self._bodies.get(sha)
            if got is None:
                scn = self.resolve(cur.meta.scenario_name, sha)
                doc = {
                    "name": cur.meta.scenario_name,
                    "sha256": sha,
                    "known": scn is not None,
                    "width_m": scn.width_m if scn else cur.meta.spec.width_m,
                    "length_m": scn.length_m if scn else cur.meta.spec.length_m,
                    "altitude_m": scn.altitude_m if scn else None,
                    "buildings": buildings_columns(scn),
                }
                raw = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
                got = (raw, gzip.compress(raw, compresslevel=6))
                self._bodies[sha] = got
        return got
