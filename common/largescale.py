"""Large-scale world of a scenario: frozen LoS state, TR 36.777 path loss plus shadowing, per site.

For `model = "uma-av"` the LoS state of the link to site j at q is frozen and spatially
consistent (TR 38.901 Sec. 7.6.3.3, procedure A): LoS iff Phi(Z_j(q)) < P_LOS(d2D, h_UT), with
Z_j a unit Gaussian map of decorrelation distance 50 m (uavfl.common.shadowing) and P_LOS of
TR 36.777 Table B-1; so P(LoS) = P_LOS over the map while a given place always has the same state.
For `model = "city"` it is decided by the exact ray test against the buildings (uavfl.common.city).
Path loss is TR 36.777 Table B-2 in that state, plus frozen shadowing sigma_SF(state) X_j(q),
with separate unit maps X for LoS and NLoS (decorrelation 37 m and 50 m). Sectors of one site
share its maps (TR 38.901: large-scale parameters are per site); sites are independent.
With `fading = "rician"` a LoS link's K factor is a frozen log-normal map too (k_factor_db).
Heavy objects (maps, building index) are built once per process, keyed by Scenario.sha256;
world_code_version names the code that turns a scenario into its world (it keys the truth cache).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from uavfl.common import city, shadowing, uma_av
from uavfl.common.scenario import Scenario, city_buildings

# map index of site j: 3 j (LoS state), 3 j + 1 (SF in LoS), 3 j + 2 (SF in NLoS)
_STATE, _SF_LOS, _SF_NLOS = 0, 1, 2


@dataclass(frozen=True)
class World:
    """What is frozen in a scenario's world, built lazily: the shadowing and LoS-state maps, the
    Rician K-factor maps (fading = "rician" with shadowing on) and the city's building index."""

    waves: shadowing.WaveSet | None
    k_waves: shadowing.WaveSet | None
    index: city.BuildingIndex | None


# The version of the code that turns a scenario into its world, per channel model: bump a model's
# when the same scenario (same sha256) gives it a different world. city 2 = the exact LoS ray
# test (its states changed on 1.6-4 % of the links within 200 m of a site, bench/los_ray.py,
# against the 5 m raster of version 1).
WORLD_CODE_VERSION = {"paper": 1, "uma-av": 1, "city": 2}

_WORLDS: dict[str, World] = {}


def world_code_version(scn: Scenario) -> int:
    """Version of the world-building code for scn's model (caches of derived results key on it)."""
    return WORLD_CODE_VERSION[scn.model]


def world_key(scn: Scenario) -> str:
    """What a cache of anything derived from scn's world is keyed by: its sha256, and from
    world-code version 2 on that version too ("<sha256>-w2"), so a result made by older code is
    never served for the newer world."""
    v = world_code_version(scn)
    return scn.sha256 if v == 1 else f"{scn.sha256}-w{v}"


def world(scn: Scenario) -> World:
    """The frozen world of scn, built on first use and cached per process by its sha256."""
    key = scn.sha256
    got = _WORLDS.get(key)
    if got is not None:
        return got
    waves = None
    if scn.model != "paper" and scn.shadowing.enabled:
        sh = scn.shadowing
        per_site = [sh.los_state_decorrelation_m, sh.los_decorrelation_m, sh.nlos_decorrelation_m]
        waves = shadowing.make_waves(sh.seed, np.tile(per_site, len(scn.gbs)))
    elif scn.model == "uma-av":  # no shadowing, but the LoS state still needs its maps
        sh = scn.shadowing
        per_site = [sh.los_state_decorrelation_m, 1.0, 1.0]
        waves = shadowing.make_waves(sh.seed, np.tile(per_site, len(scn.gbs)))
    k_waves = None
    if scn.model != "paper" and scn.fading == "rician" and scn.shadowing.enabled:
        d = np.full(len(scn.gbs), uma_av.K_DECORRELATION_M)
        k_waves = shadowing.make_waves(scn.shadowing.seed, d, stream=shadowing.K_FACTOR_STREAM)
    index = None
    if scn.city is not None:
        index = city.building_index(city_buildings(scn))
    out = World(waves, k_waves, index)
    _WORLDS[key] = out
    return out


def distances(scn: Scenario, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2-D and 3-D distances from every point (at the UAV altitude) to every site, (n, J)."""
    d2 = np.sqrt(np.sum((pts[:, None, :] - scn.gbs_xy[None]) ** 2, axis=-1))
    d3 = np.sqrt(d2**2 + (scn.altitude_m - scn.gbs_height[None]) ** 2)
    return d2, d3


def los_state(scn: Scenario, pts: np.ndarray) -> np.ndarray:
    """Frozen LoS state (True = LoS) of every (point, site) link, shape (n, J)."""
    n, j = pts.shape[0], len(scn.gbs)
    w = world(scn)
    if scn.model == "city":
        assert w.index is not None
        return city.exact_los(w.index, scn.gbs_xy, scn.gbs_height, pts, scn.altitude_m)
    if scn.model == "uma-av":
        assert w.waves is not None
        d2, _ = distances(scn, pts)
        idx = np.broadcast_to(3 * np.arange(j) + _STATE, (n, j))
        u = ndtr(shadowing.evaluate(w.waves, pts, idx))
        return np.asarray(u < uma_av.los_probability(d2, scn.altitude_m))
    raise ValueError(f"los_state is for the 3GPP worlds, not model '{scn.model}'")


def k_factor_db(scn: Scenario, pts: np.ndarray) -> np.ndarray:
    """Rician K factor (dB) a LoS link to every site would have at every point, shape (n, J).

    mu_K + sigma_K Z_j(q): Z_j a frozen unit map per site of decorrelation 12 m (TR 38.901
    Table 7.5-6, UMa LOS; SF and K uncorrelated there, so the maps are independent of the
    shadowing's); with shadowing off (no frozen large-scale maps) it is mu_K everywhere.
    """
    n, j = pts.shape[0], len(scn.gbs)
    w = world(scn)
    if w.k_waves is None:
        return np.full((n, j), scn.rician_k_db)
    z = shadowing.evaluate(w.k_waves, pts, np.broadcast_to(np.arange(j), (n, j)))
    return scn.rician_k_db + scn.rician_k_sigma_db * z


def pathloss_db(scn: Scenario, pts: np.ndarray) -> np.ndarray:
    """TR 36.777 UMa-AV path loss in the frozen state plus frozen shadowing, dB, shape (n, J)."""
    n, j = pts.shape[0], len(scn.gbs)
    _, d3 = distances(scn, pts)
    los = los_state(scn, pts)
    fc = scn.carrier_hz / 1e9
    pl = np.where(
        los,
        uma_av.pathloss_los_db(d3, fc),
        uma_av.pathloss_nlos_db(d3, scn.altitude_m, fc),
    )
    w = world(scn)
    if scn.shadowing.enabled and w.waves is not None:
        idx = 3 * np.arange(j)[None, :] + np.where(los, _SF_LOS, _SF_NLOS)
        x = shadowing.evaluate(w.waves, pts, np.broadcast_to(idx, (n, j)))
        pl = pl + uma_av.shadow_sigma_db(scn.altitude_m, los) * x
    return pl
