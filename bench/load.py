"""Bench: a real `uavfl serve` under HTTP load (locust), and its start-up time.

Run from the repository root:
  python -m bench.load [--model PATH] [--workers 1,2] [--users 32] [--time 60] [--startup]

For each worker count: starts `uavfl serve --workers N` on a free 127.0.0.1 port, picks queries
from the served model (600 m pairs whose straight segment is connected, long feasible pairs,
infeasible pairs, 100-point /outage batches), measures the server-side `planning_ms` of the short
pairs one by one, then runs locust headless (32 users, no think time; the load generator shares
the machine's cores with the service) and prints req/s and p50/p99 per route, with PASS/FAIL of
the targets: >= 100 req/s, 0 errors, short-plan p99 <= 0.5 s, short planning_ms p50 <= 5 ms.
--startup also times launch -> /healthz 200 (bench/startup.py). The default model is the bench
planner's paper-scenario model (cached; fitted once).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from bench import report
from uavfl.common import env as uenv
from uavfl.common.processes import stop
from uavfl.planner.remote import wait_healthy

REPO = Path(__file__).resolve().parents[1]
LOCUSTFILE = Path(__file__).with_name("locustfile.py")
STEP = 25.0
WEIGHTS = {"short": 12, "long": 1, "infeasible": 2, "outage": 4}  # plans : /outage ~ 3.75 : 1


def bench_model() -> Path:
    """The bench planner's paper-scenario model (fitted centrally once, cached)."""
    from uavfl.common.truth import cache_dir

    path = cache_dir() / "bench-planner-model-v1.safetensors"
    if not path.is_file():
        from bench.oracles import train_model

        print("fitting a model centrally to the truth grid (once, cached) ...", flush=True)
        train_model(path, round_=1, steps=300)
    return path


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def serve(
    model: Path, log: Path, *extra: str, env: dict[str, str] | None = None, ready_s: float = 180
) -> Iterator[tuple[str, subprocess.Popen[bytes], float]]:
    """`uavfl serve` on a free port: (base URL, process, seconds from launch to /healthz 200);
    stopped by its PID (and its workers with it) on the way out, also on failure."""
    port = free_port()
    cmd = [sys.executable, "-m", "uavfl", "serve", "--model", str(model), "--host", "127.0.0.1"]
    cmd += ["--port", str(port), "--log-level", "warning", *extra]
    base = f"http://127.0.0.1:{port}"
    t0 = time.perf_counter()
    with log.open("wb") as fh:
        proc = subprocess.Popen(
            cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO, env={**os.environ, **(env or {})}
        )
    try:
        wait_healthy(base, proc, ready_s, log, tail_chars=2000)
        ready = time.perf_counter() - t0  # from launch
        # With --workers N the first 200 is one worker's: wait (bounded) until 40 answers in a
        # row, each on a new connection, are 200, so every worker serves the model.
        row = 0
        for _ in range(int(ready_s / 0.02)):
            if time.perf_counter() - t0 > 2 * ready_s:
                raise RuntimeError(f"not every worker came up: {log.read_text()[-2000:]}")
            ok = httpx.get(base + "/healthz", timeout=5).status_code == 200
            row = row + 1 if ok else 0
            if row >= 40:
                break
            time.sleep(0.02 if ok else 0.2)
        yield base, proc, ready
    finally:
        stop(proc, grace_s=30, kill_wait_s=30)


def pick_queries(base: str, seed: int = 0) -> dict[str, Any]:
    """Queries with known answers on the served model, each checked once against the service."""
    rng = np.random.default_rng(seed)
    grid = httpx.get(base + "/map", params={"step_m": 100}, timeout=60)
    grid.raise_for_status()
    grid = grid.json()
    xs, ys, out = np.asarray(grid["xs"]), np.asarray(grid["ys"]), np.asarray(grid["outage"])
    gy, gx = np.nonzero(out < 0.3)
    low = np.column_stack([xs[gx], ys[gy]])
    w, length = float(xs[-1] + 50), float(ys[-1] + 50)
    c = httpx.Client(base_url=base, timeout=60)
    # A model without calibration refuses every confidence (409 uncalibrated): its queries plan
    # on the predicted outage alone (confidence null).
    mean: dict[str, Any] = {} if c.get("/model").json().get("calibration") else {"confidence": None}
    short: list[dict[str, Any]] = []
    for _ in range(2000):
        if len(short) >= 40:
            break
        a = low[rng.integers(len(low))]
        th = rng.uniform(0, 2 * math.pi)
        b = a + 600.0 * np.array([math.cos(th), math.sin(th)])
        if not (0 <= b[0] <= w and 0 <= b[1] <= length):
            continue
        q = {"start": a.tolist(), "goal": b.round(1).tolist(), "p0": 0.5, **mean}
        r = c.post("/plan", json=q)
        if r.status_code == 200 and r.json()["iterations"] == 0:
            short.append(q)
    long: list[dict[str, Any]] = []
    infeasible: list[dict[str, Any]] = []
    for _ in range(400):
        if len(long) >= 6 and len(infeasible) >= 20:
            break
        a, b = low[rng.integers(len(low))], low[rng.integers(len(low))]
        if math.dist(a, b) < 7000:
            continue
        q = {"start": a.tolist(), "goal": b.tolist(), "p0": 0.3, **mean}
        r = c.post("/plan", json=q)
        if r.status_code == 409:
            d = r.json()["detail"]
            if len(infeasible) < 20:
                infeasible.append(q)
            mfp = d.get("min_feasible_p0")
            if len(long) < 6 and mfp is not None and mfp <= 0.8:
                q2 = {**q, "p0": round(min(0.95, mfp + 0.05), 2)}
                if c.post("/plan", json=q2).status_code == 200:
                    long.append(q2)
        elif r.status_code == 200 and r.json()["iterations"] > 0 and len(long) < 6:
            long.append(q)
    outage = [rng.uniform([0, 0], [w, length], (100, 2)).round(1).tolist() for _ in range(20)]
    c.close()
    if not (short and long and infeasible):
        raise RuntimeError(
            f"could not find queries: {len(short)} short, {len(long)} long, "
            f"{len(infeasible)} infeasible"
        )
    return {
        "short": short,
        "long": long,
        "infeasible": infeasible,
        "outage": outage,
        "outage_extra": mean,  # added to every /outage body
        "weights": WEIGHTS,
    }


def short_planning_ms(base: str, short: list[dict[str, Any]], n: int = 200) -> list[float]:
    """Server-side planning_ms of the short pairs, one request at a time."""
    ms = []
    with httpx.Client(base_url=base, timeout=30) as c:
        for i in range(n):
            ms.append(float(c.post("/plan", json=short[i % len(short)]).json()["planning_ms"]))
    return ms


def run_locust(base: str, queries: Path, users: int, secs: int, out: Path) -> list[dict[str, str]]:
    locust = shutil.which("locust", path=str(Path(sys.executable).parent)) or "locust"
    cmd = [locust, "-f", str(LOCUSTFILE), "--headless", "-u", str(users), "-r", str(users)]
    cmd += [
        "-t",
        f"{secs}s",
        "-H",
        base,
        "--only-summary",
        "--csv",
        str(out),
        "--loglevel",
        "ERROR",
    ]
    env = {**os.environ, uenv.LOAD_QUERIES: str(queries)}
    subprocess.run(
        cmd,
        env=env,
        cwd=REPO,
        check=False,
        timeout=secs + 120,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    with open(f"{out}_stats.csv") as fh:
        return list(csv.DictReader(fh))


def verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--model", default=None, help="model file (default: the bench model)")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts to compare")
    ap.add_argument("--users", type=int, default=32)
    ap.add_argument("--time", type=int, default=60, help="seconds of load per configuration")
    ap.add_argument("--startup", action="store_true", help="also time start-up (fresh, cached)")
    report.add_out_option(ap)
    args = ap.parse_args(argv)
    report.start(args.out, argv)
    model = Path(args.model) if args.model else bench_model()
    work = Path(tempfile.mkdtemp(prefix="uavfl-load-"))
    results = []
    targets: list[tuple[str, bool]] = []
    try:
        for workers in [int(w) for w in args.workers.split(",")]:
            load0 = os.getloadavg()[0]
            log = work / f"serve-{workers}.log"
            with serve(model, log, "--workers", str(workers)) as (base, _, ready):
                qs = pick_queries(base)
                qfile = work / "queries.json"
                qfile.write_text(json.dumps(qs))
                ms = short_planning_ms(base, qs["short"])
                load1 = os.getloadavg()[0]
                rows = run_locust(base, qfile, args.users, args.time, work / f"locust-{workers}")
            results.append((workers, ready, load0, load1, os.getloadavg()[0], ms, rows))
        for workers, ready, _load0, load1, load2, ms, rows in results:
            print(
                f"\n## uavfl serve --workers {workers}: {args.users} users, {args.time} s, "
                f"no think time; /healthz 200 after {ready:.1f} s; load average {load1:.1f} "
                f"before the run, {load2:.1f} after (2 cores shared with locust)"
            )
            print("| route | requests | failures | req/s | p50 ms | p99 ms |")
            print("|---|---|---|---|---|---|")
            by = {r["Name"]: r for r in rows}
            for r in rows:
                print(
                    f"| {r['Name']} | {r['Request Count']} | {r['Failure Count']} | "
                    f"{float(r['Requests/s']):.1f} | {r['50%']} | {r['99%']} |"
                )
            agg, short = by.get("Aggregated", {}), by.get("plan short", {})
            rps = float(agg.get("Requests/s", 0) or 0)
            fails = int(agg.get("Failure Count", 1) or 0)
            p99 = float(short.get("99%", "inf") or "inf")
            p50_ms = float(np.percentile(ms, 50))
            print(
                f"server-side planning_ms of the 600 m straight pairs (one at a time): "
                f"p50 {p50_ms:.2f} ms, p99 {np.percentile(ms, 99):.2f} ms"
            )
            checks = [
                (f"--workers {workers}: >= 100 req/s ({rps:.1f})", rps >= 100),
                (f"--workers {workers}: zero errors ({fails})", fails == 0),
                (f"--workers {workers}: short-plan p99 <= 500 ms ({p99:g} ms)", p99 <= 500),
                (f"--workers {workers}: short planning_ms p50 <= 5 ms ({p50_ms:.2f})", p50_ms <= 5),
            ]
            for what, ok in checks:
                print(f"{verdict(ok)}  {what}")
            targets += checks
        if args.startup:
            from bench.startup import main as startup_main

            startup_main(["--model", str(model)])
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(
        "\nload target (>= 100 req/s, 0 errors, short p99 <= 0.5 s) met by some configuration: "
        + verdict(any(all(ok for w, ok in targets if w.startswith(f"--workers {n}:"))
                      for n, *_ in results))
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
