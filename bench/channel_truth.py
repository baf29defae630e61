"""Seconds for a 100 x 100 ground-truth grid (1,000 fading draws) on every embedded scenario.

Run from the repository root: `python -m bench.channel_truth [--n 100] [--draws 1000]`. The first
use of each world (its shadowing maps, its city raster, the numba kernels) is timed apart from the
grid; the grid is computed without the disk cache. Budget: <= 60 s per scenario.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bench import report
from uavfl.common.channel import mean_rx_power, sample_labels
from uavfl.common.scenario import EMBEDDED, load_scenario
from uavfl.common.truth import compute_truth_grid

BUDGET_S = 60.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--draws", type=int, default=1000)
    report.add_out_option(ap)
    args = ap.parse_args()
    report.start(args.out)
    rows = []
    for name in EMBEDDED:
        t0 = time.perf_counter()
        scn = load_scenario(name)
        mean_rx_power(scn, np.array([[1.0, 1.0]]))  # builds the world (and compiles kernels)
        t_world = time.perf_counter() - t0
        pts = np.random.default_rng(0).uniform(0, [scn.width_m, scn.length_m], size=(500, 2))
        t0 = time.perf_counter()
        for _ in range(10):
            sample_labels(scn, pts, np.random.default_rng(1))
        t_labels = (time.perf_counter() - t0) / 10
        t0 = time.perf_counter()
        g = compute_truth_grid(scn, n=args.n, draws=args.draws)
        t_grid = time.perf_counter() - t0
        rows.append((name, scn.n_cells, t_world, t_labels, t_grid, float(np.mean(g.outage <= 0.3))))
    base = rows[0][4]
    print(f"truth grid {args.n} x {args.n}, {args.draws} draws (budget {BUDGET_S:.0f} s)")
    print(
        f"{'scenario':<12} {'cells':>5} {'world s':>8} {'500 labels ms':>14} {'grid s':>8} "
        f"{'ratio':>6} {'P_out<=0.3':>10} {'ok':>3}"
    )
    for name, cells, tw, tl, tg, frac in rows:
        ok = "yes" if tg <= BUDGET_S else "NO"
        print(
            f"{name:<12} {cells:>5} {tw:>8.2f} {tl * 1e3:>14.1f} {tg:>8.2f} {tg / base:>6.2f} "
            f"{frac:>10.3f} {ok:>3}"
        )


if __name__ == "__main__":
    main()
