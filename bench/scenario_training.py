"""Federated training on each world: MAE vs the Monte Carlo truth per scenario and encoding.

In one process (study/emulate.py `federated`: the federation's UAVs, seeds and m_u-weighted
FedAvg, the paper's settings otherwise: U = 10, H = 10, batch 500, 500 new measurements per UAV
per round), for every scenario x Fourier option, then the MAE of the final model against the
eval-grid truth (40 x 40, 1,000 draws: the ServerApp's yardstick, server/evaluate.py).

    python -m bench.scenario_training [--rounds 40] [--scenarios paper-18,uma-av-18,city-18]
        [--fourier 64/1.5,256/6] [--out docs/bench/scenario_training.txt]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from bench import report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--uavs", type=int, default=10)
    ap.add_argument("--scenarios", default="paper-18,uma-av-18,city-18")
    ap.add_argument("--fourier", default="64/1.5,256/6", help="FEATURES/SCALE, comma-separated")
    report.add_out_option(ap)
    args = ap.parse_args(argv)
    report.start(args.out, argv)
    import torch

    from uavfl.common.runconfig import RunSettings
    from uavfl.common.scenario import load_scenario
    from uavfl.server.evaluate import Evaluator
    from uavfl.study.emulate import federated

    torch.set_num_threads(1)  # as each UAV process trains
    base = RunSettings(num_uavs=args.uavs, min_uavs=1, num_server_rounds=args.rounds)
    rows = []
    for name in args.scenarios.split(","):
        scn = load_scenario(name)
        ev = Evaluator(scn, base.eval_grid, base.eval_draws)
        for opt in args.fourier.split(","):
            feats, scale = opt.split("/")
            rs = replace(base, scenario=name, fourier_features=int(feats),
                         fourier_scale=float(scale))  # fmt: skip
            t0 = time.monotonic()
            with tempfile.TemporaryDirectory() as tmp:
                res = federated(scn, rs, Path(tmp))
            mae = ev.errors(res.spec, res.weights)["mae"]
            rows.append((name, opt, mae, time.monotonic() - t0))
            print(f"  {name} fourier {opt}: MAE {mae:.4f} ({rows[-1][3]:.0f} s)", flush=True)
    print(f"\nU {base.num_uavs}, R {base.num_server_rounds}, H {base.local_steps}, "
          f"{base.measurements_per_round} measurements per UAV a round, FedAvg; MAE vs the "
          f"{base.eval_grid} x {base.eval_grid} truth ({base.eval_draws} draws)")  # fmt: skip
    print("| scenario | fourier features / scale | MAE | wall s |\n|---|---|---|---|")
    for name, opt, mae, secs in rows:
        print(f"| {name} | {opt} | {mae:.4f} | {secs:.0f} |")
    report.finish()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
