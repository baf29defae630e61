"""Regenerate the README's city figure: the city-18 truth beside a trained model, a planned path.

    python scripts/city_figure.py --model runs/city-fig     # a trained city-18 model (or folder)
    python scripts/city_figure.py --train runs/city-fig     # train one first (~20 min here)

--train runs `uavfl train --engine simulation --uavs 10 --rounds 200 --scenario city-18
--fourier-features 256 --fourier-scale 6` (the best setting of docs/bench/city-training.txt).
Then: the Monte Carlo truth (common/truth.py, cached), the model's map on the same grid and its
MAE; a start/goal pair joined on the learned map at P0 but not by the straight segment, planned
by the planner (RRT*, fast mode) on the learned map; every waypoint's TRUE outage (Monte Carlo);
a fine truth in a window around the worst waypoint, with the buildings; the figure
(study.figures.save_truth_vs_learned_with_path) and the numbers, printed.
"""

from __future__ import annotations

import argparse
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np

from uavfl.common import env

REPO = Path(__file__).resolve().parents[1]
TRAIN = [
    *("--engine", "simulation", "--uavs", "10", "--rounds", "200", "--scenario", "city-18"),
    *("--fourier-features", "256", "--fourier-scale", "6"),
]


def candidate_pairs(planner, learned, xs, ys, p0, rng, min_m, want=10):  # type: ignore[no-untyped-def]
    """Up to `want` of 400 random pairs of well-covered cells (learned outage <= p0 - 0.1) at
    least min_m apart that the learned map joins below p0 - 0.02 (room for a verified corridor)
    while their straight segment is not connected, farthest first."""
    cells = np.argwhere(learned <= p0 - 0.1)
    found: list[tuple[tuple[float, float], tuple[float, float]]] = []
    for _ in range(400):
        if len(found) >= want:
            break
        a, b = cells[rng.choice(len(cells), size=2, replace=False)]
        s = (float(xs[a[1]]), float(ys[a[0]]))
        g = (float(xs[b[1]]), float(ys[b[0]]))
        if math.dist(s, g) < min_m:
            continue
        need = planner.min_feasible_p0(s, g)  # cheap (the raster): before the exact check
        if need is None or need > p0 - 0.02 or planner.straight(s, g, p0) is not None:
            continue
        found.append((s, g))
    return sorted(found, key=lambda sg: -math.dist(*sg))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", type=Path, help="a trained city-18 model file or training folder")
    src.add_argument("--train", type=Path, metavar="DIR", help="train one into DIR first")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "img" / "city_truth_vs_learned.png")
    ap.add_argument("--p0", type=float, default=0.4, help="outage threshold of the path")
    ap.add_argument("--truth-grid", type=int, default=100, help="truth grid n (n x n)")
    ap.add_argument("--truth-draws", type=int, default=1000, help="Monte Carlo draws per point")
    ap.add_argument("--waypoint-draws", type=int, default=2000, help="draws per waypoint check")
    ap.add_argument("--window-m", type=float, default=1500.0, help="side of the zoom window")
    ap.add_argument("--window-step-m", type=float, default=25.0, help="truth step in the zoom")
    ap.add_argument("--min-pair-m", type=float, default=4000.0, help="least start-goal distance")
    ap.add_argument("--raster", type=float, default=10.0, help="planner raster cell (m)")
    ap.add_argument("--budget", type=float, default=120.0, help="planning time budget (s)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from uavfl.common.channel import outage_monte_carlo
    from uavfl.common.errors import PlanFailure
    from uavfl.common.model import get_weights, predict_outage
    from uavfl.common.modelfile import load_model
    from uavfl.common.scenario import city_buildings, load_scenario
    from uavfl.common.truth import truth_grid
    from uavfl.planner.model_store import resolve_target
    from uavfl.study.figures import save_truth_vs_learned_with_path
    from uavfl.study.methods import build_planner

    if args.train is not None:
        cmd = [sys.executable, "-m", "uavfl", "train", *TRAIN, "--out", str(args.train)]
        print("city_figure:", " ".join(cmd[2:]), flush=True)
        subprocess.run(cmd, check=True, cwd=REPO)
    model, meta = load_model(resolve_target(args.model or args.train))
    scn = load_scenario("city-18")
    if meta.scenario_sha256 != scn.sha256:
        raise SystemExit(f"city_figure: the model is of {meta.scenario_name}, not city-18")

    truth = truth_grid(scn, n=args.truth_grid, draws=args.truth_draws)
    learned = predict_outage(model, truth.points).reshape(truth.outage.shape)
    mae = float(np.mean(np.abs(learned - truth.outage)))
    planner = build_planner(meta.spec, get_weights(model), scn, args.raster)
    rng = np.random.default_rng(args.seed)
    res = None
    for start, goal in candidate_pairs(
        planner, learned, truth.xs, truth.ys, args.p0, rng, args.min_pair_m
    )[:5]:
        try:
            res = planner.plan(
                start, goal, args.p0, mode="fast", seed=args.seed, budget_s=args.budget
            )
            break
        except PlanFailure as err:
            print(f"city_figure: pair {start} -> {goal}: {err}; the next one", flush=True)
    if res is None:
        raise SystemExit(f"city_figure: no path planned at P0 = {args.p0} (see above)")
    true_out, _ = outage_monte_carlo(
        scn, res.waypoints, draws=args.waypoint_draws, rng=np.random.default_rng([args.seed, 7])
    )
    # The zoom: a window around the waypoint that is worst in truth, inside the area.
    half = args.window_m / 2
    cx, cy = res.waypoints[int(np.argmax(true_out))]
    x0 = float(np.clip(cx - half, 0.0, scn.width_m - args.window_m))
    y0 = float(np.clip(cy - half, 0.0, scn.length_m - args.window_m))
    n_w = max(2, round(args.window_m / args.window_step_m))
    wx = x0 + (np.arange(n_w) + 0.5) * args.window_m / n_w
    wy = y0 + (np.arange(n_w) + 0.5) * args.window_m / n_w
    gx, gy = np.meshgrid(wx, wy)
    win, _ = outage_monte_carlo(
        scn,
        np.column_stack([gx.ravel(), gy.ravel()]),
        draws=args.truth_draws,
        rng=np.random.default_rng([args.seed, 8]),
    )
    above = float(np.mean(true_out > args.p0))
    title = (
        f"city-18 (ITU-R P.1410 city, 18 sites x 3 sectors): model {meta.version}, MAE vs "
        f"truth {mae:.3f}\npath {res.length_m / 1000:.1f} km planned at P0 = {args.p0:g}: max "
        f"predicted outage {res.max_outage:.2f}, max true outage {true_out.max():.2f}, "
        f"{100 * above:.0f}% of its waypoints above P0 in truth"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig_args = (
        scn,
        truth.outage,
        learned,
        res.waypoints,
        true_out,
        args.p0,
        city_buildings(scn),
        (x0, y0, x0 + args.window_m, y0 + args.window_m),
        win.reshape(n_w, n_w),
        title,
    )
    dump = env.city_figure_dump()
    if dump is not None:  # the inputs, to iterate on the figure alone
        with open(dump, "wb") as fh:
            pickle.dump(fig_args, fh)
    save_truth_vs_learned_with_path(args.out, *fig_args)
    print(f"model {meta.version} (round {meta.round}) of {meta.scenario_name}")
    print(
        f"MAE vs truth ({args.truth_grid} x {args.truth_grid}, {args.truth_draws} draws): {mae:.4f}"
    )
    print(
        f"path at P0 = {args.p0:g} from ({start[0]:.0f}, {start[1]:.0f}) to "
        f"({goal[0]:.0f}, {goal[1]:.0f}): {len(res.waypoints)} waypoints, "
        f"{res.length_m:.0f} m, max predicted outage {res.max_outage:.3f}"
    )
    print(
        f"true outage along it ({args.waypoint_draws} draws per waypoint): max "
        f"{true_out.max():.3f}, mean {true_out.mean():.3f}, above P0 at {100 * above:.1f}% "
        f"of the waypoints"
    )
    print(f"wrote {args.out} ({args.out.stat().st_size / 1024:.0f} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
