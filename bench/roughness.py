"""Bench: how far a map learned from measurements can get on each world (its roughness).

Run from the repository root: python -m bench.roughness [--worlds ...] [--grid 50] [--out FILE]

Two numbers per world, both against the exact outage (Rayleigh closed form,
common/outage_exact.py):
- roughness: the mean |P(q) - P(q')| between a grid point q and a point q' at r metres in a
  random direction, r = 1, 2, 5, 10, 25, 50 m. A map that knows the outage exactly at every
  measured place but has to say something between them errs by about this at the spacing of
  the measurements;
- an oracle: the outage at each grid point estimated from the EXACT outage at N random places
  (no fading, no modem error, no censoring: more than any UAV can know) by a Gaussian kernel of
  bandwidth h over the nearest 64 of them. N = 1,000,000 is the paper configuration's number of
  measurements (10 UAVs x 200 rounds x 500), i.e. one per 100 m^2;
- a gain oracle: the same, but what it interpolates is every cell's EXACT large-scale gain
  (dB) at those places, the outage then computed from the interpolated gains through the
  closed form: what a map of the gains, learned from perfect RSRP of every cell (no modem
  error, no report floor), could reach at that density.
A learned map's MAE below the oracles' would be a surprise; the learned maps' numbers are
`python -m bench.coverage`'s.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from bench.report import add_out_option, start

RADII_M = (1.0, 2.0, 5.0, 10.0, 25.0, 50.0)
BANDWIDTHS_M = (5.0, 10.0, 25.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--worlds", nargs="+", default=["paper-18", "uma-av-18", "city-18"])
    ap.add_argument("--grid", type=int, default=50, help="n x n evaluation grid (cell centres)")
    ap.add_argument("--places", type=int, default=1_000_000, help="oracle's N exact places")
    ap.add_argument("--seed", type=int, default=0)
    add_out_option(ap)
    args = ap.parse_args()
    start(args.out)
    from scipy.spatial import cKDTree

    from uavfl.common.channel import mean_rx_power
    from uavfl.common.outage_exact import outage_from_powers, world_outage
    from uavfl.common.scenario import load_scenario
    from uavfl.common.truth import grid_axes

    head = ["world"] + [f"|dP| at {r:g} m" for r in RADII_M]
    head += [f"oracle MAE h = {h:g} m" for h in BANDWIDTHS_M]
    head += [f"gain oracle MAE h = {h:g} m" for h in BANDWIDTHS_M]
    rows = []
    for world in args.worlds:
        scn = load_scenario(world)

        xs, ys = grid_axes(scn, args.grid)
        gx, gy = np.meshgrid(xs, ys)
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        p_at = world_outage(scn, pts)
        rng = np.random.default_rng([args.seed, 0x2055])
        cells = [world]
        for r in RADII_M:
            ang = rng.uniform(0.0, 2.0 * np.pi, len(pts))
            q = pts + r * np.column_stack([np.cos(ang), np.sin(ang)])
            cells.append(f"{np.mean(np.abs(world_outage(scn, q) - p_at)):.4f}")
        places = rng.uniform([0, 0], [scn.width_m, scn.length_m], size=(args.places, 2))
        known = world_outage(scn, places)
        tree = cKDTree(places)
        plain, by_gain = [], []
        for h in BANDWIDTHS_M:  # one neighbour query per h serves both oracles
            d, i = tree.query(pts, k=64, distance_upper_bound=4 * h)
            w = np.where(np.isfinite(d), np.exp(-0.5 * (d / h) ** 2), 0.0)
            wsum = np.maximum(w.sum(axis=1), 1e-300)
            i = np.minimum(i, len(places) - 1)
            est = (w * known[i]).sum(axis=1) / wsum
            plain.append(f"{np.mean(np.abs(est - p_at)):.4f}")
            need, inv = np.unique(i, return_inverse=True)
            gain_db = 10.0 * np.log10(mean_rx_power(scn, places[need]))  # (m, J)
            g = (w[..., None] * gain_db[inv.reshape(i.shape)]).sum(axis=1) / wsum[:, None]
            est = outage_from_powers(10.0 ** (g / 10.0), scn.noise_w, scn.gamma_th)
            by_gain.append(f"{np.mean(np.abs(est - p_at)):.4f}")
        cells += plain + by_gain
        rows.append(cells)
        print(" | ".join(cells), file=sys.stderr, flush=True)  # progress; the table below
    print("\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for r in rows:
        print("| " + " | ".join(r) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
