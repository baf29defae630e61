"""Bench: seconds from launching `uavfl serve` to its first /healthz 200 (the model served).

Run from the repository root: python -m bench.startup [--model PATH] [--repeat 2]
Three starts of the paper-scenario bench model (raster 10 m, the service default):
  fresh     empty cache folder: numba compiles the kernels, the raster is computed (a new install)
  kernels   compiled kernels cached, raster not (a model this host has not served before)
  cached    both cached (a restart, or every `--workers` process after the first)
The cache is $UAVFL_CACHE (numba/ and planner/ inside; a non-root container sets it to a folder it
owns). Targets: cached <= 5 s, fresh <= 30 s (PASS/FAIL printed), with the load average and the
CPU seconds the server had used by then (what the start costs on an idle machine).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
from pathlib import Path

from bench.load import bench_model, serve


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of the server process and its children so far (the part of the
    start-up time that does not depend on how busy the machine is)."""
    import psutil  # with locust (dev extra)

    p = psutil.Process(pid)
    procs = [p, *p.children(recursive=True)]
    return float(sum(q.cpu_times().user + q.cpu_times().system for q in procs))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--model", default=None, help="model file (default: the bench model)")
    ap.add_argument("--repeat", type=int, default=2, help="cached starts to time (best shown)")
    args = ap.parse_args(argv)
    model = Path(args.model) if args.model else bench_model()
    work = Path(tempfile.mkdtemp(prefix="uavfl-startup-"))
    rows = []
    try:
        cache = work / "cache"
        env = {"UAVFL_CACHE": str(cache), "NUMBA_CACHE_DIR": str(cache / "numba")}
        for name in ["fresh", "kernels"] + ["cached"] * args.repeat:
            if name == "kernels":
                shutil.rmtree(cache / "planner", ignore_errors=True)
            load = os.getloadavg()[0]
            with serve(model, work / f"{name}.log", env=env, ready_s=300) as (_, proc, ready):
                cpu = cpu_seconds(proc.pid)
            rows.append((name, ready, load, cpu))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print("\n| start | launch -> /healthz 200 s | CPU s used by then | load average at launch |")
    print("|---|---|---|---|")
    for name, ready, load, cpu in rows:
        print(f"| {name} | {ready:.2f} | {cpu:.2f} | {load:.1f} |")
    fresh = rows[0][1]
    cached = min(r for n, r, _, _ in rows if n == "cached")
    print(f"{'PASS' if cached <= 5 else 'FAIL'}  cached start <= 5 s ({cached:.2f} s)")
    print(f"{'PASS' if fresh <= 30 else 'FAIL'}  fresh start <= 30 s ({fresh:.2f} s)")
    print(f"({os.cpu_count()} cores; the cache was {work / 'cache'}, removed)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
