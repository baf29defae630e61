"""Seconds per federated round for U UAVs: compute floor vs deployment engine vs simulation.

Prints one table; the ratios compare each engine with the compute floor measured in the same
run (the same U x H SGD steps + FedAvg, one torch thread per process, on as many processes as
the engine uses cores: `--floor-procs`, default the cores this machine has, as the simulation
engine's Ray actors and the deployment engine's UAV processes do), so machine noise affects
both sides alike. Usage: python -m bench.fl_round [--uavs 10 --rounds 12 ...]

`--windows 20-40,180-200` (with `--rounds 200 --engines simulation`: the paper's
configuration) also prints, per window of rounds, the median round time and the median time of
one UAV's call (ClientApp train() entry to exit), to show a round's cost does not grow with the
UAVs' data logs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench import report


def _floor_one(rs, rounds: int) -> list[float]:  # type: ignore[no-untyped-def]
    """One process: study.emulate.federated (its share of U x H steps + FedAvg), per round."""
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
    return list(np.diff(stamps))


def compute_floor(rs, rounds: int, procs: int = 1) -> float:  # type: ignore[no-untyped-def]
    """The same work without any Flower, on `procs` processes (one torch thread each).

    Each process trains its share of the U UAVs (ceil(U / procs)) for the same rounds; a round
    of the floor is the slowest process's round, as an engine's round waits for its last UAV.
    """
    import multiprocessing as mp

    procs = max(1, min(procs, rs.num_uavs))
    share = replace(rs, num_uavs=-(-rs.num_uavs // procs), min_uavs=1)
    if procs == 1:
        times = np.asarray(_floor_one(share, rounds))
    else:
        with mp.get_context("spawn").Pool(procs) as pool:
            per = pool.starmap(_floor_one, [(share, rounds)] * procs)
        times = np.max(np.asarray(per), axis=0)
    return float(statistics.median(times[1:]))


ENGINES = {
    "warm": ("deployment engine, warm executor", "deployment", "warm"),
    "flower": ("deployment engine, Flower SuperExec", "deployment", "flower"),
    "simulation": ("simulation engine", "simulation", "warm"),
}


def engine_round(rs, engine: str, executor: str, windows=()):  # type: ignore[no-untyped-def]
    from uavfl.server.local_run import train_local

    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / engine)
        res = train_local(replace(rs, out_dir=out), engine, executor=executor)
    per_round = [r["round_s"] for r in res.rows]
    for lo, hi in windows:
        rows = [r for r in res.rows if lo <= r["round"] <= hi]
        calls = [t[2] - t[1] for r in rows for t in r["clientapp_timeline_s"]]
        m_u = [statistics.median(r["uav_examples"].values()) for r in rows]
        med = statistics.median(per_round[lo - 1 : hi])
        print(
            f"{engine}: rounds {lo}-{hi}: median round {med:.3f}"
            f" s, median UAV call {statistics.median(calls):.3f} s, median m_u "
            f"{statistics.median(m_u):.0f}"
        )
    return statistics.median(per_round[1:]), res.elapsed_s


def main() -> None:
    from uavfl.common.runconfig import RunSettings

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--uavs", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=12, help="rounds per engine (first excluded)")
    ap.add_argument("--local-steps", type=int, default=10)
    ap.add_argument(
        "--windows",
        default="",
        help="comma list of round windows LO-HI: median round and UAV call time in each",
    )
    ap.add_argument(
        "--floor-procs",
        type=int,
        default=os.cpu_count() or 1,
        help="processes of the compute floor (default: this machine's cores, as the engines use)",
    )
    ap.add_argument(
        "--engines",
        default="warm,flower,simulation",
        help="comma list of: warm (deployment, uavfl's warm ClientApp executor), flower "
        "(deployment, Flower's SuperExec: a process per message), simulation",
    )
    report.add_out_option(ap)
    args = ap.parse_args()
    report.start(args.out)
    rs = RunSettings(
        num_uavs=args.uavs,
        num_server_rounds=args.rounds,
        local_steps=args.local_steps,
        eval_grid=20,
        eval_draws=200,
    )
    windows = [tuple(int(v) for v in w.split("-")) for w in args.windows.split(",") if w]
    floor = compute_floor(rs, min(args.rounds, 12), args.floor_procs)
    rows = [(f"compute floor ({args.floor_procs} warm process(es))", floor, float("nan"))]
    for key in args.engines.split(","):
        if key not in ENGINES:
            ap.error(f"unknown engine {key!r}; choose from {', '.join(ENGINES)}")
        name, engine, executor = ENGINES[key]
        med, total = engine_round(rs, engine, executor, windows)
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
