"""Seconds per federated round for U UAVs: compute floor vs deployment engine vs simulation.

Prints one table; the ratios compare each engine with the compute floor measured in the same
run (the same U x H SGD steps + FedAvg in one warm process with one torch thread), so machine
noise affects both sides alike. Usage: python bench/fl_round.py [--uavs 10 --rounds 12 ...]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def compute_floor(rs, rounds: int) -> float:  # type: ignore[no-untyped-def]
    """The same work without any Flower: server.emulate.federated (U x H steps + FedAvg)."""
    import torch

    from uavfl.common.scenario import load_scenario
    from uavfl.study.emulate import federated

    torch.set_num_threads(1)
    stamps = [time.perf_counter()]
    with tempfile.TemporaryDirectory() as tmp:
        federated(
            load_scenario(rs.scenario or None),
            replace(rs, num_server_rounds=rounds),
            Path(tmp),
            on_round=lambda _r: stamps.append(time.perf_counter()),
        )
    times = np.diff(stamps)
    return float(statistics.median(times[1:]))


ENGINES = {
    "warm": ("deployment engine, warm executor", "deployment", "warm"),
    "flower": ("deployment engine, Flower SuperExec", "deployment", "flower"),
    "simulation": ("simulation engine", "simulation", "warm"),
}


def engine_round(rs, engine: str, executor: str) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    from uavfl.server.launcher import train_local

    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / engine)
        res = train_local(replace(rs, out_dir=out), engine, executor=executor)
    per_round = [r["round_s"] for r in res.rows]
    return statistics.median(per_round[1:]), res.elapsed_s


def main() -> None:
    from uavfl.common.runconfig import RunSettings

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--uavs", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=12, help="rounds per engine (first excluded)")
    ap.add_argument("--local-steps", type=int, default=10)
    ap.add_argument(
        "--engines",
        default="warm,flower,simulation",
        help="comma list of: warm (deployment, uavfl's warm ClientApp executor), flower "
        "(deployment, Flower's SuperExec: a process per message), simulation",
    )
    args = ap.parse_args()
    rs = RunSettings(
        num_uavs=args.uavs,
        num_server_rounds=args.rounds,
        local_steps=args.local_steps,
        eval_grid=20,
        eval_draws=200,
    )
    floor = compute_floor(rs, args.rounds)
    rows = [("compute floor (one warm process)", floor, float("nan"))]
    for key in args.engines.split(","):
        if key not in ENGINES:
            ap.error(f"unknown engine {key!r}; choose from {', '.join(ENGINES)}")
        name, engine, executor = ENGINES[key]
        med, total = engine_round(rs, engine, executor)
        rows.append((name, med, total))
    flower = next((sec for name, sec, _ in rows if name == ENGINES["flower"][0]), float("nan"))
    print(
        f"\nU = {args.uavs}, H = {args.local_steps}, batch 500, median of rounds 2..{args.rounds}"
    )
    print(
        f"| {'run':<36} | {'s / round':>9} | {'x floor':>8} | {'Flower SuperExec / run':>22} "
        f"| {'whole run s':>11} |"
    )
    print(f"|{'-' * 38}|{'-' * 11}|{'-' * 10}|{'-' * 24}|{'-' * 13}|")
    for name, sec, total in rows:
        print(
            f"| {name:<36} | {sec:9.3f} | {sec / floor:8.2f} | {flower / sec:22.2f} "
            f"| {total:11.1f} |"
        )


if __name__ == "__main__":
    main()
