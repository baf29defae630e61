"""Bench: seconds and CPU seconds from launching `uavfl serve` to its first /healthz 200.

Run from the repository root: python -m bench.startup [--model PATH] [--repeat 2]
Three starts of the paper-scenario bench model (raster 10 m, the service default):
  fresh     empty cache folder: numba compiles the kernels, the raster is computed (a new install)
  kernels   compiled kernels cached, raster not (a model this host has not served before)
  cached    both cached (a restart, or every `--workers` process after the first)
The cache is $UAVFL_CACHE (numba/ and planner/ inside; a non-root container sets it to a folder it
owns). Targets: cached <= 5 s, fresh <= 30 s (PASS/FAIL printed). The machine is shared, so each
start also gets the load average at launch and the CPU seconds the server had used when it first
answered 200 (what the start costs on one idle core); "settled" is its CPU seconds once the
kernels compiled in the background after ready (modes other than the default) are done too.
The phases come from the server's own log: default-mode kernels ready, all kernels, the raster.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import report
from bench.load import REPO, bench_model, free_port
from uavfl.common import env as uenv
from uavfl.common.processes import stop
from uavfl.planner.remote import wait_healthy

PHASES = {
    "default-mode kernels": re.compile(r"kernels of mode \S+ ready in ([\d.]+) s"),
    "all kernels": re.compile(r"all planner kernels ready in ([\d.]+) s"),
    "raster": re.compile(r"\(raster (?:computed|from the cache) in ([\d.]+) s\)"),
}


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of the server process and its children so far (the part of the
    start-up time that does not depend on how busy the machine is)."""
    import psutil  # with locust (dev extra)

    p = psutil.Process(pid)
    procs = [p, *p.children(recursive=True)]
    return float(sum(q.cpu_times().user + q.cpu_times().system for q in procs))


def settle(pid: int, limit_s: float = 180.0) -> float:
    """CPU seconds once the server stops working (background compilation done): the first
    2 s in which it used under 0.05 CPU s; bounded by limit_s."""
    last = cpu_seconds(pid)
    t_end = time.monotonic() + limit_s
    while time.monotonic() < t_end:
        time.sleep(2.0)
        now = cpu_seconds(pid)
        if now - last < 0.05:
            return now
        last = now
    return math.nan


def start_once(model: Path, log: Path, env: dict[str, str], ready_s: float) -> dict[str, float]:
    """One `uavfl serve` on a free port until /healthz 200 and settled; stopped by its PID."""
    port = free_port()
    cmd = [sys.executable, "-m", "uavfl", "serve", "--model", str(model), "--host", "127.0.0.1"]
    cmd += ["--port", str(port), "--log-level", "info"]
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    with log.open("wb") as fh:
        proc = subprocess.Popen(
            cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO, env={**os.environ, **env}
        )
    try:
        wait_healthy(f"http://127.0.0.1:{port}", proc, ready_s, log, tail_chars=2000)
        ready = time.perf_counter() - t0  # from launch
        cpu = cpu_seconds(proc.pid)
        settled = settle(proc.pid)
    finally:
        stop(proc, grace_s=30, kill_wait_s=30)
    text = log.read_text(errors="replace")
    row = {"ready": ready, "cpu": cpu, "settled": settled, "load": load}
    for name, rx in PHASES.items():
        m = rx.search(text)
        row[name] = float(m.group(1)) if m else math.nan
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--model", default=None, help="model file (default: the bench model)")
    ap.add_argument("--repeat", type=int, default=2, help="cached starts to time (best shown)")
    report.add_out_option(ap)
    args = ap.parse_args(argv)
    report.start(args.out, argv)
    model = Path(args.model) if args.model else bench_model()
    work = Path(tempfile.mkdtemp(prefix="uavfl-startup-"))
    rows = []
    try:
        cache = work / "cache"
        env = {uenv.CACHE: str(cache), "NUMBA_CACHE_DIR": str(cache / "numba")}
        for name in ["fresh", "kernels"] + ["cached"] * args.repeat:
            if name == "kernels":
                shutil.rmtree(cache / "planner", ignore_errors=True)
            rows.append((name, start_once(model, work / f"{name}.log", env, ready_s=300)))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(
        "\n| start | launch -> /healthz 200 s | CPU s to ready | CPU s settled "
        "| load average at launch | default-mode kernels s | all kernels s | raster s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, r in rows:
        phases = " | ".join(f"{r[k]:.1f}" for k in PHASES)
        print(
            f"| {name} | {r['ready']:.2f} | {r['cpu']:.2f} | {r['settled']:.2f} "
            f"| {r['load']:.1f} | {phases} |"
        )
    fresh = rows[0][1]
    cached = min(r["ready"] for n, r in rows if n == "cached")
    print(f"{'PASS' if cached <= 5 else 'FAIL'}  cached start <= 5 s ({cached:.2f} s)")
    print(
        f"{'PASS' if fresh['ready'] <= 30 else 'FAIL'}  fresh start <= 30 s "
        f"({fresh['ready']:.2f} s at load {fresh['load']:.1f}; {fresh['cpu']:.2f} CPU s to ready)"
    )
    print(
        f"({os.cpu_count()} cores; phases in seconds from the server's log, the raster's "
        f"including its connectivity; the cache was {work / 'cache'}, removed)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
