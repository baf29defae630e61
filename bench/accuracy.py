"""Accuracy of a trained model file against a fine Monte Carlo ground truth.

Prints MAE over the whole area, the max error, the MAE within 500 m of any GBS and per GBS.
Usage: python -m bench.accuracy OUT/global_model.safetensors [--grid 100 --draws 2000]
"""

from __future__ import annotations

import argparse

import numpy as np

from bench import report
from uavfl.common.model import predict_outage
from uavfl.common.modelfile import load_model
from uavfl.common.scenario import load_scenario
from uavfl.common.truth import NEAR_GBS_M, map_errors, near_gbs_mask, truth_grid


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("model", help="a model file written by `uavfl train`")
    ap.add_argument("--grid", type=int, default=100, help="truth grid points per side")
    ap.add_argument("--draws", type=int, default=2000, help="fading draws per truth point")
    ap.add_argument("--scenario", default="", help="scenario TOML (default: embedded paper-18)")
    report.add_out_option(ap)
    args = ap.parse_args()
    report.start(args.out)
    model, meta = load_model(args.model)
    scn = load_scenario(args.scenario or None)
    truth = truth_grid(scn, n=args.grid, draws=args.draws)
    pred = predict_outage(model, truth.points)
    t = truth.outage.ravel()
    near = near_gbs_mask(scn.gbs_xy, truth.points)
    err = map_errors(pred, t, near)
    print(
        f"model {args.model} (round {meta.round}); "
        f"truth {args.grid}x{args.grid}, {args.draws} draws"
    )
    print(f"| {'where':<28} | {'points':>6} | {'MAE':>7} | {'max err':>7} |")
    print(f"|{'-' * 30}|{'-' * 8}|{'-' * 9}|{'-' * 9}|")
    print(f"| {'whole area':<28} | {t.size:6d} | {err['mae']:7.4f} | {err['max_err']:7.4f} |")
    ae = np.abs(pred - t)
    print(
        f"| {f'within {NEAR_GBS_M:.0f} m of any GBS':<28} | {near.sum():6d} | "
        f"{err['mae_near_gbs']:7.4f} | {ae[near].max():7.4f} |"
    )
    for j, (x, y) in enumerate(scn.gbs_xy):
        one = near_gbs_mask(scn.gbs_xy[j], truth.points)
        if one.any():
            print(
                f"| {f'GBS {j} ({x:.0f}, {y:.0f})':<28} | {one.sum():6d} | "
                f"{ae[one].mean():7.4f} | {ae[one].max():7.4f} |"
            )


if __name__ == "__main__":
    main()
