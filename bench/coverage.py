"""Bench: how good is the learned map, and is its confidence bound true, per world and mode?

Run from the repository root:

    python -m bench.coverage [--worlds paper-18 uma-av-18 city-18] [--modes link rsrp]
                             [--rounds 200] [--local-steps 10] [--measurements 500] [--uavs 10]
                             [--seed 0] [--pairs 15] [--work runs/coverage] [--reuse]
                             [--out FILE]

For each world and measurement mode it trains the paper's federation in one process (Algorithm 1
as the ServerApp aggregates: study/emulate.py; the UAVs' own logs; a held-out report at every
5th position) and computes the calibration the federation would (every UAV's evaluate step).
Against the exact truth (study/skies.py: the Rayleigh closed form, no Monte Carlo error) it
reports the MAE on the 50 x 50 grid and at random points, the share of uniformly random points
whose true outage is <= the bound at confidence 0.9 / 0.95 / 0.99 (all, and where 0.1 <= bound
<= 0.6), and with --pairs > 0, per P0 in {0.2, 0.3, 0.4} at confidence 0.95, on pairs feasible
in truth: pairs planned, waypoints true <= P0 + 0.02 and <= P0, length vs the margin-free path.
Model files land in WORK/WORLD-MODE/ (with run.json): `python -m bench.safety --run
WORK/WORLD-MODE` takes them further (margins, Monte Carlo truth). With --figure PNG it also
draws the city learned both ways beside the truth, with a path. Tune on other seeds than the
ones you report.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bench.report import add_out_option, start


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--worlds", nargs="+", default=["paper-18", "uma-av-18", "city-18"])
    ap.add_argument("--modes", nargs="+", default=["link", "rsrp"], choices=["link", "rsrp"])
    ap.add_argument("--rounds", type=int, default=200, help="federated rounds R (paper: 200)")
    ap.add_argument("--local-steps", type=int, default=10, help="H (paper: 10)")
    ap.add_argument("--measurements", type=int, default=500, help="per UAV and round (paper: 500)")
    ap.add_argument("--uavs", type=int, default=10, help="U (paper: 10)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the runs, points and pairs")
    ap.add_argument("--points", type=int, default=20_000, help="random points for coverage")
    ap.add_argument("--pairs", type=int, default=15, help="truth-feasible pairs per P0 (0: none)")
    ap.add_argument("--raster", type=float, default=10.0, help="planner raster cell (m)")
    ap.add_argument("--budget", type=float, default=2.0, help="planning budget per path (s)")
    ap.add_argument("--work", type=Path, default=Path("runs/coverage"), help="model folders")
    ap.add_argument("--figure", type=Path, help="PNG of the city learned both ways, with a path")
    ap.add_argument(
        "--reuse",
        action="store_true",
        help="keep the trained models a run of the same settings left in --work (its run.json)"
        " and only calibrate them again (for work on the calibration; train s shows nan)",
    )
    add_out_option(ap)
    args = ap.parse_args()
    start(args.out)
    from uavfl.common.errors import UavflError
    from uavfl.common.runconfig import RunSettings
    from uavfl.study import skies

    base = RunSettings(
        num_uavs=args.uavs,
        num_server_rounds=args.rounds,
        local_steps=args.local_steps,
        measurements_per_round=args.measurements,
        seed=args.seed,
        holdout_every=5,
    )
    print(
        f"U = {args.uavs}, R = {args.rounds}, H = {args.local_steps}, {args.measurements} "
        f"measurements per UAV and round, seed {args.seed}; truth exact (Rayleigh closed form); "
        f"{args.points} random points; band {skies.BAND[0]:g} <= bound <= {skies.BAND[1]:g}",
        flush=True,
    )
    try:
        runs = skies.run_skies(
            base,
            args.work,
            args.worlds,
            args.modes,
            args.points,
            args.pairs,
            args.raster,
            args.budget,
            say=lambda line: print(line, file=sys.stderr, flush=True),  # progress; the table below
            reuse=args.reuse,
        )
    except (UavflError, ValueError) as err:
        print(f"bench.coverage: error: {err}", file=sys.stderr)
        return 2
    print("\n" + skies.markdown(runs))
    if args.figure is not None:
        got = skies.save_city_figure(args.figure, runs)
        print(f"\nfigure: {got}" if got else "\nfigure: needs city-18 in both modes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
