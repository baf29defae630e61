"""3GPP TR 36.777 aerial urban macro (UMa-AV) LoS probability, path loss and shadowing sigmas.

Source: 3GPP TR 36.777 V15.0.0 (2017-12), "Enhanced LTE support for aerial vehicles", Annex B,
Table B-1 (LoS probability) and Table B-2 (path loss and shadow fading), UMa-AV rows for an aerial
UE at 22.5 m < h_UT <= 300 m (the ground-UE rows, h_UT <= 22.5 m, are those of TR 38.901 and are
not used here: the UAV flies at a fixed altitude above 22.5 m, checked by the scenario).

Verified against two independent public implementations of the same tables (gnrad5's
`compute_los_probability` / `compute_path_loss` / `compute_shadow_fading` for "UMaAV", and the
SNARM code of Zeng & Xu, which uses the same LoS/NLoS formulas at 2 GHz). All distances in metres,
fc in GHz, results in dB; every function is vectorised over numpy arrays.
"""

from __future__ import annotations

import numpy as np

H_MIN_M = 22.5  # the aerial rows of TR 36.777 Table B-1/B-2 hold for 22.5 m < h_UT <= 300 m
H_MAX_M = 300.0


def _height(h_ut: float | np.ndarray) -> np.ndarray:
    h = np.asarray(h_ut, dtype=np.float64)
    if np.any((h <= H_MIN_M) | (h > H_MAX_M)):
        raise ValueError(f"UMa-AV aerial formulas hold for 22.5 m < h_UT <= 300 m, got {h_ut}")
    return h


def los_probability(d2d_m: np.ndarray, h_ut: float | np.ndarray) -> np.ndarray:
    """P_LOS of TR 36.777 Table B-1, UMa-AV.

    22.5 m < h_UT <= 100 m:
        d1 = max(460 log10(h_UT) - 700, 18) m,  p1 = 4300 log10(h_UT) - 3800 m,
        P_LOS = 1                                        for d2D <= d1,
        P_LOS = d1/d2D + exp(-d2D/p1) (1 - d1/d2D)       for d2D > d1.
    100 m < h_UT <= 300 m: P_LOS = 1.
    """
    h = _height(h_ut)
    d = np.maximum(np.asarray(d2d_m, dtype=np.float64), 1e-9)
    lh = np.log10(h)
    d1 = np.maximum(460.0 * lh - 700.0, 18.0)
    p1 = 4300.0 * lh - 3800.0
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        far = d1 / d + np.exp(-d / p1) * (1.0 - d1 / d)
    p = np.where(d <= d1, 1.0, far)
    return np.where(h > 100.0, 1.0, p)


def pathloss_los_db(d3d_m: np.ndarray, fc_ghz: float) -> np.ndarray:
    """LoS path loss of TR 36.777 Table B-2, UMa-AV, 22.5 m < h_UT <= 300 m:

    PL_LOS = 28.0 + 22 log10(d3D) + 20 log10(fc)  [dB]  (the TR states it for d2D <= 4 km;
    it is extrapolated beyond, as SNARM does).
    """
    d = np.maximum(np.asarray(d3d_m, dtype=np.float64), 1.0)
    return 28.0 + 22.0 * np.log10(d) + 20.0 * np.log10(fc_ghz)


def pathloss_nlos_db(d3d_m: np.ndarray, h_ut: float | np.ndarray, fc_ghz: float) -> np.ndarray:
    """NLoS path loss of TR 36.777 Table B-2, UMa-AV, 22.5 m < h_UT <= 300 m:

    PL_NLOS = -17.5 + (46 - 7 log10(h_UT)) log10(d3D) + 20 log10(40 pi fc / 3)  [dB].
    (At every distance and height used here it is above PL_LOS, so no max(PL_LOS, .) is needed.)
    """
    h = _height(h_ut)
    d = np.maximum(np.asarray(d3d_m, dtype=np.float64), 1.0)
    return (
        -17.5
        + (46.0 - 7.0 * np.log10(h)) * np.log10(d)
        + 20.0 * np.log10(40.0 * np.pi * fc_ghz / 3.0)
    )


def shadow_sigma_db(h_ut: float | np.ndarray, los: np.ndarray | bool) -> np.ndarray:
    """Log-normal shadow-fading std of TR 36.777 Table B-2, UMa-AV, 22.5 m < h_UT <= 300 m:

    sigma_SF = 4.64 exp(-0.0066 h_UT) dB (LoS),  sigma_SF = 6 dB (NLoS).
    """
    h = _height(h_ut)
    return np.where(np.asarray(los, dtype=bool), 4.64 * np.exp(-0.0066 * h), 6.0)


# Shadow-fading and LoS-state decorrelation distances. TR 36.777 gives none for the aerial rows and
# points to TR 38.901 for the remaining large-scale parameters; these are TR 38.901 V16.1.0
# Table 7.5-6 Part-1, UMa, "correlation distance in the horizontal plane" of SF: 37 m in LoS,
# 50 m in NLoS, and Table 7.6.3.1-2, UMa, row "LOS/NLOS state": 50 m (RMa 60, UMi 50, indoor
# 10; the row above it, 40/50 m for UMa, is for cluster and ray variables, not the state).
# Checked on 2026-12-15 against the text of Table 7.6.3.1-2 in TR 38.901 V14.0.0 and against
# QuaDRiGa's 3GPP_38.901_UMa_LOS/NLOS configs (SF_lambda 37 / 50 m, from V15.0.0 Table 7.5-6):
# the values agree; tests/common/test_uma_av.py pins them and checks the world's maps
# decorrelate so.
SF_DECORRELATION_LOS_M = 37.0
SF_DECORRELATION_NLOS_M = 50.0
LOS_STATE_DECORRELATION_M = 50.0

# Rician K factor of a LoS link, TR 38.901 V16.1.0 Table 7.5-6 Part-1, UMa LOS: mu_K = 9 dB,
# sigma_K = 3.5 dB (the scenario's defaults, uavfl.common.scenario), correlation distance in the
# horizontal plane 12 m, and cross-correlation 0 with SF (so the K maps are drawn independently).
K_DECORRELATION_M = 12.0
