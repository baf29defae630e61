"""Take a known Gaussian noise out of a histogram (Richardson-Lucy deconvolution).

The conformal bound's residuals are the map's error plus the held-out target's own noise
(common/conformal.py); this recovers the error's histogram from theirs. Numpy only.
"""

from __future__ import annotations

import math

import numpy as np

DECONVOLUTION_ITERATIONS = 300  # Richardson-Lucy steps (measured: 100-1000 move a margin < 0.002)


def deconvolve(
    counts: np.ndarray, var: float, iterations: int = DECONVOLUTION_ITERATIONS
) -> np.ndarray:
    """A residual histogram (steps over [-1, 1]) with a Gaussian noise of variance `var` taken
    out (var < 0: added), the same total.

    Residual = the model's error + the target's noise, independent, so the residuals' law is the
    error's convolved with the noise's; Richardson-Lucy iterations (Richardson 1972, Lucy 1974:
    the EM algorithm for this mixture, which keeps the histogram non-negative) undo the
    convolution, starting from the residuals themselves. A standard deviation under half a
    step changes nothing at this resolution and is left alone."""
    h = np.asarray(counts, dtype=np.float64)
    total = float(h.sum())
    step = 2.0 / h.size
    if total <= 0.0 or abs(var) < (step / 2.0) ** 2:
        return h
    sd = math.sqrt(abs(var))
    half = min(int(math.ceil(4.0 * sd / step)), (h.size - 1) // 2)
    x = np.arange(-half, half + 1) * step
    kernel = np.exp(-0.5 * (x / sd) ** 2)
    kernel /= kernel.sum()
    if var < 0.0:
        return np.convolve(h, kernel, mode="same") * (total / max(float(h.sum()), 1e-300))
    observed = h / total
    est = observed.copy()
    for _ in range(iterations):
        blurred = np.convolve(est, kernel, mode="same")
        ratio = np.divide(observed, blurred, out=np.zeros_like(observed), where=blurred > 1e-300)
        est *= np.convolve(ratio, kernel[::-1], mode="same")
    est *= total / max(float(est.sum()), 1e-300)
    return est
