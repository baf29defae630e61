"""Bench: what a federated round costs in the RSRP mode against the link mode, deployment engine.

Run from the repository root: python -m bench.mode_round [--uavs 10] [--rounds 8] [--repeat 2]

`uavfl train` (the deployment engine: a real SuperLink and one worker + SuperNode + executor per
UAV on 127.0.0.1) runs the same federation in each mode, alternating link / rsrp `--repeat`
times so a change of the machine's speed hits both, each time in a fresh folder. Per run: the
median of the rounds' `round_s` (metrics.jsonl: push to last reply) over rounds 2.. (round 1
also waits for the UAVs' apps to load), and the whole run's wall time. The ratio rsrp / link is
the number to read: a machine shared with other work moves both.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.report import add_out_option, start


def one_run(mode: str, args: argparse.Namespace, out: Path) -> tuple[float, float]:
    """(median round seconds over rounds 2.., wall seconds) of one `uavfl train`."""
    cmd = [sys.executable, "-m", "uavfl", "train", "--measurement", mode]
    cmd += ["--uavs", str(args.uavs), "--rounds", str(args.rounds)]
    cmd += ["--local-steps", str(args.local_steps), "--measurements", str(args.measurements)]
    cmd += ["--holdout-every", "5", "--calibrate-every", "0", "--eval-grid", "10"]
    cmd += ["--eval-draws", "100", "--seed", str(args.seed), "--out", str(out)]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"uavfl train --measurement {mode} failed: {proc.stderr[-2000:]}")
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    return statistics.median(r["round_s"] for r in rows if r["round"] >= 2), wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--uavs", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--local-steps", type=int, default=10)
    ap.add_argument("--measurements", type=int, default=500)
    ap.add_argument("--repeat", type=int, default=2, help="link / rsrp pairs, alternating")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=1200.0, help="seconds per training run")
    add_out_option(ap)
    args = ap.parse_args()
    start(args.out)
    results: dict[str, list[tuple[float, float]]] = {"link": [], "rsrp": []}
    with tempfile.TemporaryDirectory(prefix="mode-round-") as tmp:
        for i in range(args.repeat):
            for mode in ("link", "rsrp"):
                got = one_run(mode, args, Path(tmp) / f"{mode}-{i}")
                results[mode].append(got)
                print(f"run {i + 1} {mode}: median round {got[0]:.2f} s, wall {got[1]:.1f} s")
    med = {m: statistics.median(r[0] for r in v) for m, v in results.items()}
    wall = {m: statistics.median(r[1] for r in v) for m, v in results.items()}
    print(
        f"\nU = {args.uavs}, R = {args.rounds}, H = {args.local_steps}, {args.measurements} "
        "measurements per UAV and round, held-out every 5th\n"
        "| mode | median round s | median wall s |\n|---|---|---|"
    )
    for m in ("link", "rsrp"):
        print(f"| {m} | {med[m]:.2f} | {wall[m]:.1f} |")
    print(
        f"| rsrp / link | {med['rsrp'] / med['link']:.2f}x | {wall['rsrp'] / wall['link']:.2f}x |"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
