"""Air-to-ground channel: path loss, received power, SINR, labels and outage probability.

The scenario's `model` chooses the large-scale part. "paper" (default) follows Khamidehi & Sousa
2020, Sec. II: PL = Gamma * (eta_LoS xi + eta_NLoS (1 - xi)), Gamma = (4 pi f_c d / c)^2 with the
3-D distance d. "uma-av" and "city" use 3GPP TR 36.777 UMa-AV path loss and frozen shadowing
(uavfl.common.largescale). With a sectorised `[antenna]` every sector is a cell j with the gain of
uavfl.common.antenna towards the UAV; the serving cell is the best one (max_j SINR_j).
Fading: Rayleigh (unit-mean exponential power) on every link, independent per cell and per draw,
SINR_j = p_j G_j h_j / (sum_{k != j} p_k G_k h_k + sigma). Deviation kept on purpose for the
3GPP worlds: TR 36.777 / SNARM would use Rician fading on LoS links (SNARM: K = 15 dB); Rayleigh
is kept everywhere so that the worlds differ from the paper's only in their large-scale effects and
the exact closed form (Dhillon et al. 2012, Rayleigh only) stays available to check the truth.
"""

from __future__ import annotations

import numpy as np

from uavfl.common import antenna, largescale
from uavfl.common.scenario import Scenario

SPEED_OF_LIGHT = 299_792_458.0
_CHUNK_ELEMENTS = 4_000_000  # bound the (points x draws x GBS) working set to ~32 MB


def _as_points(xy: np.ndarray) -> np.ndarray:
    pts = np.asarray(xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape (n, 2), got {pts.shape}")
    return pts


def los_probability(scn: Scenario, xy: np.ndarray) -> np.ndarray:
    """xi per (point, GBS): 1 for the paper's default, else the elevation-angle sigmoid.

    For the 3GPP worlds it is the frozen LoS state (0 or 1) of each link.
    """
    pts = _as_points(xy)
    if scn.model != "paper":
        return largescale.los_state(scn, pts).astype(np.float64)
    if scn.los_model == "los":
        return np.ones((pts.shape[0], len(scn.gbs)))
    d2 = np.linalg.norm(pts[:, None, :] - scn.gbs_xy[None], axis=-1)
    dh = scn.altitude_m - scn.gbs_height[None]
    psi_deg = np.degrees(np.arctan2(dh, d2))
    return 1.0 / (1.0 + scn.los_a * np.exp(-scn.los_b * (psi_deg - scn.los_a)))


def path_loss(scn: Scenario, xy: np.ndarray) -> np.ndarray:
    """Linear large-scale path loss PL_uj per (point, site), shape (n, J) (with the frozen
    shadowing in the 3GPP worlds; antenna gains are not included)."""
    pts = _as_points(xy)
    if scn.model != "paper":
        return 10.0 ** (largescale.pathloss_db(scn, pts) / 10.0)
    d2 = np.sum((pts[:, None, :] - scn.gbs_xy[None]) ** 2, axis=-1)
    d3_sq = d2 + (scn.altitude_m - scn.gbs_height[None]) ** 2
    gamma = (4.0 * np.pi * scn.carrier_hz / SPEED_OF_LIGHT) ** 2 * d3_sq
    xi = los_probability(scn, pts)
    return gamma * (scn.eta_los * xi + scn.eta_nlos * (1.0 - xi))


def antenna_gain(scn: Scenario, xy: np.ndarray) -> np.ndarray:
    """Linear gain of every cell towards every point, shape (n, n_cells); 1 for isotropic GBSs."""
    pts = _as_points(xy)
    if scn.sectors == 1:
        return np.ones((pts.shape[0], scn.n_cells))
    return antenna.cell_gains(scn.antenna, scn.gbs_xy, scn.gbs_height, pts, scn.altitude_m)


def mean_rx_power(scn: Scenario, xy: np.ndarray) -> np.ndarray:
    """Mean received power (over fast fading) S_j = p_j G_j / PL_j in watts, shape (n, n_cells).

    One column per cell (site-major: cell = site * sectors + sector); J columns, the GBSs, when
    the sites are not sectorised.
    """
    pts = _as_points(xy)
    pl = path_loss(scn, pts)
    if scn.sectors == 1:
        return scn.gbs_power[None] / pl
    return scn.cell_power[None] * antenna_gain(scn, pts) / pl[:, scn.cell_site]


def sinr(rx_power: np.ndarray, noise_w: float) -> np.ndarray:
    """SINR of every GBS given instantaneous received powers (..., J)."""
    total = rx_power.sum(axis=-1, keepdims=True)
    return rx_power / (total - rx_power + noise_w)


def _connected(rx: np.ndarray, noise_w: float, gamma_th: float) -> np.ndarray:
    # max_j SINR_j >= T  <=>  max_j r_j >= T / (1 + T) * (sum_k r_k + sigma): no division per GBS.
    total = rx.sum(axis=-1) + noise_w
    return rx.max(axis=-1) >= gamma_th / (1.0 + gamma_th) * total


def sample_labels(scn: Scenario, xy: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One fading draw per point: label 1 when max_j SINR_j >= gamma_th (connected), else 0.

    j runs over all cells (the best cell serves); the large-scale powers are the frozen world's.
    """
    s = mean_rx_power(scn, xy)
    rx = s * rng.exponential(1.0, size=s.shape)
    return _connected(rx, scn.noise_w, scn.gamma_th).astype(np.int64)


def outage_monte_carlo(
    scn: Scenario,
    xy: np.ndarray,
    draws: int = 2000,
    rng: np.random.Generator | None = None,
    gamma_th: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Outage probability P(max_j SINR_j <= T) by Monte Carlo; returns (estimate, std error)."""
    if draws < 1:
        raise ValueError("draws must be >= 1")
    rng = rng if rng is not None else np.random.default_rng(0)
    t = scn.gamma_th if gamma_th is None else gamma_th
    s = mean_rx_power(scn, xy)
    n, j = s.shape
    out = np.empty(n)
    per_chunk = max(1, _CHUNK_ELEMENTS // (draws * j))
    for lo in range(0, n, per_chunk):
        blk = s[lo : lo + per_chunk]
        rx = blk[:, None, :] * rng.exponential(1.0, size=(blk.shape[0], draws, j))
        out[lo : lo + per_chunk] = 1.0 - _connected(rx, scn.noise_w, t).mean(axis=1)
    stderr = np.sqrt(out * (1.0 - out) / draws)
    return out, stderr


def outage_closed_form(scn: Scenario, xy: np.ndarray, gamma_th: float | None = None) -> np.ndarray:
    """Exact outage for T >= 1 (at most one GBS can exceed T), Dhillon et al. JSAC 2012.

    P_cov = sum_j exp(-T sigma / S_j) prod_{k != j} 1 / (1 + T S_k / S_j); outage = 1 - P_cov.
    For T < 1 this sum over-counts coverage, so it is refused there.
    """
    t = scn.gamma_th if gamma_th is None else gamma_th
    if t < 1.0:
        raise ValueError(f"the closed form is exact only for gamma_th >= 1, got {t}")
    s = mean_rx_power(scn, xy)
    ratio = s[:, None, :] / s[:, :, None]  # [n, j, k] = S_k / S_j
    factors = 1.0 / (1.0 + t * ratio)
    idx = np.arange(s.shape[1])
    factors[:, idx, idx] = 1.0
    cov = np.sum(np.exp(-t * scn.noise_w / s) * np.prod(factors, axis=2), axis=1)
    return 1.0 - cov
