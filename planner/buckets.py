"""A bucket grid over tree vertices (numba): insertion, nearest vertex and radius queries."""

from __future__ import annotations

import math

import numpy as np

from uavfl.common.jit import njit


@njit
def bucket_of(x: float, y: float, bsize: float, nbx: int, nby: int) -> tuple[int, int]:
    bx = int(x / bsize)
    by = int(y / bsize)
    bx = min(max(bx, 0), nbx - 1)
    by = min(max(by, 0), nby - 1)
    return bx, by


@njit
def insert(
    head: np.ndarray,
    nxt: np.ndarray,
    px: np.ndarray,
    py: np.ndarray,
    i: int,
    bsize: float,
    nbx: int,
    nby: int,
) -> None:
    bx, by = bucket_of(px[i], py[i], bsize, nbx, nby)
    b = by * nbx + bx
    nxt[i] = head[b]
    head[b] = i


@njit
def _scan(
    head: np.ndarray,
    nxt: np.ndarray,
    px: np.ndarray,
    py: np.ndarray,
    b: int,
    x: float,
    y: float,
    best: int,
    bd: float,
) -> tuple[int, float]:
    j = head[b]
    while j >= 0:
        d = (px[j] - x) ** 2 + (py[j] - y) ** 2
        if d < bd:
            bd = d
            best = j
        j = nxt[j]
    return best, bd


@njit
def nearest(
    head: np.ndarray,
    nxt: np.ndarray,
    px: np.ndarray,
    py: np.ndarray,
    x: float,
    y: float,
    bsize: float,
    nbx: int,
    nby: int,
) -> int:
    """Index of the vertex nearest to (x, y), scanning rings of buckets outwards; -1 if empty."""
    bx, by = bucket_of(x, y, bsize, nbx, nby)
    best = -1
    bd = np.inf
    rmax = max(nbx, nby)
    for r in range(rmax + 1):
        if r == 0:
            best, bd = _scan(head, nxt, px, py, by * nbx + bx, x, y, best, bd)
        else:
            for dx in range(-r, r + 1):
                for dy in (-r, r):
                    xx = bx + dx
                    yy = by + dy
                    if 0 <= xx < nbx and 0 <= yy < nby:
                        best, bd = _scan(head, nxt, px, py, yy * nbx + xx, x, y, best, bd)
            for dy in range(-r + 1, r):
                for dx in (-r, r):
                    xx = bx + dx
                    yy = by + dy
                    if 0 <= xx < nbx and 0 <= yy < nby:
                        best, bd = _scan(head, nxt, px, py, yy * nbx + xx, x, y, best, bd)
        # Every vertex in ring r + 1 or beyond is at least r * bsize away.
        if best >= 0 and math.sqrt(bd) <= r * bsize:
            break
    return best


@njit
def within(
    head: np.ndarray,
    nxt: np.ndarray,
    px: np.ndarray,
    py: np.ndarray,
    x: float,
    y: float,
    rad: float,
    bsize: float,
    nbx: int,
    nby: int,
    out: np.ndarray,
) -> int:
    """Write the indices of vertices within rad of (x, y) into out; returns how many (capped)."""
    r2 = rad * rad
    x0, y0 = bucket_of(x - rad, y - rad, bsize, nbx, nby)
    x1, y1 = bucket_of(x + rad, y + rad, bsize, nbx, nby)
    k = 0
    cap = out.shape[0]
    for yy in range(y0, y1 + 1):
        for xx in range(x0, x1 + 1):
            j = head[yy * nbx + xx]
            while j >= 0:
                if (px[j] - x) ** 2 + (py[j] - y) ** 2 <= r2 and k < cap:
                    out[k] = j
                    k += 1
                j = nxt[j]
    return k
