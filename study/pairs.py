"""Start/goal pairs feasible in truth: plain (one connected region at P0) and with slack."""

from __future__ import annotations

import math

import numpy as np

from uavfl.common.truth import TruthGrid

Point = tuple[float, float]
SLACK = 0.05  # pairs: both ends and a connecting region at true outage <= P0 - SLACK
SLACK_PAIR_M = 2000.0  # least start-goal distance, where the region allows it


def truth_components(truth: TruthGrid, p0: float) -> tuple[np.ndarray, int]:
    """Connected regions of the TRUE map at p0 (4-neighbour cells of the truth grid)."""
    from scipy import ndimage

    lab, k = ndimage.label(truth.outage <= p0)
    return lab, int(k)


def truth_pairs(
    truth: TruthGrid, p0: float, n: int, rng: np.random.Generator, min_dist: float
) -> list[tuple[Point, Point]]:
    """n random start/goal pairs feasible in truth: two cells of one connected region.

    A region is chosen with probability proportional to its size squared (the law of a
    uniformly random pair of connected cells); pairs closer than min_dist are redrawn.
    """
    lab, k = truth_components(truth, p0)
    if k == 0:
        return []
    flat = lab.ravel()
    sizes = np.bincount(flat, minlength=k + 1)[1:].astype(np.float64)
    cells = [np.flatnonzero(flat == c + 1) for c in range(k)]
    prob = sizes**2 / np.sum(sizes**2)
    nx = truth.xs.size
    out: list[tuple[Point, Point]] = []
    for _ in range(200 * n):  # bounded: small regions may never give a far enough pair
        if len(out) >= n:
            break
        c = int(rng.choice(k, p=prob))
        a, b = rng.choice(cells[c], size=2)
        pa = (float(truth.xs[a % nx]), float(truth.ys[a // nx]))
        pb = (float(truth.xs[b % nx]), float(truth.ys[b // nx]))
        if math.dist(pa, pb) >= min_dist:
            out.append((pa, pb))
    return out


def slack_pairs(
    truth: TruthGrid,
    p0: float,
    n: int,
    rng: np.random.Generator,
    slack: float = SLACK,
    min_dist: float = SLACK_PAIR_M,
) -> list[tuple[Point, Point]]:
    """n pairs feasible in truth with slack: two cells of one connected region of the TRUE map
    at p0 - slack (so both ends too are at true outage <= p0 - slack), >= min_dist apart, or,
    in a region whose diameter (largest distance between two of its cells) is below min_dist,
    at least half its diameter apart.

    A region is drawn with probability proportional to its size squared (the law of a uniformly
    random connected pair of cells); then a start uniformly among its cells that have a cell far
    enough, and a goal uniformly among the cells far enough from that start. O(cells x hull).
    """
    from scipy.spatial import ConvexHull, QhullError

    lab, k = truth_components(truth, p0 - slack)
    if k == 0 or n <= 0:
        return []
    flat = lab.ravel()
    nx = truth.xs.size
    sizes = np.bincount(flat, minlength=k + 1)[1:].astype(np.float64)
    prob = sizes**2 / np.sum(sizes**2)
    cells = [np.flatnonzero(flat == c + 1) for c in range(k)]
    xy = np.column_stack(
        [truth.xs[np.arange(flat.size) % nx], truth.ys[np.arange(flat.size) // nx]]
    )
    # per region: its cells' positions, each cell's farthest distance within it, the need
    prep: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
    out: list[tuple[Point, Point]] = []
    for c in rng.choice(k, size=n, p=prob):
        c = int(c)
        if c not in prep:
            pts = xy[cells[c]]
            try:  # the farthest cell from any point is a vertex of the convex hull
                ext = pts[ConvexHull(pts).vertices] if len(pts) >= 3 else pts
            except QhullError:  # collinear cells
                ext = pts
            far = np.max(np.hypot(*(pts[:, None, :] - ext[None, :, :]).transpose(2, 0, 1)), axis=1)
            diameter = float(far.max())
            prep[c] = (pts, far, min_dist if diameter >= min_dist else 0.5 * diameter)
        pts, far, need = prep[c]
        a = pts[rng.choice(np.flatnonzero(far >= need))]
        d = np.hypot(*(pts - a).T)
        b = pts[rng.choice(np.flatnonzero(d >= need))]
        out.append(((float(a[0]), float(a[1])), (float(b[0]), float(b[1]))))
    return out
