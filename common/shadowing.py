"""Frozen, spatially correlated Gaussian maps (shadowing, LoS state) by sum of sinusoids.

A map is Z(q) = sqrt(2/N) sum_n cos(k_n . q + phi_n) with N random plane waves: phi_n uniform on
[0, 2 pi), the direction of k_n uniform, and |k_n| drawn from the radial law of the 2-D spectrum
of the exponential correlation R(r) = exp(-r / d_corr) (the TR 38.901 Sec. 7.5 / 7.6.3 model of
large-scale-parameter and LoS-state correlation):

    S(k) = d^2 / (2 pi) (1 + d^2 |k|^2)^(-3/2),  P(|k| <= K) = 1 - (1 + d^2 K^2)^(-1/2),
    so |k| = sqrt((1 - u)^-2 - 1) / d with u ~ U(0, 1).

Then E[Z] = 0, Var Z = 1 exactly at every point, E[Z(q) Z(q + r)] = exp(-|r| / d) over the draw of
the waves, and Z is close to Gaussian for N in the hundreds (sum of many independent terms). This
is the sum-of-sinusoids method QuaDRiGa uses for spatially consistent large-scale parameters; unlike
a filtered raster it needs no memory, is exact at any point (no interpolation) and is a pure
function of (seed, index), so every process evaluates the same frozen map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from uavfl.common.jit import CACHE

N_WAVES = 256
# Independent streams of maps from one seed: 0 = shadowing and LoS state (the original), then
# the Rician K factor (a new stream, so adding it left the other maps as they were).
K_FACTOR_STREAM = 1
_TWO_PI = 2.0 * np.pi
# Taylor coefficients of cos(r) = sum_k c_k r^(2k), k = 0..10: error < 1e-10 for |r| <= pi.
_COS_COEF = tuple((-1.0) ** k / float(np.prod(np.arange(1, 2 * k + 1))) for k in range(11))


@dataclass(frozen=True)
class WaveSet:
    """F maps of N plane waves each: wave numbers kx, ky (rad/m) and phases, shape (F, N)."""

    kx: np.ndarray
    ky: np.ndarray
    phase: np.ndarray


def make_waves(
    seed: int, decorrelation_m: np.ndarray, n_waves: int = N_WAVES, stream: int = 0
) -> WaveSet:
    """One map per entry of decorrelation_m (F,), deterministic in (seed, map index, stream)."""
    d = np.asarray(decorrelation_m, dtype=np.float64).reshape(-1)
    if np.any(d <= 0):
        raise ValueError("decorrelation distances must be > 0")
    f = d.shape[0]
    kx = np.empty((f, n_waves))
    ky = np.empty((f, n_waves))
    ph = np.empty((f, n_waves))
    for i in range(f):
        key = [int(seed), i] if stream == 0 else [int(seed), i, int(stream)]
        rng = np.random.default_rng(key)
        u = rng.random(n_waves)
        k = np.sqrt(1.0 / (1.0 - u) ** 2 - 1.0) / d[i]
        ang = rng.uniform(0.0, 2.0 * np.pi, n_waves)
        kx[i] = k * np.cos(ang)
        ky[i] = k * np.sin(ang)
        ph[i] = rng.uniform(0.0, 2.0 * np.pi, n_waves)
    return WaveSet(kx, ky, ph)


c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10 = _COS_COEF


# A polynomial cosine after reduction to [-pi, pi] (no libm call), with reassociation allowed so
# the wave sum vectorises: ~10x faster than np.cos per term; |error| < 1e-9 on the maps.
@numba.njit(cache=CACHE, nogil=True, fastmath={"reassoc", "contract", "nsz"})
def _select_kernel(kx, ky, ph, xs, ys, idx):  # type: ignore[no-untyped-def]
    n, m = idx.shape
    nw = kx.shape[1]
    scale = np.sqrt(2.0 / nw)
    inv = 1.0 / _TWO_PI
    out = np.empty((n, m))
    for i in range(n):
        x = xs[i]
        y = ys[i]
        for j in range(m):
            f = idx[i, j]
            acc = 0.0
            for w in range(nw):
                a = kx[f, w] * x + ky[f, w] * y + ph[f, w]
                r = a - _TWO_PI * np.floor(a * inv + 0.5)
                r2 = r * r
                c = c10
                c = c * r2 + c9
                c = c * r2 + c8
                c = c * r2 + c7
                c = c * r2 + c6
                c = c * r2 + c5
                c = c * r2 + c4
                c = c * r2 + c3
                c = c * r2 + c2
                c = c * r2 + c1
                c = c * r2 + c0
                acc += c
            out[i, j] = scale * acc
    return out


def evaluate(waves: WaveSet, xy: np.ndarray, index: np.ndarray) -> np.ndarray:
    """out[i, j] = map index[i, j] at point xy[i]; index has shape (n, m) of ints in [0, F)."""
    pts = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
    idx = np.ascontiguousarray(index, dtype=np.int64)
    if idx.ndim != 2 or idx.shape[0] != pts.shape[0]:
        raise ValueError(f"index must have shape (n, m) with n = {pts.shape[0]}, got {idx.shape}")
    if idx.size and (idx.min() < 0 or idx.max() >= waves.kx.shape[0]):
        raise ValueError("map index out of range")
    return np.asarray(
        _select_kernel(waves.kx, waves.ky, waves.phase, pts[:, 0].copy(), pts[:, 1].copy(), idx)
    )


def evaluate_all(waves: WaveSet, xy: np.ndarray) -> np.ndarray:
    """Every map at every point, shape (n, F)."""
    n = np.asarray(xy).reshape(-1, 2).shape[0]
    f = waves.kx.shape[0]
    return evaluate(waves, xy, np.broadcast_to(np.arange(f), (n, f)))
