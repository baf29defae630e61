"""Are `uavfl demo`'s training defaults a choice that holds on seeds it was not chosen on?

The demo's H (local steps), FedAdam server lr, rounds and measurements per round
(study/cli_demo.py DEMO_SETTINGS) were picked on seed 0 by MAE on the 40 x 40 truth grid, the
grid its headline MAE is reported on. This bench separates the two uses:

1. Tuning: the defaults and their neighbours (H 10 / 30 at the default lr; lr 0.03 / 0.05 at the
   default H) on TUNING seeds (100, 101, 102), scored on a different truth grid (37 x 37, whose
   points are none of the 40 x 40's). The default stands unless a neighbour's mean is lower.
2. Reporting: the defaults on HELD-OUT seeds (0, 1, 2), scored on the 40 x 40 grid: mean and
   spread, the numbers the user's guide quotes.

Each run is the federation in one process: the UAVs of study/emulate.py (the federation's seeds,
flights, fading draws and mini-batch streams), the ServerApp's m_u-weighted mean, then the
server step of Flower's FedAdam (flwr.serverapp.strategy.FedAdam with its defaults beta_1 0.9,
beta_2 0.99, tau 1e-3 and its bias-corrected step; `FedAdamStep`, checked against Flower's class
in tests/bench/test_demo_defaults.py). study/emulate.py's `federated` is FedAvg only.

    python -m bench.demo_defaults [--tuning-seeds 100,101,102] [--held-out-seeds 0,1,2]
        [--rounds 20] [--out docs/bench/demo_defaults.txt]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench import report

Weights = dict[str, np.ndarray]

TUNE_GRID = 37  # the tuning truth grid: no point of it is a point of the 40 x 40 grid
REPORT_GRID = 40  # the demo's (and the ServerApp's) evaluation grid


def train(rs: object, root: Path) -> tuple[object, Weights]:
    """The federation's rounds in this process (study/emulate.py `federated`: the run's
    strategy, FedAdam here, as the ServerApp runs it); the final global (spec, weights).
    Held-out reports are off: they never change the training rows, only cost time here."""
    from dataclasses import replace as _replace

    from uavfl.common.runconfig import RunSettings
    from uavfl.common.scenario import load_scenario
    from uavfl.study.emulate import federated

    assert isinstance(rs, RunSettings)
    scn = load_scenario(rs.scenario or None)
    tr = federated(scn, _replace(rs, holdout_every=0), root)
    return tr.spec, tr.weights


def mae(spec: object, w: Weights, n: int, draws: int) -> float:
    """MAE of the model against the Monte Carlo truth on the n x n grid (server/evaluate.py's)."""
    from uavfl.common.model import build_model, predict_outage, set_weights
    from uavfl.common.scenario import load_scenario
    from uavfl.common.truth import truth_grid

    truth = truth_grid(load_scenario(), n=n, draws=draws)
    model = build_model(spec)  # type: ignore[arg-type]
    set_weights(model, w)
    return float(np.abs(predict_outage(model, truth.points) - truth.outage.ravel()).mean())


def candidates(base: object) -> dict[str, object]:
    """The defaults and their neighbours, one knob moved at a time."""
    h, lr = base.local_steps, base.server_lr  # type: ignore[attr-defined]
    return {
        f"H {h}, lr {lr:g} (default)": base,
        f"H {h // 2}, lr {lr:g}": replace(base, local_steps=h // 2),  # type: ignore[type-var]
        f"H {h * 3 // 2}, lr {lr:g}": replace(base, local_steps=h * 3 // 2),  # type: ignore[type-var]
        f"H {h}, lr {lr - 0.01:g}": replace(base, server_lr=round(lr - 0.01, 4)),  # type: ignore[type-var]
        f"H {h}, lr {lr + 0.01:g}": replace(base, server_lr=round(lr + 0.01, 4)),  # type: ignore[type-var]
    }


def spread(xs: list[float]) -> str:
    sd = statistics.stdev(xs) if len(xs) > 1 else float("nan")
    return f"{statistics.mean(xs):.4f} +- {sd:.4f} (min {min(xs):.4f}, max {max(xs):.4f})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--tuning-seeds", default="100,101,102")
    ap.add_argument("--held-out-seeds", default="0,1,2")
    ap.add_argument("--rounds", type=int, default=None, help="rounds (default: the demo's)")
    ap.add_argument(
        "--only", default="", help="comma list of candidate indices to tune (0 = the default)"
    )
    report.add_out_option(ap)
    args = ap.parse_args(argv)
    report.start(args.out, argv)
    import torch

    from uavfl.study.cli_demo import DEMO_SETTINGS

    torch.set_num_threads(1)  # as each UAV process trains
    base = DEMO_SETTINGS
    if args.rounds:
        base = replace(base, num_server_rounds=args.rounds)
    draws = base.eval_draws
    tuning = [int(s) for s in args.tuning_seeds.split(",") if s]
    held = [int(s) for s in args.held_out_seeds.split(",") if s]
    cands = candidates(base)
    if args.only:
        keep = {int(i) for i in args.only.split(",")}
        cands = {k: v for i, (k, v) in enumerate(cands.items()) if i in keep}
    print(
        f"U {base.num_uavs}, R {base.num_server_rounds}, {base.measurements_per_round} new "
        f"measurements per UAV a round, {base.strategy}; truth {draws} draws per point",
        flush=True,
    )
    tuned: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, rs in cands.items():
            for seed in tuning:
                t0 = time.monotonic()
                spec, w = train(replace(rs, seed=seed), Path(tmp) / f"t{len(tuned)}-{seed}")  # type: ignore[type-var]
                e = mae(spec, w, TUNE_GRID, draws)
                tuned.setdefault(label, []).append(e)
                print(f"  tuning  {label:<24} seed {seed}: MAE ({TUNE_GRID} x {TUNE_GRID}) "
                      f"{e:.4f} ({time.monotonic() - t0:.0f} s)", flush=True)  # fmt: skip
        scores = []
        for seed in held:
            t0 = time.monotonic()
            spec, w = train(replace(base, seed=seed), Path(tmp) / f"h-{seed}")
            scores.append(mae(spec, w, REPORT_GRID, draws))
            print(f"  held-out seed {seed}: MAE ({REPORT_GRID} x {REPORT_GRID}) {scores[-1]:.4f} "
                  f"({time.monotonic() - t0:.0f} s)", flush=True)  # fmt: skip
    if tuned:
        print(f"\nTuning: seeds {tuning}, MAE vs the {TUNE_GRID} x {TUNE_GRID} truth")
        print("| setting | " + " | ".join(f"seed {s}" for s in tuning) + " | mean |")
        print("|---" * (len(tuning) + 2) + "|")
        for label, xs in tuned.items():
            cells = " | ".join(f"{x:.4f}" for x in xs)
            print(f"| {label} | {cells} | {statistics.mean(xs):.4f} |")
        best = min(tuned, key=lambda k: statistics.mean(tuned[k]))
        print(f"lowest mean: {best}")
    if scores:
        print(
            f"\nHeld out: the defaults on seeds {held}, MAE vs the {REPORT_GRID} x {REPORT_GRID} "
            f"truth: {spread(scores)} (mean +- sample std)"
        )
    report.finish()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
