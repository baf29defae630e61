"""How well the paper's MLP can represent each world's outage map, with unlimited clean data.

For every scenario it fits the model (paper layers behind each encoding option) directly to the
Monte Carlo truth on an n x n grid (soft labels, mini-batches of 2,048 grid points, Adam) and
prints the MAE against that same truth: the error left when data is no limit. Beside it, the MAE
of the truth smoothed with a Gaussian of 100 / 200 / 400 m against itself says how much of the
map lives below those scales. Ratios compare each world with paper-18 in the same run.

    python -m bench.representation [--n 200 --steps 2000 --scenarios paper-18,city-18]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bench import report

BATCH = 2048  # points per Adam step, drawn from the whole grid
OPTIONS = {
    "fourier 64 / 1.5 (default)": {"fourier_features": 64, "fourier_scale": 1.5},
    "fourier 256 / 6": {"fourier_features": 256, "fourier_scale": 6.0},
}


def fit(points: np.ndarray, outage: np.ndarray, width: float, length: float, steps: int,
        **enc: float) -> float:  # fmt: skip
    import torch

    from uavfl.common.model import ModelSpec, build_model, predict_outage

    spec = ModelSpec(width_m=width, length_m=length, encoding="fourier", **enc)  # type: ignore[arg-type]
    model = build_model(spec, init_seed=0)
    x = torch.tensor(points, dtype=torch.float32)
    y = torch.tensor(outage, dtype=torch.float32)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps, eta_min=3e-4)
        gen = torch.Generator().manual_seed(0)
        for _ in range(steps):
            idx = torch.randint(0, x.shape[0], (BATCH,), generator=gen)
            logp = torch.log_softmax(model(x[idx]), dim=-1)
            yb = y[idx]
            loss = -(yb * logp[:, 0] + (1 - yb) * logp[:, 1]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    return float(np.abs(predict_outage(model, points) - outage).mean())


def main() -> None:
    from scipy.ndimage import gaussian_filter

    from uavfl.common.scenario import load_scenario
    from uavfl.common.truth import truth_grid

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="truth grid n x n")
    ap.add_argument("--draws", type=int, default=1000, help="Monte Carlo draws per point")
    ap.add_argument("--steps", type=int, default=2000, help="Adam steps per fit")
    ap.add_argument("--scenarios", default="paper-18,uma-av-18,city-18")
    report.add_out_option(ap)
    args = ap.parse_args()
    report.start(args.out)
    import torch

    torch.set_num_threads(1)
    rows = []
    for name in args.scenarios.split(","):
        scn = load_scenario(name)
        truth = truth_grid(scn, n=args.n, draws=args.draws)
        o = truth.outage
        cell = scn.width_m / args.n
        smooth = [
            float(np.abs(gaussian_filter(o, s / cell, mode="nearest") - o).mean())
            for s in (100.0, 200.0, 400.0)
        ]
        fits = {}
        for label, enc in OPTIONS.items():
            t0 = time.monotonic()
            fits[label] = fit(truth.points, o.ravel(), scn.width_m, scn.length_m, args.steps, **enc)
            print(f"{name}: {label}: MAE {fits[label]:.4f} ({time.monotonic() - t0:.0f} s)",
                  flush=True)  # fmt: skip
        rows.append((name, float(o.std()), smooth, fits))
    base = rows[0][3]
    print(
        f"\nfit to the {args.n} x {args.n} truth ({args.draws} draws), "
        f"{args.steps} Adam steps of {BATCH} points"
    )
    print("| scenario | truth std | smoothing 100/200/400 m | " + " | ".join(OPTIONS) + " |")
    print("|---" * (3 + len(OPTIONS)) + "|")
    for name, std, smooth, fits in rows:
        cells = [f"{fits[k]:.4f} ({fits[k] / base[k]:.1f}x)" for k in OPTIONS]
        sm = " / ".join(f"{v:.3f}" for v in smooth)
        print(f"| {name} | {std:.3f} | {sm} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
