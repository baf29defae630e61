"""Air-to-ground channel: path loss, received power, SINR, labels and outage probability.

The scenario's `model` chooses the large-scale part. "paper" (default) follows Khamidehi & Sousa
2020, Sec. II: PL = Gamma * (eta_LoS xi + eta_NLoS (1 - xi)), Gamma = (4 pi f_c d / c)^2 with the
3-D distance d. "uma-av" and "city" use 3GPP TR 36.777 UMa-AV path loss and frozen shadowing
(uavfl.common.largescale). With a sectorised `[antenna]` every sector is a cell j with the gain of
uavfl.common.antenna towards the UAV; the serving cell is the best one (max_j SINR_j).
Fading: unit-mean power h_j, independent per cell and per draw,
SINR_j = p_j G_j h_j / (sum_{k != j} p_k G_k h_k + sigma). `[channel] fading` chooses it:
"rayleigh" (the default, and the paper's: exponential h on every link; the embedded worlds use it,
and the exact closed form of Dhillon et al. 2012 holds for it only) or "rician" on LoS links:
h = |sqrt(K/(K+1)) + sqrt(1/(K+1)) CN(0,1)|^2, so 2 (K+1) h is noncentral chi-square with 2
degrees of freedom and noncentrality 2K (TR 38.901 Sec. 7.7: a LoS ray of power K/(K+1) beside
the scattered ones). K is TR 38.901 Table 7.5-6 UMa LOS: log-normal, mu_K = 9 dB, sigma_K =
3.5 dB, frozen per site and place (uavfl.common.largescale.k_factor_db); NLoS links stay Rayleigh
(K = 0). In the 3GPP worlds a link is LoS in its frozen state; in the paper's world (los_model =
"los", every link LoS) every link has K = mu_K (that world has no frozen maps to spread it).
The mean powers (mean_rx_power) do not depend on the fading: both laws have unit mean.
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


def k_factor(scn: Scenario, xy: np.ndarray) -> np.ndarray:
    """Linear Rician K factor of every (point, cell) link, shape (n, n_cells); 0 = Rayleigh.

    All zero for fading = "rayleigh" and on NLoS links; cells of a site share its LoS state and
    K (large-scale parameters are per site in TR 38.901).
    """
    pts = _as_points(xy)
    if scn.fading == "rayleigh":
        return np.zeros((pts.shape[0], scn.n_cells))
    if scn.model == "paper":
        if scn.los_model != "los":  # load_scenario refuses it too, with the reason
            raise ValueError("Rician fading needs a LoS state: the paper's los_model 'los'")
        return np.full((pts.shape[0], scn.n_cells), 10.0 ** (scn.rician_k_db / 10.0))
    los = largescale.los_state(scn, pts)
    k = np.where(los, 10.0 ** (largescale.k_factor_db(scn, pts) / 10.0), 0.0)
    return k[:, scn.cell_site]


def draw_fading(k: np.ndarray, rng: np.random.Generator, draws: int | None = None) -> np.ndarray:
    """Unit-mean fading powers for links of Rician factor k (n, c): shape (n, c), or (n, draws, c).

    k all zero (Rayleigh) is one rng.exponential call of that shape, so the draws are the ones
    the code has always made (bit-for-bit labels and truth). Otherwise two standard normals X, Y
    per element, h = (sqrt(K/(K+1)) + X / sqrt(2(K+1)))^2 + (Y / sqrt(2(K+1)))^2 (K = 0 there is
    Rayleigh in law, not in the numbers drawn).
    """
    shape = k.shape if draws is None else (k.shape[0], draws, k.shape[1])
    if not np.any(k):
        return rng.exponential(1.0, size=shape)
    kk = k if draws is None else k[:, None, :]
    z = rng.standard_normal(size=(2, *shape))
    z *= np.sqrt(0.5 / (kk + 1.0))  # the scattered part, in place: the arrays are the big ones
    z[0] += np.sqrt(kk / (kk + 1.0))  # the LoS ray
    np.square(z, out=z)
    return z[0] + z[1]


def fading_power(
    scn: Scenario, xy: np.ndarray, rng: np.random.Generator, draws: int | None = None
) -> np.ndarray:
    """The scenario's fading powers of every (point, cell) link: shape (n, n_cells), or (n, draws,
    n_cells) with draws; what sample_labels and outage_monte_carlo multiply the mean powers by."""
    return draw_fading(k_factor(scn, xy), rng, draws)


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
    rx = s * draw_fading(k_factor(scn, xy), rng)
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
    k = k_factor(scn, xy)
    n, j = s.shape
    out = np.empty(n)
    # Rician draws take two normals per element and their temporaries: smaller chunks
    per_chunk = max(1, _CHUNK_ELEMENTS // (draws * j * (1 if scn.fading == "rayleigh" else 3)))
    for lo in range(0, n, per_chunk):
        blk = s[lo : lo + per_chunk]
        rx = blk[:, None, :] * draw_fading(k[lo : lo + per_chunk], rng, draws)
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
    if scn.fading != "rayleigh":
        raise ValueError(f"the closed form holds for Rayleigh fading only, not '{scn.fading}'")
    s = mean_rx_power(scn, xy)
    ratio = s[:, None, :] / s[:, :, None]  # [n, j, k] = S_k / S_j
    factors = 1.0 / (1.0 + t * ratio)
    idx = np.arange(s.shape[1])
    factors[:, idx, idx] = 1.0
    cov = np.sum(np.exp(-t * scn.noise_w / s) * np.prod(factors, axis=2), axis=1)
    return 1.0 - cov
