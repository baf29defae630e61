"""A local federation at scale: start, rounds, stop, CPU-seconds and memory per process kind.

Runs `train_local` (default: deployment engine, U = 10, 2 rounds) and prints the timeline
(SuperLink up, run submitted, UAV processes up, each round, everything stopped), the seconds per
round, and per process kind the processes, their CPU-seconds and peak PSS (sampled every 0.5 s),
plus the peak PSS of all processes at once and per UAV. Usage:
  python -m bench.fl_scale --uavs 10 --rounds 2                # start/stop breakdown
  python -m bench.fl_scale --uavs 50 --rounds 4                # many UAV processes
  python -m bench.fl_scale --engine simulation --uavs 1000 --fraction-train 0.1 --rounds 5
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

from bench import report

KINDS = (
    ("uavfl.client.zygote", "zygote (torch preloaded)"),
    ("uavfl.server.superlink", "SuperLink"),
    ("flower-superlink", "SuperLink"),
    ("flower-superexec", "SuperExec (ServerApp side)"),
    ("flwr-serverapp", "ServerApp"),
    ("flwr-simulation", "simulation runtime"),
    ("flower-supernode", "SuperNode"),
    ("uavfl.client.executor", "ClientApp executor"),
    ("uavfl node", "UAV worker (uavfl node)"),
    ("bin/flwr ", "flwr CLI (submit, ls)"),
    ("ray", "Ray (actors, raylet, GCS)"),
)
# What the zygote forks, by the name it gives each child (client/zygote.py FORKED)
FORKED_KINDS = {
    "uavfl-node": "uavfl node (forked by the zygote)",
    "flwr-supernode": "flower-supernode (forked by the zygote)",
    "uavfl-executor": "uavfl.client.executor (forked by the zygote)",
}
TICK = os.sysconf("SC_CLK_TCK")


def kind(cmd: str) -> str:
    for needle, name in KINDS:
        if needle in cmd:
            return name
    return "other"


def rollup(pid: int) -> dict[str, int]:
    """Pss, Pss_Anon, Pss_File, Rss (KiB) of one process, from /proc/PID/smaps_rollup."""
    out: dict[str, int] = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
        name, _, rest = line.partition(":")
        if name in ("Pss", "Pss_Anon", "Pss_File", "Rss"):
            out[name] = int(rest.split()[0])
    return out


def sample(
    pids: set[int],
    cpu: dict[int, float],
    pss: dict[int, dict[str, int]],
    kinds: dict[int, str],
) -> int:
    """Update CPU-s and the peak memory figures (KiB) per PID; return the PSS of these PIDs now.

    Each figure's peak is kept on its own (Pss_Anon at its peak, Rss at its peak, ...).
    """
    now = 0
    for p in pids:
        with contextlib.suppress(OSError, ValueError, IndexError, KeyError):
            cmd = Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            comm = Path(f"/proc/{p}/comm").read_text().strip()
            cmd = FORKED_KINDS.get(comm, cmd)  # a fork keeps the zygote's cmdline, not its name
            f = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            cpu[p] = (int(f[11]) + int(f[12])) / TICK  # utime + stime
            kinds.setdefault(p, kind(cmd))
            mem = rollup(p)
            peak = pss.setdefault(p, {})
            for k, v in mem.items():
                peak[k] = max(peak.get(k, 0), v)
            now += mem["Pss"]
    return now


def round_one(row: dict, t0_unix: float) -> None:
    """Where round 1's seconds go: the ServerApp's push, each UAV's ClientApp call, the replies."""
    pushed = row["pushed_at"] - t0_unix
    tl = row.get("clientapp_timeline_s") or []
    arrivals = row.get("reply_arrivals_s") or []

    def span(i: int) -> str:
        xs = [t[i] for t in tl]
        return f"{min(xs):6.1f} .. {max(xs):6.1f} s" if xs else "-"

    print(f"\nround 1 breakdown (seconds after the start; the ServerApp pushed at {pushed:.1f} s):")
    print(f"  pushed -> ClientApp imported (first task):  {span(0)}")
    print(f"  pushed -> train called in the ClientApp:    {span(1)}")
    print(f"  pushed -> train done (UAV worker replied):  {span(2)}")
    if arrivals:
        print(f"  pushed -> replies at the ServerApp:         {min(arrivals):6.1f} .. "
              f"{max(arrivals):6.1f} s")  # fmt: skip
    print(f"  round 1 total (prepare + clients + aggregate + evaluate): {row['round_s']:.1f} s")


def main() -> None:
    from uavfl.common.processes import descendants
    from uavfl.common.runconfig import RunSettings
    from uavfl.server.local_run import train_local
    from uavfl.study.cli_demo import DEMO_SETTINGS

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--uavs", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--engine", default="deployment", choices=("deployment", "simulation"))
    ap.add_argument("--fraction-train", type=float, default=1.0)
    ap.add_argument("--local-steps", type=int, default=10)
    ap.add_argument(
        "--no-zygote",
        action="store_true",
        help="deployment: start each UAV as a new interpreter (`uavfl train --no-zygote`)",
    )
    ap.add_argument("--keep", type=Path, default=None, help="run in this folder and keep it")
    ap.add_argument(
        "--demo",
        action="store_true",
        help="`uavfl demo`'s training settings (H, measurements, optimiser, strategy), with "
        "--uavs and --rounds",
    )
    ap.add_argument(
        "--holdout-every",
        type=int,
        default=None,
        help="override holdout-every (0: no held-out data, so no evaluate messages)",
    )
    report.add_out_option(ap)
    args = ap.parse_args()
    report.start(args.out)
    cpu: dict[int, float] = {}
    pss: dict[int, dict[str, int]] = {}
    kinds: dict[int, str] = {}
    marks: list[tuple[str, float]] = []
    peak = [0]
    stop = threading.Event()
    load_before = os.getloadavg()

    def sampler() -> None:
        while not stop.wait(0.5):
            peak[0] = max(peak[0], sample(descendants(os.getpid()), cpu, pss, kinds))

    t0 = time.monotonic()
    t0_unix = time.time()
    threading.Thread(target=sampler, daemon=True).start()
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = args.keep or Path(tmp) / "run"
        base = DEMO_SETTINGS if args.demo else RunSettings(local_steps=args.local_steps)
        rs = replace(
            base,
            num_uavs=args.uavs,
            num_server_rounds=args.rounds,
            min_uavs=1,
            fraction_train=args.fraction_train,
            node_wait_timeout=600.0,
            round_timeout=600.0,
            out_dir=str(run_dir),
        )
        if args.holdout_every is not None:
            rs = replace(rs, holdout_every=args.holdout_every)
        res = train_local(
            rs,
            args.engine,
            on_event=lambda m: marks.append((m, time.monotonic() - t0)),
            # a round's row is written once its held-out sums are in: with held-out data,
            # with the next round's replies (its own seconds are the table's round_s)
            on_round=lambda r: marks.append((f"round {r['round']} written", time.monotonic() - t0)),
            zygote=not args.no_zygote,
        )
        end = time.monotonic() - t0
    stop.set()
    print(
        f"\nU = {args.uavs}, {args.rounds} rounds, {args.engine} engine, fraction-train "
        f"{args.fraction_train}{', no zygote' if args.no_zygote else ''}; load average "
        f"before {load_before[0]:.2f}, after "
        f"{os.getloadavg()[0]:.2f}"
    )
    for m, t in marks:
        print(f"{t:7.1f} s  {m}")
    last = next(t for m, t in reversed(marks) if m.startswith("round"))
    print(f"{end:7.1f} s  train_local returned: everything stopped {end - last:.1f} s after the "
          "last round")  # fmt: skip
    by: dict[str, list[int]] = defaultdict(list)
    for p, k in kinds.items():
        by[k].append(p)
    print(
        f"\n| {'process kind':<28} | {'n':>4} | {'CPU-s':>7} | {'peak PSS MiB (sum)':>18} | "
        "MiB per process: PSS (anon + file), RSS |"
    )
    print(f"|{'-' * 30}|{'-' * 6}|{'-' * 9}|{'-' * 20}|{'-' * 42}|")
    for k, ps in sorted(by.items(), key=lambda kv: -sum(cpu.get(p, 0) for p in kv[1])):

        def mean(field: str, ps: list[int] = ps) -> float:
            return sum(pss.get(p, {}).get(field, 0) for p in ps) / len(ps) / 1024

        per = (
            f"{mean('Pss'):.0f} ({mean('Pss_Anon'):.0f} + {mean('Pss_File'):.0f}), "
            f"{mean('Rss'):.0f}"
        )
        print(
            f"| {k:<28} | {len(ps):4d} | {sum(cpu.get(p, 0) for p in ps):7.1f} | "
            f"{sum(pss.get(p, {}).get('Pss', 0) for p in ps) / 1024:18.0f} | {per:<40} |"
        )
    round_one(res.rows[0], t0_unix)
    per_round = [r["round_s"] for r in res.rows]
    print(
        f"seconds per round: median {statistics.median(per_round):.2f} (each: "
        f"{', '.join(f'{x:.1f}' for x in per_round)}); UAVs answering per round: "
        f"{[r['uavs_answered'] for r in res.rows]}"
    )
    # A UAV's own processes: its node (worker), SuperNode and executor (each one's peak).
    own = sum(
        v.get("Pss", 0)
        for p, v in pss.items()
        if kinds.get(p) in ("UAV worker (uavfl node)", "SuperNode", "ClientApp executor")
    )
    print(
        f"peak PSS of all processes at once: {peak[0] / 1024 / 1024:.2f} GiB; per UAV "
        f"{peak[0] / 1024 / args.uavs:.0f} MiB (of all), {own / 1024 / args.uavs:.0f} MiB (its "
        "own worker + SuperNode + executor)"
    )


if __name__ == "__main__":
    main()
