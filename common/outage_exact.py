"""Exact outage under Rayleigh fading from the cells' mean received powers, any threshold >= 1/2.

With unit-mean exponential fading powers r_j = S_j h_j, independent per cell, the best cell is
connected when max_j SINR_j >= T, SINR_j = r_j / (sum_{k != j} r_k + sigma). Write A_j for the
event SINR_j >= T. Adding the inequalities of any m cells shows that m of them can hold at once
only if T < 1 / (m - 1): for T >= 1 at most one A_j holds, for 1/2 <= T < 1 at most two. So by
inclusion-exclusion, exactly,

    P_cov = sum_j P(A_j) - sum_{j < k} P(A_j and A_k)          (the second sum is 0 for T >= 1)

    P(A_j) = exp(-T sigma / S_j) prod_{i != j} 1 / (1 + T S_i / S_j)
                                                (Dhillon, Ganti, Baccelli, Andrews, JSAC 2012)

    P(A_j and A_k) = (1 - T^2) / ((1 + T S_j / S_k)(1 + T S_k / S_j))
                     x exp(-c sigma) prod_{i != j, k} 1 / (1 + c S_i),
                     c = T / (1 - T) (1 / S_j + 1 / S_k)

The pair term: given the rest W = sum_{i != j,k} r_i + sigma, A_j and A_k together are the cone
{r_j >= T (r_k + W), r_k >= T (r_j + W)} with apex r_j = r_k = T W / (1 - T); the exponential
density integrates over it in closed form, and E[exp(-c W)] is the Laplace transform of a sum of
independent exponentials. Derived here; tests/common/test_outage_exact.py checks both terms
against Monte Carlo at T = 0.65, 1 and 2.

This is what turns a map of learned mean powers (the RSRP mode, common/gainmodel.py) into an
outage map through the same fading model the truth (common/channel.py) averages over. Pairs are
summed over the `top` strongest cells only: a pair with a weak cell has a probability below
(1 + T S_strong / S_weak)^-1 squared and vanishes; the single terms run over all cells.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from uavfl.common.scenario import Scenario

PAIR_CELLS = 8  # pairs among the 8 strongest cells (the rest: < 1e-6 of coverage, measured)


def coverage_terms(
    s: np.ndarray, noise_w: float, gamma_th: float, top: int = PAIR_CELLS
) -> tuple[np.ndarray, np.ndarray]:
    """Single and pair terms (n,) of the coverage sum for mean powers s (n, J) in watts."""
    s = np.asarray(s, dtype=np.float64)
    if s.ndim != 2:
        raise ValueError(f"mean powers must have shape (n, J), got {s.shape}")
    t = float(gamma_th)
    if t < 0.5:
        raise ValueError(f"the exact outage needs gamma_th >= 1/2 (3 cells could pass), got {t}")
    s = np.maximum(s, 1e-300)
    # single terms, in logs: log P(A_j) = -T sigma / S_j - sum_{i != j} log(1 + T S_i / S_j)
    ratio = s[:, None, :] / s[:, :, None]  # [n, j, i] = S_i / S_j
    logf = np.log1p(t * ratio)
    idx = np.arange(s.shape[1])
    logf[:, idx, idx] = 0.0
    single = np.exp(-t * noise_w / s - logf.sum(axis=2)).sum(axis=1)
    if t >= 1.0 or s.shape[1] < 2:
        return single, np.zeros_like(single)
    m = min(top, s.shape[1])
    order = np.argsort(-s, axis=1)
    strong = np.take_along_axis(s, order[:, :m], axis=1)  # (n, m), strongest first
    pair = np.zeros(s.shape[0])
    for a in range(m):
        for b in range(a + 1, m):
            sj, sk = strong[:, a], strong[:, b]
            c = t / (1.0 - t) * (1.0 / sj + 1.0 / sk)
            # prod over all cells i of 1 / (1 + c S_i), then put back j and k
            log_rest = np.log1p(c[:, None] * s).sum(axis=1) - np.log1p(c * sj) - np.log1p(c * sk)
            front = (1.0 - t * t) / ((1.0 + t * sj / sk) * (1.0 + t * sk / sj))
            pair += front * np.exp(-c * noise_w - log_rest)
    return single, pair


def outage_from_powers(
    s: np.ndarray, noise_w: float, gamma_th: float, top: int = PAIR_CELLS
) -> np.ndarray:
    """Exact outage P(max_j SINR_j < T) (n,) under Rayleigh fading, mean powers s (n, J)."""
    single, pair = coverage_terms(s, noise_w, gamma_th, top)
    return np.clip(1.0 - (single - pair), 0.0, 1.0)


def world_outage(scn: Scenario, xy: np.ndarray, block: int = 20_000) -> np.ndarray:
    """The exact outage (n,) of a Rayleigh world at points (n, 2): its frozen mean powers
    (common/channel.py `mean_rx_power`) through `outage_from_powers`, in blocks of points."""
    from uavfl.common.channel import mean_rx_power

    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    out = np.empty(len(pts))
    for lo in range(0, len(pts), block):
        s = mean_rx_power(scn, pts[lo : lo + block])
        out[lo : lo + block] = outage_from_powers(s, scn.noise_w, scn.gamma_th)
    return out


def outage_with_tail(
    s: np.ndarray, tail_w: np.ndarray, tail_n: np.ndarray, noise_w: float, gamma_th: float
) -> np.ndarray:
    """Exact outage (n,) for K known cells s (n, K) plus tail_n (n,) unknown cells of equal mean
    power tail_w (n,) each: the same sums as `outage_from_powers` on the J = K + tail_n cells,
    with the tail's product written as one power, (1 + T tail / S)^-tail_n, so the cost is
    O(K^2) per point, not O(J K^2). Pairs run over the known cells (the tail is the weakest);
    the tail cells' own single terms are included. Zero-power slots in s are empty."""
    s = np.asarray(s, dtype=np.float64)
    u = np.maximum(np.asarray(tail_w, dtype=np.float64), 0.0)
    m = np.asarray(tail_n, dtype=np.float64)
    t = float(gamma_th)
    if t < 0.5:
        raise ValueError(f"the exact outage needs gamma_th >= 1/2 (3 cells could pass), got {t}")
    live = s > 0
    sp = np.where(live, s, 1.0)
    ratio = s[:, None, :] / sp[:, :, None]  # [n, j, i] = S_i / S_j (0 for empty i)
    logf = np.log1p(t * ratio)
    idx = np.arange(s.shape[1])
    logf[:, idx, idx] = 0.0
    log_tail = m[:, None] * np.log1p(t * u[:, None] / sp)
    single_k = np.where(live, np.exp(-t * noise_w / sp - logf.sum(axis=2) - log_tail), 0.0)
    cov = single_k.sum(axis=1)
    # the tail cells' own single terms (each: the others of the tail and all known cells)
    up = np.where(u > 0, u, 1.0)
    log_u = np.log1p(t * s / up[:, None]).sum(axis=1) + np.maximum(m - 1, 0) * np.log1p(t)
    cov += np.where((u > 0) & (m > 0), m * np.exp(-t * noise_w / up - log_u), 0.0)
    if t < 1.0:
        k = s.shape[1]
        for a in range(k):
            for b in range(a + 1, k):
                sj, sk = sp[:, a], sp[:, b]
                ok = live[:, a] & live[:, b]
                c = t / (1.0 - t) * (1.0 / sj + 1.0 / sk)
                log_rest = (
                    np.log1p(c[:, None] * s).sum(axis=1)
                    - np.log1p(c * sj)
                    - np.log1p(c * sk)
                    + m * np.log1p(c * u)
                )
                front = (1.0 - t * t) / ((1.0 + t * sj / sk) * (1.0 + t * sk / sj))
                cov -= np.where(ok, front * np.exp(-c * noise_w - log_rest), 0.0)
    return np.clip(1.0 - cov, 0.0, 1.0)
