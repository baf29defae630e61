"""Sectorised GBS antennas: the TR 38.901 element pattern times an electrically tilted ULA.

Element (TR 38.901 V16.1.0 Table 7.3-1; theta = zenith angle, 90 deg = horizon; phi = azimuth
from the sector boresight, both in degrees):
    A_V(theta) = -min(12 ((theta - 90) / theta_3dB)^2, SLA_V),  theta_3dB = 65, SLA_V = 30 dB
    A_H(phi)   = -min(12 (phi / phi_3dB)^2, A_max),             phi_3dB = 65,  A_max = 30 dB
    A(theta, phi) = -min(-(A_V + A_H), A_max),  G_E = G_E,max + A,  G_E,max = 8 dBi.
Array (TR 38.901 Sec. 7.3, as in SNARM, Zeng et al. 2021): M elements stacked vertically at
spacing d_V (lambda / 2), weights w_m = exp(-j 2 pi m (d_V / lambda) cos(theta_tilt)) / sqrt(M),
theta_tilt = 90 + downtilt (electrical downtilt), so the array factor power is
    |AF|^2 = (1 / M) |sum_m exp(j m psi)|^2 = sin^2(M psi / 2) / (M sin^2(psi / 2)),
    psi = 2 pi (d_V / lambda) (cos theta - cos theta_tilt),
with its maximum M on the tilt direction and the ULA's side lobes (first one 13.3 dB down) above
and below it; total gain G = G_E,max + A(theta, phi) + 10 log10 |AF|^2 (17.0 dBi peak for M = 8).
With one "sector" per site the antenna is isotropic (0 dBi): the paper's GBS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# TR 38.901 Table 7.3-1.
THETA_3DB_DEG = 65.0
PHI_3DB_DEG = 65.0
SLA_V_DB = 30.0
A_MAX_DB = 30.0
G_E_MAX_DBI = 8.0


@dataclass(frozen=True)
class Antenna:
    """GBS antenna configuration: `sectors` cells per site (1 = isotropic, the paper's GBS)."""

    sectors: int = 1
    boresight_deg: tuple[float, ...] = (30.0, 150.0, 270.0)
    elements: int = 8
    spacing_wavelengths: float = 0.5
    downtilt_deg: float = 10.0

    @property
    def azimuths_deg(self) -> np.ndarray:
        return np.asarray(self.boresight_deg[: self.sectors] if self.sectors > 1 else [0.0])


def element_gain_db(theta_deg: np.ndarray, phi_deg: np.ndarray) -> np.ndarray:
    """G_E,max + A(theta, phi) of TR 38.901 Table 7.3-1, in dBi."""
    theta = np.asarray(theta_deg, dtype=np.float64)
    phi = np.asarray(phi_deg, dtype=np.float64)
    a_v = -np.minimum(12.0 * ((theta - 90.0) / THETA_3DB_DEG) ** 2, SLA_V_DB)
    a_h = -np.minimum(12.0 * (phi / PHI_3DB_DEG) ** 2, A_MAX_DB)
    return G_E_MAX_DBI - np.minimum(-(a_v + a_h), A_MAX_DB)


def array_factor_db(
    theta_deg: np.ndarray, elements: int, spacing_wavelengths: float, downtilt_deg: float
) -> np.ndarray:
    """10 log10 |AF|^2 of the tilted vertical ULA (peak 10 log10 M at theta = 90 + downtilt)."""
    theta = np.radians(np.asarray(theta_deg, dtype=np.float64))
    tilt = np.radians(90.0 + downtilt_deg)
    psi = 2.0 * np.pi * spacing_wavelengths * (np.cos(theta) - np.cos(tilt))
    half = np.sin(psi / 2.0)
    small = np.abs(half) < 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        power = np.where(
            small, float(elements), np.sin(elements * psi / 2.0) ** 2 / (elements * half**2)
        )
    return 10.0 * np.log10(np.maximum(power, 1e-30))


def sector_gain_db(ant: Antenna, theta_deg: np.ndarray, phi_deg: np.ndarray) -> np.ndarray:
    """Gain in dBi of a sector towards (theta, phi), phi measured from its boresight."""
    if ant.sectors == 1:
        return np.zeros(np.broadcast(np.asarray(theta_deg), np.asarray(phi_deg)).shape)
    return element_gain_db(theta_deg, phi_deg) + array_factor_db(
        theta_deg, ant.elements, ant.spacing_wavelengths, ant.downtilt_deg
    )


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angle wrapped to [-180, 180)."""
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def cell_gains(
    ant: Antenna, site_xy: np.ndarray, site_h: np.ndarray, xy: np.ndarray, uav_h: float
) -> np.ndarray:
    """Linear gain of every cell (site-major: cell = site * sectors + sector) at every point.

    theta = 90 - atan2(h_UAV - h_GBS, d2D) (zenith angle seen from the GBS); phi = azimuth of the
    UAV seen from the site minus the sector boresight. Returns shape (n, J * sectors).
    """
    dx = xy[:, None, 0] - site_xy[None, :, 0]
    dy = xy[:, None, 1] - site_xy[None, :, 1]
    d2 = np.hypot(dx, dy)
    theta = 90.0 - np.degrees(np.arctan2(uav_h - site_h[None, :], d2))
    az = np.degrees(np.arctan2(dy, dx))
    phi = wrap_deg(az[:, :, None] - ant.azimuths_deg[None, None, :])
    g = sector_gain_db(ant, np.broadcast_to(theta[:, :, None], phi.shape), phi)
    return (10.0 ** (g / 10.0)).reshape(xy.shape[0], -1)
