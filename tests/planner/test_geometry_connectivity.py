"""Raster kernels against brute force: segment tests, resampling, bottleneck connectivity."""

from __future__ import annotations

import itertools
import math
from collections import deque

import numpy as np
import pytest

from bench.oracles import disks_outage_fn
from uavfl.planner.connectivity import Connectivity, hop_offsets
from uavfl.planner.geometry import (
    max_step,
    resample,
    segment_below,
    segment_free,
    shortcut_below,
)
from uavfl.planner.outage_map import OutageMap, build_map


def _touched_cells_dense(free: np.ndarray, c: float, a: np.ndarray, b: np.ndarray) -> bool:
    """All cells hit by 20 000 points along the segment are free (brute force)."""
    t = np.linspace(0.0, 1.0, 20_000)[:, None]
    pts = a + t * (b - a)
    ix = np.clip(np.floor(pts[:, 0] / c).astype(int), 0, free.shape[1] - 1)
    iy = np.clip(np.floor(pts[:, 1] / c).astype(int), 0, free.shape[0] - 1)
    return bool(free[iy, ix].all())


def test_segment_free_is_sound_and_tight_against_dense_sampling() -> None:
    rng = np.random.default_rng(0)
    free = rng.random((40, 50)) > 0.08
    c = 10.0
    agree = 0
    for _ in range(400):
        a = rng.uniform([0, 0], [500, 400])
        b = rng.uniform([0, 0], [500, 400])
        exact = segment_free(free, c, c, a[0], a[1], b[0], b[1])
        dense = _touched_cells_dense(free, c, a, b)
        if exact:
            assert dense, f"segment {a} -> {b} called free but crosses a blocked cell"
        agree += exact == dense
    # Dense sampling can only miss corner clips; anything else is a bug.
    assert agree >= 390


def test_segment_through_a_cell_corner_needs_both_side_cells() -> None:
    free = np.ones((2, 2), dtype=bool)
    free[0, 1] = False  # one side cell of the corner at (10, 10)
    assert not segment_free(free, 10.0, 10.0, 5.0, 5.0, 15.0, 15.0)
    free[0, 1] = True
    assert segment_free(free, 10.0, 10.0, 5.0, 5.0, 15.0, 15.0)


def test_resample_bounds_every_step_and_keeps_vertices() -> None:
    pts = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 0.5], [137.3, 91.1]])
    out = resample(pts, 25.0)
    assert max_step(out) <= 25.0
    for p in pts:
        assert np.min(np.hypot(*(out - p).T)) == 0.0
    assert out[0].tolist() == pts[0].tolist() and out[-1].tolist() == pts[-1].tolist()
    exact = resample(np.array([[0.0, 0.0], [50.0, 0.0]]), 25.0)
    assert max_step(exact) <= 25.0 and len(exact) == 3


def test_hop_offsets_are_within_one_step() -> None:
    offs = hop_offsets(10.0, 10.0, 25.0)
    d = np.hypot(offs[:, 0] * 10.0, offs[:, 1] * 10.0)
    assert d.max() <= 25.0 and len(offs) == 20  # 8 neighbours + (2,0), (2,1) families
    coarse = hop_offsets(50.0, 50.0, 25.0)
    assert sorted(map(tuple, coarse.tolist())) == [(-1, 0), (0, -1), (0, 1), (1, 0)]


def _brute_bottleneck(
    values: np.ndarray, offs: np.ndarray, a: tuple[int, int], b: tuple[int, int]
) -> float:
    """Smallest threshold in the sorted values at which BFS joins a and b."""
    ny, nx = values.shape
    for t in np.unique(values):
        if values[a] > t or values[b] > t:
            continue
        seen = {a}
        q = deque([a])
        while q:
            y, x = q.popleft()
            if (y, x) == b:
                return float(t)
            for dy, dx in offs:
                yy, xx = y + dy, x + dx
                if 0 <= yy < ny and 0 <= xx < nx and (yy, xx) not in seen and values[yy, xx] <= t:
                    seen.add((yy, xx))
                    q.append((yy, xx))
    return math.inf


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bottleneck_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    vals = np.round(rng.random((12, 15)), 2)
    omap = OutageMap(150.0, 120.0, vals, vals, lambda xy: np.zeros(len(xy)))
    conn = Connectivity(omap, 25.0)
    nx = vals.shape[1]
    for (ay, ax), (by, bx) in itertools.islice(
        itertools.combinations(
            [(int(y), int(x)) for y, x in rng.integers(0, 12, (8, 2)) % [12, 15]], 2
        ),
        20,
    ):
        got = conn.cell_bottleneck(ay * nx + ax, by * nx + bx)
        assert got == _brute_bottleneck(vals, conn.offsets, (ay, ax), (by, bx))


def test_disconnected_regions_have_the_outage_between_as_bottleneck() -> None:
    # Two disks (outage 0.1) in a background of 0.9: joined only from p0 = 0.9 on.
    omap = build_map(disks_outage_fn([(200, 200, 100), (700, 200, 100)]), 1000.0, 400.0, 10.0)
    conn = Connectivity(omap, 25.0)
    assert conn.bottleneck((200, 200), (230, 210)) == pytest.approx(0.1)
    assert conn.bottleneck((200, 200), (700, 200)) == pytest.approx(0.9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bottleneck_path_is_a_hop_path_at_the_bottleneck(seed: int) -> None:
    # The spanning-tree path the least-P0 certificate uses: it starts and ends in the entry
    # cells of the two points, every step is a hop of the graph, and its largest outage is the
    # brute-force bottleneck (so every cell on it is free at that P0).
    rng = np.random.default_rng(seed)
    vals = np.round(rng.random((12, 15)), 2)
    vals[4:8, 5:9] = 0.99  # a high block in the middle to go around
    omap = OutageMap(150.0, 120.0, vals, vals, lambda xy: np.zeros(len(xy)))
    conn = Connectivity(omap, 25.0)
    ny, nx = vals.shape
    hops = {(int(dy), int(dx)) for dy, dx in conn.offsets}
    for _ in range(20):
        a, b = (tuple(p) for p in rng.uniform([0, 0], [150.0, 120.0], (2, 2)))
        raw, cells = conn.bottleneck_path(a, b)
        assert raw == conn.bottleneck(a, b) and cells.size >= 1
        assert cells[0] in conn.entry_cells(a) and cells[-1] in conn.entry_cells(b)
        iy, ix = np.divmod(cells, nx)
        assert {(int(y), int(x)) for y, x in zip(np.diff(iy), np.diff(ix), strict=True)} <= hops
        assert float(vals.ravel()[cells].max()) == raw
        ay, ax = divmod(int(cells[0]), nx)
        by, bx = divmod(int(cells[-1]), nx)
        assert raw == max(
            vals[ay, ax], vals[by, bx], _brute_bottleneck(vals, conn.offsets, (ay, ax), (by, bx))
        )


def test_bottleneck_path_is_empty_between_regions_never_joined() -> None:
    # A wall of cells at outage inf (never linked): no path, bottleneck inf.
    vals = np.full((6, 12), 0.2)
    vals[:, 5:7] = np.inf
    omap = OutageMap(120.0, 60.0, vals, vals, lambda xy: np.zeros(len(xy)))
    conn = Connectivity(omap, 25.0)
    raw, cells = conn.bottleneck_path((10.0, 30.0), (110.0, 30.0))
    assert raw == math.inf and cells.size == 0
    raw, cells = conn.bottleneck_path((10.0, 30.0), (40.0, 10.0))
    assert raw == pytest.approx(0.2) and cells.size >= 1


def test_resample_keeps_short_edges_and_cuts_long_ones() -> None:
    # Edges <= one step stay as they are (no new points); a longer one is cut into equal
    # pieces <= one step, its end vertices kept.
    pts = np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 25.0], [120.0, 25.0], [121.0, 25.0]])
    out = resample(pts, 25.0)
    assert np.array_equal(out[:3], pts[:3]) and np.array_equal(out[-2:], pts[-2:])
    assert len(out) == 8 and max_step(out) <= 25.0
    np.testing.assert_allclose(out[3:6, 0], [45.0, 70.0, 95.0])


def test_pull_keeps_the_ends_and_one_step_hops() -> None:
    # Every cell above the level: only hops <= one step join kept points, as thinning does.
    from uavfl.planner.certificate import pull

    rng = np.random.default_rng(0)
    pts = np.cumsum(rng.uniform(-6.0, 6.0, (400, 2)), axis=0) + 500.0  # a winding walk < 9 m
    out = pull(np.ones((100, 100)), (10.0, 10.0), pts, 0.5, 25.0)
    assert np.array_equal(out[0], pts[0]) and np.array_equal(out[-1], pts[-1])
    assert max_step(out) <= 25.0 and len(out) < len(pts) / 2
    rows = {tuple(p) for p in pts}
    assert all(tuple(p) in rows for p in out)  # a subsequence: only path points
    # Every cell at or below it: the walk's ends joined directly.
    assert len(pull(np.zeros((100, 100)), (10.0, 10.0), pts, 0.5, 25.0)) == 2


def test_segment_below_is_segment_free_on_the_mask_at_the_level() -> None:
    # The certificate's shortcut tests segments on the raster at a level without building the
    # mask: the same walk, so the same answer as segment_free on grid <= level, corners included.
    rng = np.random.default_rng(3)
    grid = np.round(rng.random((40, 50)), 2)
    for level in (0.5, 0.9, 0.97):
        free = grid <= level
        for _ in range(300):
            a, b = rng.uniform([0, 0], [500, 400], (2, 2))
            got = segment_below(grid, level, 10.0, 10.0, a[0], a[1], b[0], b[1])
            assert got == segment_free(free, 10.0, 10.0, a[0], a[1], b[0], b[1])
    corner = np.zeros((2, 2))
    corner[0, 1] = 0.8  # one side cell of the corner at (10, 10)
    assert not segment_below(corner, 0.5, 10.0, 10.0, 5.0, 5.0, 15.0, 15.0)
    assert segment_below(corner, 0.8, 10.0, 10.0, 5.0, 5.0, 15.0, 15.0)


def test_shortcut_below_keeps_the_ends_and_only_valid_edges() -> None:
    rng = np.random.default_rng(1)
    grid = np.round(rng.random((60, 60)), 2)
    grid[20:40, 10:50] = 0.99  # a block to go around
    pts = np.cumsum(rng.uniform(-6.0, 6.0, (500, 2)), axis=0) + 300.0  # a winding walk
    pts = np.clip(pts, 0.0, 600.0)
    for level in (0.6, 0.95):
        idx = shortcut_below(grid, level, 10.0, 10.0, pts, 25.0, 16)
        assert idx[0] == 0 and idx[-1] == len(pts) - 1 and np.all(np.diff(idx) > 0)
        assert np.all(np.diff(idx) <= 16)
        for i, j in zip(idx[:-1], idx[1:], strict=True):
            a, b = pts[i], pts[j]
            assert (
                j == i + 1
                or math.dist(a, b) <= 25.0
                or segment_free(grid <= level, 10.0, 10.0, a[0], a[1], b[0], b[1])
            )
    assert len(shortcut_below(np.zeros((60, 60)), 0.5, 10.0, 10.0, pts, 25.0, 16)) < len(pts) / 8


def test_the_pulled_certificate_is_short_valid_and_exact() -> None:
    # Around a high block: the certificate is a path of <= one-step waypoints whose largest exact
    # outage is its P0, the raster bottleneck; pulled taut it is far shorter than the tree path.
    from uavfl.planner.certificate import LeastP0
    from uavfl.planner.geometry import path_length

    omap = build_map(disks_outage_fn([(250, 250, 240), (750, 250, 240)]), 1000.0, 500.0, 10.0)
    conn = Connectivity(omap, 25.0)
    lp = LeastP0(omap, conn, 25.0)
    a, b = (100.0, 250.0), (900.0, 250.0)
    cert = lp.certificate(a, b)
    assert cert is not None and cert.p0 == pytest.approx(0.9)
    assert np.array_equal(cert.waypoints[0], a) and np.array_equal(cert.waypoints[-1], b)
    assert max_step(cert.waypoints) <= 25.0
    np.testing.assert_array_equal(cert.outage, omap.exact(cert.waypoints))
    assert cert.p0 == max(lp.bottleneck(a, b), float(cert.outage.max()))
    _, cells = conn.bottleneck_path(a, b)
    iy, ix = np.divmod(cells, omap.shape[1])
    tree = np.vstack([[a], np.column_stack([(ix + 0.5) * 10.0, (iy + 0.5) * 10.0]), [b]])
    assert path_length(tree) > 1.2 * math.dist(a, b)  # the tree path winds here ...
    assert path_length(cert.waypoints) < 1.01 * math.dist(a, b)  # ... the certificate does not
